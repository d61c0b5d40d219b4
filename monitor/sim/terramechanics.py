"""Rigid-wheel / soil interaction: Wong-Reece stress distribution, Bekker sinkage, Janosi-Hanamoto shear.

Pure, vectorised numerics (arrays in, arrays out). The model (docs/sim.md, sources there):

- Bekker pressure-sinkage: ``p(z) = (k_c / b + k_phi) z^n``; radial stress under the wheel
  front region ``sigma(theta) = (k_c/b + k_phi) r^n (cos theta - cos theta_1)^n`` and the
  Wong-Reece mirrored rear region about the max-stress angle ``theta_m = (c1 + c2 i) theta_1``.
- Janosi-Hanamoto shear on the Coulomb-Mohr envelope:
  ``tau = (c + sigma tan phi) (1 - exp(-j / K))``, shear displacement
  ``j(theta) = r (theta_1 - theta) - (v / omega) (sin theta_1 - sin theta)``.
- Wheel equilibrium: normal load ``W = r b int (sigma cos + tau sin) dtheta``, drawbar pull
  ``DP = r b int (tau cos - sigma sin) dtheta`` (thrust minus compaction resistance),
  driving torque ``T = r^2 b int tau dtheta``; sinkage ``z = r (1 - cos theta_1)``.

Slip convention (Wong): driving ``i = 1 - v / (r omega)`` in [0, 1); skidding
``i = r omega / v - 1`` in [-1, 0]. Both are written through the kinematic ratio
``rho = v / (r omega)``: ``rho = 1 - i`` (i >= 0) or ``1 / (1 + i)`` (i < 0).

:class:`WheelSoilTable` tabulates DP, T and z over (slip, load) once per wheel/soil pair so
that a simulator can look them up for every wheel and time step at array speed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from monitor.config import SoilConfig

__all__ = [
    "WONG_REECE_C1",
    "WONG_REECE_C2",
    "kinematic_ratio",
    "slip_from_speeds",
    "wheel_stresses",
    "wheel_forces",
    "wheel_thrust_resistance",
    "solve_entry_angle",
    "WheelSoilTable",
    "static_sinkage_m",
]

FloatArray = npt.NDArray[np.float64]

# Location of the maximum normal stress theta_m = (c1 + c2 i) theta_1 (Wong & Reece 1967;
# Wong, Theory of Ground Vehicles 2001, Sec. 2.7: c1 ~ 0.4, c2 ~ 0.15-0.35 for sand).
WONG_REECE_C1 = 0.4
WONG_REECE_C2 = 0.15
_N_THETA = 64


def kinematic_ratio(slip: npt.ArrayLike) -> FloatArray:
    """``rho = v / (r omega)`` from Wong's slip (driving ``1 - i``, skidding ``1 / (1 + i)``)."""
    s = np.asarray(slip, dtype=np.float64)
    if np.any(~np.isfinite(s)) or np.any(s < -1.0) or np.any(s > 1.0):
        raise ValueError("slip: expected finite values in [-1, 1]")
    with np.errstate(divide="ignore"):
        return np.where(s >= 0.0, 1.0 - s, 1.0 / np.maximum(1.0 + s, 1e-12))


def slip_from_speeds(ground_speed_m_s: npt.ArrayLike, rim_speed_m_s: npt.ArrayLike) -> FloatArray:
    """Wong's slip from the wheel's ground speed ``v`` and rim speed ``r omega`` (both >= 0 forward).

    ``i = (r omega - v) / max(r omega, v)``: in [0, 1] when driving, [-1, 0] when skidding,
    0 when both are zero (the same formula the single-wheel testbed's authors use).
    """
    v = np.asarray(ground_speed_m_s, dtype=np.float64)
    rw = np.asarray(rim_speed_m_s, dtype=np.float64)
    den = np.maximum(np.maximum(np.abs(rw), np.abs(v)), 1e-12)
    return np.clip((rw - v) / den, -1.0, 1.0)


def _check_wheel(radius_m: float, width_m: float) -> None:
    if not (math.isfinite(radius_m) and radius_m > 0):
        raise ValueError(f"radius_m: must be > 0, got {radius_m}")
    if not (math.isfinite(width_m) and width_m > 0):
        raise ValueError(f"width_m: must be > 0, got {width_m}")


def wheel_stresses(
    soil: SoilConfig,
    radius_m: float,
    width_m: float,
    theta1_rad: FloatArray,
    slip: FloatArray,
    n_theta: int = _N_THETA,
    rear_ratio: float = 0.0,
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Normal and shear stress along the contact arc (Wong-Reece; rear angle theta_2 = -rear_ratio * theta_1).

    Parameters
    ----------
    theta1_rad : ndarray, shape (...), entry angle (> 0).
    slip : ndarray, broadcastable to ``theta1_rad``, Wong's slip in [-1, 1].

    Returns
    -------
    theta : ndarray, shape (..., n_theta), angle from the vertical [rad], theta_2 .. theta_1.
    sigma : ndarray, same shape, normal stress [Pa].
    tau : ndarray, same shape, shear stress [Pa] (negative when skidding).
    """
    _check_wheel(radius_m, width_m)
    th1 = np.asarray(theta1_rad, dtype=np.float64)[..., None]
    s = np.broadcast_to(np.asarray(slip, dtype=np.float64), th1.shape[:-1])[..., None]
    if not (math.isfinite(rear_ratio) and 0.0 <= rear_ratio < 1.0):
        raise ValueError(f"rear_ratio: must be in [0, 1), got {rear_ratio}")
    u = np.linspace(-rear_ratio, 1.0, n_theta)
    theta = th1 * u
    th2 = -rear_ratio * th1
    k_eq = soil.k_c / width_m + soil.k_phi
    if k_eq <= 0:
        raise ValueError(f"soil {soil.name}: k_c / b + k_phi must be > 0 (got {k_eq})")
    n = soil.sinkage_exponent
    r = radius_m
    th_m = np.clip(WONG_REECE_C1 + WONG_REECE_C2 * s, 0.05, 0.95) * th1
    front = theta >= th_m
    # rear region: equivalent front angle th_eq = th1 - (theta - th2) / (th_m - th2) * (th1 - th_m)
    th_eq = np.where(front, theta, th1 - (theta - th2) / np.maximum(th_m - th2, 1e-12) * (th1 - th_m))
    base = np.maximum(np.cos(th_eq) - np.cos(th1), 0.0)
    sigma = k_eq * r**n * base**n
    rho = kinematic_ratio(s)
    j = r * ((th1 - theta) - rho * (np.sin(th1) - np.sin(theta)))
    tau_max = soil.cohesion_pa + sigma * math.tan(soil.friction_angle_rad)
    tau = np.sign(j) * tau_max * (1.0 - np.exp(-np.abs(j) / soil.shear_modulus_m))
    return theta, sigma, tau


def wheel_forces(
    soil: SoilConfig,
    radius_m: float,
    width_m: float,
    theta1_rad: npt.ArrayLike,
    slip: npt.ArrayLike,
    n_theta: int = _N_THETA,
    rear_ratio: float = 0.0,
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Normal load W [N], drawbar pull DP [N] and driving torque T [N m] for given entry angle and slip.

    Arrays broadcast; the outputs have their broadcast shape.
    """
    th1 = np.asarray(theta1_rad, dtype=np.float64)
    s = np.asarray(slip, dtype=np.float64)
    th1, s = np.broadcast_arrays(th1, s)
    theta, sigma, tau = wheel_stresses(soil, radius_m, width_m, th1, s, n_theta, rear_ratio)
    dth = th1 * (1.0 + rear_ratio) / (n_theta - 1)
    c, sn = np.cos(theta), np.sin(theta)
    r, b = radius_m, width_m

    def integ(f: FloatArray) -> FloatArray:
        return np.asarray(dth * (f.sum(axis=-1) - 0.5 * (f[..., 0] + f[..., -1])), dtype=np.float64)

    w = r * b * integ(sigma * c + tau * sn)
    dp = r * b * integ(tau * c - sigma * sn)
    t = r * r * b * integ(tau)
    return w, dp, t


def wheel_thrust_resistance(
    soil: SoilConfig,
    radius_m: float,
    width_m: float,
    theta1_rad: npt.ArrayLike,
    slip: npt.ArrayLike,
    n_theta: int = _N_THETA,
    rear_ratio: float = 0.0,
) -> tuple[FloatArray, FloatArray]:
    """Thrust ``H = r b int tau cos`` and compaction resistance ``R = r b int sigma sin`` [N]; DP = H - R."""
    th1 = np.asarray(theta1_rad, dtype=np.float64)
    s = np.asarray(slip, dtype=np.float64)
    th1, s = np.broadcast_arrays(th1, s)
    theta, sigma, tau = wheel_stresses(soil, radius_m, width_m, th1, s, n_theta, rear_ratio)
    dth = th1 * (1.0 + rear_ratio) / (n_theta - 1)

    def integ(f: FloatArray) -> FloatArray:
        return np.asarray(dth * (f.sum(axis=-1) - 0.5 * (f[..., 0] + f[..., -1])), dtype=np.float64)

    return (
        radius_m * width_m * integ(tau * np.cos(theta)),
        radius_m * width_m * integ(sigma * np.sin(theta)),
    )


def solve_entry_angle(
    soil: SoilConfig,
    radius_m: float,
    width_m: float,
    load_n: npt.ArrayLike,
    slip: npt.ArrayLike,
    iterations: int = 34,
    clamp: bool = False,
    rear_ratio: float = 0.0,
) -> FloatArray:
    """Entry angle theta_1 [rad] at which the wheel carries ``load_n`` at ``slip`` (vectorised bisection).

    Loads <= 0 give theta_1 = 0 (wheel unloaded). The bracket is (0, pi/2): a load the soil
    cannot carry with the wheel buried to its axle raises ``ValueError`` (``clamp=True``: theta_1 = pi/2).
    """
    w_target = np.asarray(load_n, dtype=np.float64)
    s = np.asarray(slip, dtype=np.float64)
    w_target, s = np.broadcast_arrays(w_target, s)
    if np.any(~np.isfinite(w_target)):
        raise ValueError("load_n: non-finite value")
    lo = np.zeros(w_target.shape)
    hi = np.full(w_target.shape, math.pi / 2)
    w_hi, _, _ = wheel_forces(soil, radius_m, width_m, hi, s, rear_ratio=rear_ratio)
    if not clamp and np.any(w_target > w_hi):
        raise ValueError(
            f"soil {soil.name}: a load of {float(np.max(w_target)):.1f} N buries the wheel "
            f"(r = {radius_m} m, b = {width_m} m) beyond its axle"
        )
    for _ in range(iterations):
        mid = 0.5 * (lo + hi)
        w_mid, _, _ = wheel_forces(soil, radius_m, width_m, mid, s, rear_ratio=rear_ratio)
        below = w_mid < w_target
        lo = np.where(below, mid, lo)
        hi = np.where(below, hi, mid)
    return np.where(w_target > 0, 0.5 * (lo + hi), 0.0)


def static_sinkage_m(
    soil: SoilConfig, radius_m: float, width_m: float, load_n: float, rear_ratio: float = 0.0
) -> float:
    """Sinkage of a free-rolling (zero-slip) wheel under ``load_n`` [m]."""
    th1 = solve_entry_angle(soil, radius_m, width_m, np.array([load_n]), np.array([0.0]), rear_ratio=rear_ratio)
    return float(radius_m * (1.0 - math.cos(float(th1[0]))))


@dataclass(frozen=True)
class WheelSoilTable:
    """DP, T and sinkage tabulated on a regular (slip, load) grid for one wheel on one soil.

    Attributes
    ----------
    slip : ndarray, shape (n_s,), grid of Wong's slip, -1 .. 1.
    load_n : ndarray, shape (n_w,), grid of normal loads, 0 .. max.
    drawbar_n, thrust_n, torque_nm, sinkage_m : ndarray, shape (n_s, n_w); the compaction
        resistance is ``thrust_n - drawbar_n``.
    """

    radius_m: float
    width_m: float
    slip: FloatArray
    load_n: FloatArray
    drawbar_n: FloatArray
    thrust_n: FloatArray
    torque_nm: FloatArray
    sinkage_m: FloatArray

    @classmethod
    def build(
        cls,
        soil: SoilConfig,
        radius_m: float,
        width_m: float,
        max_load_n: float,
        n_slip: int = 121,
        n_load: int = 33,
        rear_ratio: float = 0.0,
    ) -> WheelSoilTable:
        """Tabulate over slip in [-1, 1] (denser near 0) and load in [0, max_load_n]."""
        _check_wheel(radius_m, width_m)
        if not (math.isfinite(max_load_n) and max_load_n > 0):
            raise ValueError(f"max_load_n: must be > 0, got {max_load_n}")
        u = np.linspace(-1.0, 1.0, n_slip)
        slip = np.sign(u) * np.abs(u) ** 1.5  # finer resolution at small slip
        load = np.linspace(0.0, max_load_n, n_load)
        s2, w2 = np.meshgrid(slip, load, indexing="ij")
        # invert W(theta_1) per slip on a fine theta_1 grid (W grows with theta_1), not by bisection
        th_grid = (math.pi / 2) * np.linspace(0.0, 1.0, 401)[1:] ** 2
        w_grid, _, _ = wheel_forces(soil, radius_m, width_m, th_grid[None, :], slip[:, None], rear_ratio=rear_ratio)
        w_grid = np.maximum.accumulate(w_grid, axis=1)
        th1 = np.empty(s2.shape)
        for i in range(slip.size):
            th1[i] = np.interp(load, w_grid[i], th_grid)  # beyond the grid: buried (pi/2)
        _, dp, t = wheel_forces(soil, radius_m, width_m, th1, s2, rear_ratio=rear_ratio)
        h, _ = wheel_thrust_resistance(soil, radius_m, width_m, th1, s2, rear_ratio=rear_ratio)
        dp[:, 0] = 0.0
        t[:, 0] = 0.0
        h[:, 0] = 0.0
        z = radius_m * (1.0 - np.cos(th1))
        return cls(radius_m, width_m, slip, load, dp, h, t, z)

    def lookup(self, slip: npt.ArrayLike, load_n: npt.ArrayLike) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Bilinear interpolation of (DP [N], T [N m], sinkage [m]); inputs broadcast.

        Loads beyond the grid are clamped to its ends, as are slips outside [-1, 1].
        """
        s = np.clip(np.asarray(slip, dtype=np.float64), -1.0, 1.0)
        w = np.clip(np.asarray(load_n, dtype=np.float64), 0.0, self.load_n[-1])
        s, w = np.broadcast_arrays(s, w)
        i = np.clip(np.searchsorted(self.slip, s, side="right") - 1, 0, self.slip.size - 2)
        dw = self.load_n[1] - self.load_n[0]
        k = np.clip((w / dw).astype(np.int64), 0, self.load_n.size - 2)
        fs = (s - self.slip[i]) / (self.slip[i + 1] - self.slip[i])
        fw = (w - self.load_n[k]) / dw
        out = []
        for tab in (self.drawbar_n, self.torque_nm, self.sinkage_m):
            v = (
                (1 - fs) * (1 - fw) * tab[i, k]
                + fs * (1 - fw) * tab[i + 1, k]
                + (1 - fs) * fw * tab[i, k + 1]
                + fs * fw * tab[i + 1, k + 1]
            )
            out.append(v)
        return out[0], out[1], out[2]

    def lookup_scaled(
        self, slip: npt.ArrayLike, load_n: npt.ArrayLike, strength: npt.ArrayLike
    ) -> tuple[FloatArray, FloatArray, FloatArray]:
        """(DP, T, sinkage) with the shear strength (c and tan phi together) scaled by ``strength``.

        Thrust and torque scale with the shear envelope, the compaction resistance and the
        sinkage do not (the small shear contribution to the normal load is neglected).
        """
        s = np.clip(np.asarray(slip, dtype=np.float64), -1.0, 1.0)
        w = np.clip(np.asarray(load_n, dtype=np.float64), 0.0, self.load_n[-1])
        f = np.asarray(strength, dtype=np.float64)
        s, w, f = np.broadcast_arrays(s, w, f)
        i = np.clip(np.searchsorted(self.slip, s, side="right") - 1, 0, self.slip.size - 2)
        dw = self.load_n[1] - self.load_n[0]
        k = np.clip((w / dw).astype(np.int64), 0, self.load_n.size - 2)
        fs = (s - self.slip[i]) / (self.slip[i + 1] - self.slip[i])
        fw = (w - self.load_n[k]) / dw
        out = []
        for tab in (self.drawbar_n, self.thrust_n, self.torque_nm, self.sinkage_m):
            out.append(
                (1 - fs) * (1 - fw) * tab[i, k]
                + fs * (1 - fw) * tab[i + 1, k]
                + (1 - fs) * fw * tab[i, k + 1]
                + fs * fw * tab[i + 1, k + 1]
            )
        dp, h, t, z = out
        return dp + (f - 1.0) * h, f * t, z
