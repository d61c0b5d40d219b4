"""Unified wheel-leg contact parameters (2024 paper, Sec. 4.1). Pure functions, SI units.

Eq. (1): ``D_x = omega r t_x - d_x`` for x in {1, 2} (transitional slippage D1 from
state 1 to state 2, stable slippage D2 from state 2 to state 3) and ``H = h`` (sinkage
between state 1 and state 2, normal to the terrain). ``d_x`` is the signed displacement
of the wheel centre / foot along the terrain in the motion direction, so a foot (omega = 0:
locked wheel or planar foot) that slides backward has ``d < 0`` and a positive slippage.

Eq. (2): slip ratio ``s = 1 - V / (r omega)``; Eq. (3): ``s = 1 - d2 / (D2 + d2)``.
Driving-wheel period ``T = 6 pi / omega`` with ``T > T_min = 4 pi / omega``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = [
    "ContactStates",
    "slippage_m",
    "sinkage_m",
    "slip_ratio",
    "slip_ratio_from_slippage",
    "slippage_from_slip_ratio",
    "wheel_period_s",
    "min_wheel_period_s",
    "detect_contact_states",
]


def slippage_m(omega_rad_s: ArrayLike, radius_m: float, t_s: ArrayLike, d_m: ArrayLike) -> NDArray[np.float64]:
    """Eq. (1): ``D = omega r t - d`` [m] (element-wise; omega = 0 for the foot modes)."""
    if not radius_m > 0.0:
        raise ValueError(f"radius_m must be > 0, got {radius_m}")
    t = np.asarray(t_s, dtype=float)
    if np.any(t < 0):
        raise ValueError("t_s must be >= 0")
    out: NDArray[np.float64] = np.asarray(omega_rad_s, dtype=float) * radius_m * t - np.asarray(d_m, dtype=float)
    return out


def sinkage_m(z_state1_m: ArrayLike, z_state2_m: ArrayLike) -> NDArray[np.float64]:
    """Eq. (1): ``H = h``, the depth reached at state 2 below the depth at state 1 (normal to the terrain)."""
    out: NDArray[np.float64] = np.asarray(z_state2_m, dtype=float) - np.asarray(z_state1_m, dtype=float)
    return out


def slip_ratio(v_m_s: ArrayLike, omega_rad_s: ArrayLike, radius_m: float) -> NDArray[np.float64]:
    """Eq. (2): ``s = 1 - V / (r omega)``; ``omega`` must be non-zero."""
    w = np.asarray(omega_rad_s, dtype=float)
    if np.any(w == 0):
        raise ValueError("omega_rad_s must be non-zero for a slip ratio")
    s: NDArray[np.float64] = 1.0 - np.asarray(v_m_s, dtype=float) / (radius_m * w)
    return s


def slip_ratio_from_slippage(d2_slippage_m: ArrayLike, d2_m: ArrayLike) -> NDArray[np.float64]:
    """Eq. (3): ``s = 1 - d2 / (D2 + d2)`` from the stable slippage D2 and the travel d2."""
    big_d = np.asarray(d2_slippage_m, dtype=float)
    d = np.asarray(d2_m, dtype=float)
    den = big_d + d
    if np.any(den == 0):
        raise ValueError("D2 + d2 (= r omega t2) must be non-zero")
    out: NDArray[np.float64] = 1.0 - d / den
    return out


def slippage_from_slip_ratio(s: ArrayLike, d2_m: ArrayLike) -> NDArray[np.float64]:
    """Inverse of Eq. (3): ``D2 = d2 s / (1 - s)`` (s < 1)."""
    s_arr = np.asarray(s, dtype=float)
    if np.any(s_arr >= 1):
        raise ValueError("slip ratio must be < 1")
    out: NDArray[np.float64] = np.asarray(d2_m, dtype=float) * s_arr / (1.0 - s_arr)
    return out


def wheel_period_s(omega_rad_s: float, factor: float = 6.0) -> float:
    """Driving-wheel motion period ``T = factor pi / omega`` (paper: factor 6); needs factor > 4."""
    if not factor > 4.0:
        raise ValueError(f"period factor must be > 4 (T > T_min = 4 pi / omega), got {factor}")
    if not omega_rad_s > 0:
        raise ValueError(f"omega_rad_s must be > 0, got {omega_rad_s}")
    return factor * math.pi / omega_rad_s


def min_wheel_period_s(omega_rad_s: float) -> float:
    """``T_min = 4 pi / omega`` [s]."""
    if not omega_rad_s > 0:
        raise ValueError(f"omega_rad_s must be > 0, got {omega_rad_s}")
    return 4.0 * math.pi / omega_rad_s


@dataclass(frozen=True)
class ContactStates:
    """Indices of the three contact states in a supporting-force record.

    state1: first contact; state2: the supporting force's first maximum; state3: the
    force returns to zero (foot modes) or the end of the period (driving wheel).
    """

    state1: int
    state2: int
    state3: int


def detect_contact_states(
    force_n: ArrayLike,
    *,
    contact_threshold_n: float,
    peak_fraction: float = 0.9,
    peak_halfwidth: int = 1,
    end_index: int | None = None,
) -> ContactStates:
    """The three contact states from a supporting-force record (Sec. 4.1).

    Parameters
    ----------
    force_n : array, shape (n,)
        Supporting force along gravity [N] (tared: ~0 in the air).
    contact_threshold_n : float
        Force above which the wheel/foot is in contact [N] (0 for noise-free forces).
    peak_fraction : float
        State 2 is the first local maximum (over +- ``peak_halfwidth`` samples) after the
        force first reaches ``peak_fraction`` of its overall maximum.
    end_index : int, optional
        Driving wheel: state 3 is the end of the period; foot modes: None (state 3 is where
        the force falls back to the threshold after state 2).

    Raises
    ------
    ValueError
        When no contact, or no maximum, or no break of contact is found.
    """
    f = np.asarray(force_n, dtype=float)
    if f.ndim != 1 or f.size < 3:
        raise ValueError("force_n must be 1-D with at least 3 samples")
    if not np.all(np.isfinite(f)):
        raise ValueError("force_n contains NaN or inf")
    above = np.flatnonzero(f > contact_threshold_n)
    if above.size == 0:
        raise ValueError("no contact found: the supporting force never exceeds the threshold")
    s1 = int(above[0])
    level = peak_fraction * float(f[s1:].max())
    reach = s1 + int(np.flatnonzero(f[s1:] >= level)[0])
    s2 = -1
    w = max(1, int(peak_halfwidth))
    for i in range(reach, f.size):
        lo, hi = max(0, i - w), min(f.size, i + w + 1)
        if f[i] >= f[lo:hi].max():
            s2 = i
            break
    if s2 < 0:
        raise ValueError("no force maximum found")
    if end_index is not None:
        if not s2 <= end_index < f.size:
            raise ValueError(f"end_index {end_index} outside [state2={s2}, {f.size})")
        return ContactStates(s1, s2, int(end_index))
    below = np.flatnonzero(f[s2:] <= contact_threshold_n)
    if below.size == 0:
        raise ValueError("contact never breaks: the force stays above the threshold")
    return ContactStates(s1, s2, s2 + int(below[0]))
