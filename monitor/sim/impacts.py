"""Wheel-leg impact simulator: the stand-in for the 2024 paper's testbed (Sec. 3, 4.2, 4.3).

One *impact* is one motion period of the hybrid wheel-leg module in one of three modes
(``planar_foot``, ``locked_wheel`` foot, ``driving_wheel``) on a granular terrain, with the
force-controlled contact of Algorithm 1 and the sensors of the paper: a 6-axis F/T sensor
(3 forces, 3 torques) at 200 Hz and an IMU on the wheel/foot (3 angular rates, 3
accelerations) at 400 Hz, with noise. Ground truth per impact: sinkage H, transitional and
stable slippage D1, D2 (Eq. 1), the state times and the segment boundaries.

Contact physics (documented in docs/contact.md; parameters in configs/contact/):

* normal load: Bekker pressure-sinkage ``p = (k_c / b + k_phi) z^n`` over a flat plate
  (planar foot) or a rigid rim (locked wheel, static and symmetric); the driving wheel uses
  Wong-Reece's rolling stress distribution with the slip-sinkage exponent of Ding et al.
  ``n = n0 + n1 s``; unloading is elastic over a rebound depth (a fraction of the plastic
  sinkage).
* shear: Janosi-Hanamoto ``tau = (c + sigma tan phi)(1 - exp(-j / K))`` with Bolton's
  pressure-dependent peak friction angle; feet take the load quasi-statically (the sole moves
  when the load exceeds the shear mobilised so far, plastic), the driving wheel integrates the
  shear displacement ``j(theta)`` over its contact arc.
* testbed kinematics: the linear motion module moves the module at the commanded V (imposed,
  every mode); the leg's position servo ties the axle / sole to its planned position through a
  horizontal spring-damper. The wheel servo runs at ``omega = V / (r (1 - s_c))`` (s_c = 0 by
  default: rolling speed). The feet's plan is carried at V until F_d reaches F_g, then holds
  the foot still in the world (Algorithm 1's replanned support trajectory).
* Algorithm 1: the planned descent runs until the measured supporting force F_d reaches
  F_g, then a PID on F_g - F_d moves the leg's vertical set-point during the support phase.

The heading angle is the direction of motion relative to the slope's fall line (the yaw
actuator turns the module on the tilted sandbox): grade along the motion
``atan(tan alpha cos beta)``, across it ``atan(tan alpha sin beta)``.
"""

from __future__ import annotations

import argparse
import json
import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from monitor.contact.config import TerrainConfig, WheelLegConfig, load_terrains, load_wheel_leg
from monitor.contact.parameters import slippage_m

__all__ = [
    "MODES",
    "NORMAL_TERRAINS",
    "EXTREME_TERRAIN",
    "MIXTURE_TERRAIN",
    "HEADINGS_DEG",
    "ImpactSpec",
    "Impact",
    "TruthEvents",
    "truth_events",
    "ImpactDataset",
    "simulate_impacts",
    "dataset_specs",
    "save_dataset",
    "load_dataset",
    "register_sim",
]

GRAVITY_M_S2 = 9.80665
MODES: tuple[str, ...] = ("planar_foot", "locked_wheel", "driving_wheel")
NORMAL_TERRAINS: tuple[str, ...] = ("desert_sand", "quartz_sand", "garnet_sand")
EXTREME_TERRAIN = "millet"
MIXTURE_TERRAIN = "quartz_garnet_mix"
HEADINGS_DEG: tuple[float, ...] = (0.0, 30.0, 60.0, 90.0)
_SUBSTEPS_PER_IMU = 4  # simulation step = 1 / (4 * 400 Hz) = 0.625 ms
_THETA_NODES = 24  # quadrature nodes on the wheel's contact arc
_CONTACT_DAMPING_N_S_M = 30.0  # soil damping while in contact [assumed]
_SLIDE_DAMPING_N_S_M = 150.0  # leg + soil damping once the foot slides grossly [assumed]
_FOOT_PITCH_STIFFNESS_N_RAD = 400.0  # leg compliance: foot pitch per newton of horizontal load [assumed]
_REST_S = 0.25  # the module rests this long before the planned descent starts
_TRUTH_DECIMATION = 2  # ground-truth traces kept at 800 Hz
_SLIP_STEP = 1e-3  # finite-difference step of the drawbar force in the slip


@dataclass(frozen=True)
class ImpactSpec:
    """The control variables of one impact (SI; angles in radians)."""

    mode: str
    terrain: str
    slope_rad: float
    heading_rad: float
    speed_m_s: float
    load_n: float

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise ValueError(f"mode must be one of {MODES}, got {self.mode!r}")
        if not abs(self.slope_rad) <= math.radians(20.0):
            raise ValueError(f"slope_rad must be within +-20 deg (testbed range), got {self.slope_rad}")
        if not 0.0 <= self.heading_rad <= math.pi / 2 + 1e-9:
            raise ValueError(f"heading_rad must be in [0, pi/2], got {self.heading_rad}")
        if not self.speed_m_s >= 0.0 or (self.mode == "driving_wheel" and self.speed_m_s <= 0.0):
            raise ValueError(f"speed_m_s must be >= 0 (> 0 for the driving wheel), got {self.speed_m_s}")
        if not self.load_n > 0.0:
            raise ValueError(f"load_n must be > 0, got {self.load_n}")


@dataclass(frozen=True)
class Impact:
    """One simulated impact: raw sensor records and ground truth.

    ``ft``: shape (n, 6) [Fx, Fy, Fz in N, Tx, Ty, Tz in N m] at ``ft_rate_hz`` from
    ``ft_t0_s``; ``imu``: shape (m, 6) [wx, wy, wz in rad/s, ax, ay, az in m/s^2] at
    ``imu_rate_hz`` from ``imu_t0_s``. Truth: ``sinkage_m`` (H), ``d1_m``/``d2_m``
    (slippages D1, D2), travels ``travel1_m``/``travel2_m`` (d1, d2), state times [s]
    and the segment [``segment_start``, ``segment_end``) in F/T samples.
    """

    spec: ImpactSpec
    ft: NDArray[np.float32]
    imu: NDArray[np.float32]
    ft_t0_s: float
    imu_t0_s: float
    ft_rate_hz: float
    imu_rate_hz: float
    omega_rad_s: float
    sinkage_m: float
    d1_m: float
    d2_m: float
    travel1_m: float
    travel2_m: float
    t_state1_s: float
    t_state2_s: float
    t_state3_s: float
    segment_start: int
    segment_end: int


# ----------------------------------------------------------------------------- physics helpers


def _bolton_phi(
    phi_cv: NDArray[np.float64],
    dr: NDArray[np.float64],
    q: NDArray[np.float64],
    pressure_pa: NDArray[np.float64],
) -> NDArray[np.float64]:
    """Peak friction angle [rad] after Bolton (1986): ``phi_cv + 3 I_R``.

    ``I_R = D_r (Q - ln p') - 1`` with p' in kPa, clipped to [0, 4].
    """
    p_kpa = np.maximum(pressure_pa / 1000.0, 1.0)  # below ~1 kPa Bolton's fit is not used: cap I_R there
    ir = np.clip(dr * (q - np.log(p_kpa)) - 1.0, 0.0, 4.0)
    return phi_cv + np.radians(3.0 * ir)


def _janosi_axis(
    f0: NDArray[np.float64],
    cap: NDArray[np.float64],
    mob: NDArray[np.float64],
    col: int,
    k_x: float,
    k_shear: NDArray[np.float64],
    active: NDArray[np.bool_],
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Quasi-static shear of a sole held by a spring ``k_x``, along one axis (updates ``mob``).

    ``f0`` [N]: the load the leg and gravity put on the sole at its present position (positive
    along the axis); ``cap`` [N]: the shear strength on this axis. The soil mobilises
    Janosi-Hanamoto's ``tau(j) = cap (1 - exp(-j / K))`` over the shear displacement ``j``
    accumulated in the load's direction (``mob[:, col]`` forward, ``mob[:, col + 1]`` backward;
    plastic: it never decreases). When the load exceeds what is mobilised the sole moves by
    ``delta``, the root of ``cap (1 - exp(-(j + delta) / K)) = |f0| - k_x delta`` (Newton from
    0: the left side is concave, so the iterates rise monotonically to the root). Returns the
    displacement [m] and the soil's reaction [N] (the sole's load once it is in equilibrium).
    """
    sgn = np.where(f0 >= 0.0, 1.0, -1.0)
    j = np.where(f0 >= 0.0, mob[:, col], mob[:, col + 1])
    fa = np.abs(f0)
    held = cap * (1.0 - np.exp(-j / k_shear))
    move = active & (fa > held)
    delta = np.zeros_like(fa)
    if np.any(move):
        for _ in range(8):
            e = np.exp(-(j + delta) / k_shear)
            g_val = cap * (1.0 - e) - (fa - k_x * delta)
            g_der = cap * e / k_shear + k_x
            delta = np.maximum(delta - g_val / g_der, 0.0)
        delta = np.where(move, delta, 0.0)
    fwd = f0 >= 0.0
    mob[:, col] += np.where(fwd, delta, 0.0)
    mob[:, col + 1] += np.where(fwd, 0.0, delta)
    reaction = np.where(active, sgn * (fa - k_x * delta), 0.0)
    return sgn * delta, reaction


def _rim_normal_load(
    z: NDArray[np.float64],
    r: float,
    b: float,
    k: NDArray[np.float64],
    n: NDArray[np.float64],
    u: NDArray[np.float64],
    w: NDArray[np.float64],
) -> NDArray[np.float64]:
    """Static normal load [N] of a rigid rim pressed ``z`` into Bekker soil (symmetric arc +-theta1)."""
    zz = np.clip(z, 0.0, r)
    th1 = np.arccos(1.0 - zz / r)
    th = th1[:, None] * u[None, :]
    depth = np.maximum(r * (np.cos(th) - np.cos(th1)[:, None]), 0.0)
    sigma = k[:, None] * depth ** n[:, None]
    out: NDArray[np.float64] = 2.0 * r * b * th1 * np.sum(w[None, :] * sigma * np.cos(th), axis=1)
    return out


def _terrain_arrays(
    specs: Sequence[ImpactSpec], terrains: Mapping[str, TerrainConfig]
) -> dict[str, NDArray[np.float64]]:
    missing = sorted({s.terrain for s in specs} - set(terrains))
    if missing:
        raise ValueError(f"unknown terrain(s) {missing}; known: {sorted(terrains)}")
    keys = (
        "cohesion_pa",
        "friction_angle_cv_rad",
        "shear_modulus_m",
        "sinkage_exponent",
        "slip_sinkage_exponent",
        "k_c",
        "k_phi",
        "theta_m_a0",
        "theta_m_a1",
        "relative_density",
        "bolton_q",
        "rebound_fraction",
    )
    return {k: np.array([getattr(terrains[s.terrain], k) for s in specs], dtype=float) for k in keys}


def _rot(ax: NDArray[np.float64], ay: NDArray[np.float64]) -> NDArray[np.float64]:
    """Slope frame -> world rotations, shape (B, 3, 3): R_y(-alpha_x) @ R_x(alpha_y)."""
    cx, sx, cy, sy = np.cos(ax), np.sin(ax), np.cos(ay), np.sin(ay)
    ry = np.zeros((ax.size, 3, 3))
    ry[:, 0, 0], ry[:, 0, 2], ry[:, 1, 1], ry[:, 2, 0], ry[:, 2, 2] = cx, -sx, 1.0, sx, cx
    rx = np.zeros((ax.size, 3, 3))
    rx[:, 0, 0], rx[:, 1, 1], rx[:, 1, 2], rx[:, 2, 1], rx[:, 2, 2] = 1.0, cy, -sy, sy, cy
    out: NDArray[np.float64] = np.einsum("bij,bjk->bik", ry, rx)
    return out


# ----------------------------------------------------------------------------- ground truth


@dataclass(frozen=True)
class TruthEvents:
    """The three contact states located in a noise-free trace (times [s], positions [m])."""

    t_state1_s: float
    t_state2_s: float
    t_state3_s: float
    x1_m: float
    x2_m: float
    x3_m: float
    z1_m: float
    z2_m: float


def _state3_in_contact(
    f: NDArray[np.float64], nn: NDArray[np.float64], x: NDArray[np.float64], j2: int
) -> tuple[float, float]:
    """A foot's state 3 (fractional step index) and its position on the in-contact trajectory.

    ``f`` supporting force, ``nn`` soil normal force, ``x`` position (shape (n,)); ``j2`` the
    state-2 step. See `truth_events`.
    """
    broke = np.flatnonzero(nn[j2:] <= 0.0)
    if broke.size == 0:
        raise ValueError("f_z_n: contact never breaks after state 2")
    jb = j2 + int(broke[0])  # first released step: x[jb] is the released position
    crossed = np.flatnonzero(f[j2:jb] <= 0.0)
    if crossed.size:  # the force crosses zero while the sole is still held: as before
        jc = j2 + int(crossed[0])  # > j2: the force is positive at state 2
        kc = (jc - 1) + f[jc - 1] / (f[jc - 1] - f[jc])
        return float(kc), float(np.interp(kc, np.arange(f.size, dtype=float), x))
    last = jb - 1  # the last in-contact step
    if last < 1:
        return float(max(last, 0)), float(x[max(last, 0)])
    k3 = float(jb)  # at most one step past the last in-contact step
    if f[last - 1] > f[last]:  # (a) the force's linear decline to zero
        k3 = min(k3, last + f[last] / (f[last - 1] - f[last]))
    if nn[last - 1] > nn[last]:  # (b) the contact break: the normal force's decline to zero
        k3 = min(k3, last + nn[last] / (nn[last - 1] - nn[last]))
    k3 = max(k3, float(last))
    return k3, float(x[last] + (k3 - last) * (x[last] - x[last - 1]))


def truth_events(
    f_z_n: NDArray[np.float64],
    x_m: NDArray[np.float64],
    z_m: NDArray[np.float64],
    dt_s: float,
    fg: float,
    t3_s: float | None = None,
    peak_halfwidth_s: float = 0.010,
    normal_n: NDArray[np.float64] | None = None,
) -> TruthEvents:
    """Locate the paper's contact states in the simulation-step traces of one impact.

    Sample ``k`` of each trace (shape (n,)) is at time ``k dt_s``: ``f_z_n`` the world-vertical
    (supporting) soil force [N], ``x_m`` the axle / sole position along the terrain [m],
    ``z_m`` its depth below the surface [m] (+ down; the depth after step ``k``, so the force
    of step ``k + 1`` is a function of ``z_m[k]``).

    * State 1 (first contact): the step in which the supporting force first becomes positive;
      within it, the linear zero crossing of the force (of the depth the force is computed
      from where the force before it is exactly 0, i.e. the sole was in the air).
    * State 2: the first sample, at or after the force first reaches 0.9 of ``min(fg, max)``,
      that is the maximum of the force within +-``peak_halfwidth_s``; refined within the step
      by the vertex of the parabola through it and its neighbours (clipped to +-half a step).
    * State 3: ``t3_s`` when given (the driving wheel: the end of its period). Otherwise (the
      feet; the paper: "the foot breaks contact ... the supporting force becomes zero") the
      EARLIER of (a) the supporting force's zero crossing and (b) the contact break. The break
      step ``jb`` is the first step after state 2 in which the soil normal force ``normal_n``
      (shape (n,) [N]; the sole is in contact while it is > 0; ``None``: taken equal to
      ``f_z_n``, as on the level) is <= 0: in the simulator the released sole then jumps to its
      spring's equilibrium in that very step, so ``x_m[jb]`` is not a contact position. (a) is
      the linear zero crossing within the first step before ``jb`` in which the force falls to
      <= 0 where there is one; otherwise both (a) and (b) are extrapolated linearly from the
      last two in-contact steps ``jb - 2``, ``jb - 1`` (the force's and the normal force's
      decline to zero; never past ``jb``). With ``normal_n`` None the first step with the force
      <= 0 is the break step itself, so state 3 is always that extrapolation (not the chord
      through a negative force sample that the rule before 2026-12-23 took). State 3 is never
      before state 2 (a contact that ends within the peak's step has no stable phase: t3 = t2).

    Positions and depths at states 1 and 2 (and the wheel's state 3) are linearly interpolated
    at their times. The feet's state-3 position ``x3_m`` lies on the in-contact trajectory: it is
    interpolated between in-contact steps, or extrapolated linearly (at most one step) from the
    last two of them; never the released position (D2 is the slip while in contact). Raises
    ValueError when there is no contact or (no ``t3_s``) the contact never breaks.
    """
    f = np.asarray(f_z_n, dtype=float)
    x = np.asarray(x_m, dtype=float)
    z = np.asarray(z_m, dtype=float)
    n = f.size
    if x.shape != (n,) or z.shape != (n,):
        raise ValueError(f"x_m and z_m must have the shape of f_z_n ({n},), got {x.shape}, {z.shape}")
    nn = f if normal_n is None else np.asarray(normal_n, dtype=float)
    if nn.shape != (n,):
        raise ValueError(f"normal_n must have the shape of f_z_n ({n},), got {nn.shape}")
    if not dt_s > 0.0:
        raise ValueError(f"dt_s must be > 0, got {dt_s}")
    pos = np.flatnonzero(f > 0.0)
    if pos.size == 0:
        raise ValueError("f_z_n: no contact (the supporting force never becomes positive)")
    j1 = int(pos[0])
    idx = np.arange(n, dtype=float)

    def at(arr: NDArray[np.float64], k: float) -> float:
        return float(np.interp(k, idx, arr))

    # state 1
    if j1 == 0:
        k1 = 0.0
    elif f[j1 - 1] < 0.0:
        k1 = (j1 - 1) + (-f[j1 - 1]) / (f[j1] - f[j1 - 1])
    else:  # force exactly 0 before: the sole reached the surface within the step
        zb0 = z[j1 - 2] if j1 >= 2 else -np.inf
        zb1 = z[j1 - 1]
        k1 = (j1 - 1) + (float(np.clip(-zb0 / (zb1 - zb0), 0.0, 1.0)) if np.isfinite(zb0) and zb1 > zb0 else 1.0)
    # state 2
    from scipy.ndimage import maximum_filter1d

    hw = max(1, int(round(peak_halfwidth_s / dt_s)))
    reach = j1 + int(np.flatnonzero(f[j1:] >= 0.9 * min(fg, float(f[j1:].max())))[0])
    local_max = maximum_filter1d(f, size=2 * hw + 1, mode="nearest")
    j2 = reach + int(np.flatnonzero(f[reach:] >= local_max[reach:])[0])
    k2 = float(j2)
    if 0 < j2 < n - 1:
        den = f[j2 - 1] - 2.0 * f[j2] + f[j2 + 1]
        if den < 0.0:
            k2 += float(np.clip(0.5 * (f[j2 - 1] - f[j2 + 1]) / den, -0.5, 0.5))
    # state 3
    if t3_s is not None:
        k3 = min(float(t3_s) / dt_s, n - 1.0)
        x3 = at(x, k3)
    else:
        k3, x3 = _state3_in_contact(f, nn, x, j2)
        if k3 < k2:  # the contact ends within the peak's step (not in the simulator): no stable phase
            k3, x3 = k2, at(x, k2)
    return TruthEvents(
        t_state1_s=k1 * dt_s,
        t_state2_s=k2 * dt_s,
        t_state3_s=k3 * dt_s,
        x1_m=at(x, k1),
        x2_m=at(x, k2),
        x3_m=x3,
        z1_m=at(z, k1),
        z2_m=at(z, k2),
    )


# ----------------------------------------------------------------------------- the simulation


def _simulate_mode(
    mode: str,
    specs: Sequence[ImpactSpec],
    leg: WheelLegConfig,
    terrains: Mapping[str, TerrainConfig],
    seeds: Sequence[int],
) -> list[Impact]:
    """Simulate a batch of impacts of one mode, vectorised over impacts."""
    nb = len(specs)
    tp = _terrain_arrays(specs, terrains)
    g = GRAVITY_M_S2
    r, bw = leg.wheel_radius_m, leg.wheel_width_m
    m = leg.foot_mass_kg
    dt = 1.0 / (leg.imu_rate_hz * _SUBSTEPS_PER_IMU)
    ft_every = int(round(leg.imu_rate_hz / leg.ft_rate_hz)) * _SUBSTEPS_PER_IMU
    ctrl_every = max(1, int(round(1.0 / (leg.controller_rate_hz * dt))))

    slope = np.array([s.slope_rad for s in specs])
    head = np.array([s.heading_rad for s in specs])
    ax = np.arctan(np.tan(slope) * np.cos(head))  # grade along the motion
    ay = np.arctan(np.tan(slope) * np.sin(head))  # grade across it
    speed = np.array([s.speed_m_s for s in specs])
    fg = np.array([s.load_n for s in specs])
    rot = _rot(ax, ay)
    wheel = mode == "driving_wheel"
    # the wheel servo is speed-controlled; the carriage (linear motion module) imposes V
    omega = speed / (r * (1.0 - leg.commanded_slip)) if wheel else np.zeros(nb)

    # Geometry of the contact element.
    if mode == "planar_foot":
        b_bekker = min(leg.foot_length_m, leg.foot_width_m)
        area = leg.foot_length_m * leg.foot_width_m
    else:
        b_bekker = bw
        area = 0.0
    kbek = tp["k_c"] / b_bekker + tp["k_phi"]
    n0 = tp["sinkage_exponent"]
    u_nodes = np.linspace(0.0, 1.0, _THETA_NODES)
    w_nodes = np.full(_THETA_NODES, 1.0 / (_THETA_NODES - 1))
    w_nodes[0] = w_nodes[-1] = 0.5 / (_THETA_NODES - 1)

    def normal_load(z: NDArray[np.float64]) -> NDArray[np.float64]:
        if mode == "planar_foot":
            return area * kbek * np.maximum(z, 0.0) ** n0
        return _rim_normal_load(z, r, bw, kbek, n0, u_nodes, w_nodes)

    def wheel_soil(z_: NDArray[np.float64], slip_: NDArray[np.float64]) -> tuple[NDArray[np.float64], ...]:
        """Wong-Reece rolling rim at sinkage ``z_`` and slip ``slip_``: (W, thrust, resistance,
        torque [N, N, N, N m], friction angle [rad], entry angle theta_1 [rad])."""
        n_eff = n0 + tp["slip_sinkage_exponent"] * np.maximum(slip_, 0.0)
        zz = np.clip(z_, 0.0, r)
        th1 = np.arccos(1.0 - zz / r)
        th = th1[:, None] * u_nodes[None, :]
        thm = np.clip(tp["theta_m_a0"] + tp["theta_m_a1"] * slip_, 0.05, 0.95) * th1
        front = th >= thm[:, None]
        th_eq = np.where(front, th, th1[:, None] - th / np.maximum(thm[:, None], 1e-12) * (th1 - thm)[:, None])
        depth = np.maximum(r * (np.cos(th_eq) - np.cos(th1)[:, None]), 0.0)
        # Bekker written on the dimensionless sinkage z / b (Reece's form) so that the slip-sinkage
        # exponent n0 + n1 s changes the pressure, not the units: sigma = k b^n0 (z / b)^n.
        sigma = (kbek * bw**n0)[:, None] * (depth / bw) ** n_eff[:, None]
        jth = r * ((th1[:, None] - th) - (1.0 - slip_[:, None]) * (np.sin(th1)[:, None] - np.sin(th)))
        p_mean = np.sum(w_nodes * sigma, axis=1)
        phi = _bolton_phi(tp["friction_angle_cv_rad"], tp["relative_density"], tp["bolton_q"], p_mean)
        tau = (
            np.sign(jth)
            * (tp["cohesion_pa"][:, None] + sigma * np.tan(phi)[:, None])
            * (1.0 - np.exp(-np.abs(jth) / tp["shear_modulus_m"][:, None]))
        )
        cw = r * bw * th1
        w_load = cw * np.sum(w_nodes * (sigma * np.cos(th) + tau * np.sin(th)), axis=1)
        thrust = cw * np.sum(w_nodes * tau * np.cos(th), axis=1)
        resist = cw * np.sum(w_nodes * sigma * np.sin(th), axis=1)
        torque = r * cw * np.sum(w_nodes * tau, axis=1)
        return w_load, thrust, resist, torque, phi, th1

    # Timeline.
    t_touch_nominal = _REST_S + 0.1 + leg.initial_height_m / leg.descent_speed_m_s
    if wheel:
        period = _REST_S + leg.period_factor * math.pi / omega  # the period starts with the planned motion
        t_end = period + 0.6 + leg.settle_time_s
    else:
        period = np.full(nb, np.inf)
        sup = np.minimum(leg.support_time_s, leg.stroke_max_m / np.maximum(speed, 1e-6))
        t_end = t_touch_nominal + 1.5 + sup + 0.6 + leg.settle_time_s
    n_steps = int(math.ceil(float(np.max(t_end)) / dt / ft_every)) * ft_every
    reach_below = leg.max_reach_m - leg.initial_height_m

    k_leg = leg.leg_stiffness_n_m
    c_leg = 2.0 * leg.leg_damping_ratio * math.sqrt(k_leg * m)
    rngs = [np.random.default_rng(sd) for sd in seeds]
    f_bias = np.array([rg.uniform(-leg.force_bias_n, leg.force_bias_n, 3) for rg in rngs])
    sig_f = np.array(leg.force_noise_n)
    # The controller's own F_d samples (same sensor, its own noise draws; tared).
    # (per impact, from its own seed: an impact's outcome does not depend on its batch-mates)
    n_ctrl = n_steps // ctrl_every + 2
    ctrl_noise = np.stack(
        [np.random.default_rng([int(sd), 7919]).normal(0.0, sig_f[2], n_ctrl) for sd in seeds], axis=1
    )

    # State.
    z = np.full(nb, -leg.initial_height_m)  # depth of the sole / rim bottom below the surface (+ down)
    vz = np.zeros(nb)
    zc = z - m * g * np.cos(ax) / leg.leg_stiffness_n_m  # the leg holds the hanging foot at rest
    z_plastic = np.zeros(nb)
    integ = np.zeros(nb)
    flag = np.zeros(nb, bool)
    h_now = np.zeros(nb)
    lifting = np.zeros(nb, bool)
    zc_lift0 = np.zeros(nb)
    t_flag = np.full(nb, np.inf)
    touched = np.zeros(nb, bool)
    broken = np.zeros(nb, bool)
    k_x = leg.leg_stiffness_x_n_m
    c_x = 2.0 * leg.leg_damping_ratio * math.sqrt(k_x * m)
    # foot / wheel-centre position along the terrain (motion direction); the leg's horizontal
    # servo spring holds the hanging foot's own weight component at rest
    x_c = -m * g * np.sin(ax) / k_x
    v_x = speed.copy()  # wheel-centre velocity along the terrain (driving wheel)
    x_ref = np.zeros(nb)  # planned (reference) foot / axle position along the terrain
    x_td = np.zeros(nb)
    y_c = np.zeros(nb)  # foot position across the motion (feet)
    mob = np.zeros((nb, 4))  # Janosi shear displacement mobilised forward / backward / left / right (feet)
    fd_meas = np.zeros(nb)
    pitch_prev = np.zeros(nb)
    vx_prev = np.zeros(nb)
    ax_acc = np.zeros(nb)
    t_lift = np.full(nb, np.inf)
    t_break = np.full(nb, np.inf)

    n_ft = n_steps // ft_every
    n_imu = n_steps // _SUBSTEPS_PER_IMU
    ft_rec = np.zeros((n_ft, nb, 6), np.float32)
    imu_rec = np.zeros((n_imu, nb, 6), np.float32)
    ft_acc = np.zeros((nb, 6))
    imu_acc = np.zeros((nb, 6))
    # noise-free truth traces at the simulation step rate (the state times are located in them)
    tr_f = np.zeros((n_steps, nb), np.float64)
    tr_z = np.zeros((n_steps, nb), np.float64)
    tr_x = np.zeros((n_steps, nb), np.float64)
    tr_n = np.zeros((n_steps, nb), np.float64)  # soil normal force (the sole is in contact while > 0)
    gw = np.array([0.0, 0.0, -g])
    hft = leg.ft_height_m

    for step in range(n_steps):
        t = step * dt
        # --- Algorithm 1 at the controller rate.
        if step % ctrl_every == 0:
            fd = fd_meas + ctrl_noise[step // ctrl_every]
            new = (~flag) & (fd >= fg)
            flag |= new
            h_now = np.where(new, zc, h_now)
            t_flag = np.where(new, t, t_flag)
            e = fg - fd
            support = flag & ~lifting
            integ = np.where(support, integ + e / leg.controller_rate_hz, integ)
            lift_due = (t >= period) if wheel else (t >= t_flag + sup)
            # lift at the end of the support phase; also when F_g was never reached (the planned
            # reference trajectory then ends at the nominal time, as in Algorithm 1's loop on T)
            never = ~flag & ((t >= period) if wheel else (t >= t_touch_nominal + 1.5 + sup))
            start_lift = (support & lift_due) | (never & ~lifting)
            lifting |= start_lift
            zc_lift0 = np.where(start_lift, zc, zc_lift0)
            t_lift = np.where(start_lift, t, t_lift)
        descend = ~flag & ~lifting
        # planned descent: at rest for _REST_S, then a 0.2 s velocity ramp to the descent speed
        v_plan = leg.descent_speed_m_s * min(max((t - _REST_S) / 0.2, 0.0), 1.0)
        zc = np.where(descend, np.minimum(zc + v_plan * dt, reach_below), zc)
        support = flag & ~lifting
        zc = np.where(support, h_now + leg.kp_m_per_n * (fg - fd_meas) + leg.ki_m_per_n_s * integ, zc)
        zc = np.where(lifting, zc_lift0 - leg.lift_speed_m_s * (t - t_lift), zc)
        zc_dot = np.where(descend & (zc < reach_below), v_plan, np.where(lifting, -leg.lift_speed_m_s, 0.0))

        # --- soil normal load.
        in_soil = z > 0.0
        slip = np.zeros(nb)
        if wheel:
            slip = np.clip(1.0 - v_x / (r * omega), -0.5, 0.95)
            w_load, thrust, resist, torque, phi, th1 = wheel_soil(z, slip)
            normal = np.where(in_soil, np.maximum(w_load + _CONTACT_DAMPING_N_S_M * vz, 0.0), 0.0)
            # lateral (cross-slope) load takes part of the shear strength: friction circle
            cap = tp["cohesion_pa"] * bw * r * th1 + normal * np.tan(phi)
            f_lat = normal * np.tan(ay)
            circle = np.sqrt(np.clip(1.0 - (f_lat / np.maximum(cap, 1e-9)) ** 2, 0.0, 1.0))
            dp = np.where(in_soil, thrust * circle - resist, 0.0)
            # the drawbar force's sensitivity to the axle's speed (through the slip): the soil
            # acts as a stiff damper on the axle, so its update below is implicit in it
            _, thrust_b, resist_b, _, _, _ = wheel_soil(z, slip + _SLIP_STEP)
            ddp_dv = np.where(
                in_soil, -((thrust_b * circle - resist_b) - (thrust * circle - resist)) / _SLIP_STEP / (r * omega), 0.0
            )
            s_lat = np.where(in_soil, np.minimum(np.abs(f_lat), cap) * np.sign(f_lat), 0.0)
            torque = np.where(in_soil, torque * circle, 0.0)
        else:
            loading = z >= z_plastic
            n_plastic = normal_load(np.maximum(z_plastic, 0.0))
            n_curve = np.where(loading, normal_load(z), 0.0)
            delta = np.maximum(tp["rebound_fraction"] * z_plastic, 3e-4)
            n_unload = n_plastic * np.clip((z - (z_plastic - delta)) / delta, 0.0, 1.0)
            normal = np.where(loading, n_curve, n_unload)
            normal = np.where(in_soil, np.maximum(normal + _CONTACT_DAMPING_N_S_M * vz * (normal > 0), 0.0), 0.0)
            z_plastic = np.maximum(z_plastic, z)
        first = (~touched) & (normal > 0.0)
        touched |= first
        x_td = np.where(first, x_c, x_td)

        # --- horizontal. The carriage moves the module at V (kinematic input); the leg's
        # position servo ties the axle / sole to its planned position through k_x, c_x.
        if wheel:
            # the axle is planned to move with the carriage for the whole period
            x_ref = speed * t
            f_legx = k_x * (x_ref - x_c) + c_x * (speed - v_x)
            # soil drawbar force + the along-slope part of the gravity-direction load + own weight
            f_grade = normal * np.tan(ax) + m * g * np.sin(ax)
            f_net = f_legx + dp - f_grade
            # linearly implicit Euler in the axle speed (soil damping ddp_dv, leg c_x and k_x dt)
            v_new = v_x + dt * f_net / (m - dt * (ddp_dv - c_x - k_x * dt))
            a_x = np.where(touched, (v_new - v_x) / dt, 0.0)
            v_x = np.where(touched, v_new, speed)
            x_c = np.where(touched, x_c + v_x * dt, x_ref - m * g * np.sin(ax) / k_x)
            s_x = dp
            s_y = s_lat
            pitch = (omega * t) % (2.0 * math.pi)
            gyro_y = omega
        else:
            # Algorithm 1 for the feet: the reference is carried forward at V until F_d reaches
            # F_g (flag); the replanned support trajectory then holds the foot still in the world
            # (the inverse kinematics takes the carriage's V out), and the lift is vertical.
            x_ref = np.where(flag, x_ref, speed * t)
            contact = touched & (normal > 0.0)
            if mode == "planar_foot":
                a_c = np.full(nb, area)
            else:
                th1f = np.arccos(1.0 - np.clip(z_plastic, 0.0, r) / r)
                a_c = bw * 2.0 * r * np.sin(th1f)
            phi = _bolton_phi(
                tp["friction_angle_cv_rad"],
                tp["relative_density"],
                tp["bolton_q"],
                normal / np.maximum(a_c, 1e-6),
            )
            tau_max = tp["cohesion_pa"] * a_c + normal * np.tan(phi)
            # loads on the sole besides the soil: leg spring to the reference, the gravity-
            # direction load's along/across-slope parts (downhill), the foot's own weight
            f_ext_u = -(normal + m * g) * np.tan(ax)
            f_ext_y = -(normal + m * g) * np.tan(ay)
            f_u0 = k_x * (x_ref - x_c) + f_ext_u
            f_y0 = k_x * (0.0 - y_c) + f_ext_y
            f_mag = np.hypot(f_u0, f_y0)
            share_u = np.where(f_mag > 0, np.abs(f_u0) / np.maximum(f_mag, 1e-12), 1.0)
            share_y = np.where(f_mag > 0, np.abs(f_y0) / np.maximum(f_mag, 1e-12), 0.0)
            x_new, sx_u = _janosi_axis(f_u0, tau_max * share_u, mob, 0, k_x, tp["shear_modulus_m"], contact)
            y_new, sx_y = _janosi_axis(f_y0, tau_max * share_y, mob, 2, k_x, tp["shear_modulus_m"], contact)
            # in the air the foot follows its reference (the spring holds its own weight)
            x_new = np.where(contact, x_c + x_new, x_ref + f_ext_u / k_x)
            y_c = np.where(contact, y_c + y_new, f_ext_y / k_x)
            vx = vx_prev + (x_new - x_c) / dt * (dt / 0.02) - vx_prev * (dt / 0.02)  # 20 ms low-pass
            a_x = (vx - vx_prev) / dt
            vx_prev = vx
            x_c = x_new
            # the soil's shear force on the sole balances the load on it (forward positive)
            s_x = np.where(contact, -sx_u, 0.0)
            s_y = np.where(contact, -sx_y, 0.0)
            torque = np.zeros(nb)
            pitch = np.where(contact, s_x / _FOOT_PITCH_STIFFNESS_N_RAD, 0.0)
            gyro_y = (pitch - pitch_prev) / dt
            pitch_prev = pitch
        ax_acc = a_x

        # --- vertical dynamics (along the terrain normal), semi-implicit Euler.
        f_leg = k_leg * (zc - z) + c_leg * (zc_dot - vz)
        a_z = (f_leg + m * g * np.cos(ax) - normal) / m
        vz = vz + a_z * dt
        z = z + vz * dt
        gone = touched & lifting & (normal <= 0.0) & ~broken & (z < 0.0)
        t_break = np.where(gone, t, t_break)
        broken |= gone

        # --- sensors: soil force -> world (module) frame; F/T adds the foot's weight and inertia.
        f_slope = np.stack([s_x, s_y, normal], axis=1)
        f_world = np.einsum("bij,bj->bi", rot, f_slope)
        a_world = np.einsum("bij,bj->bi", rot, np.stack([ax_acc, np.zeros(nb), -a_z], axis=1))
        f_ft = f_world + m * (gw[None, :] - a_world) + f_bias
        if wheel:
            arm = np.array([0.0, 0.0, -hft])
            m_ft = np.cross(np.broadcast_to(arm, (nb, 3)), f_world)
            m_ft[:, 1] -= torque
        else:
            arm = np.array([0.0, 0.0, -(hft + (0.0 if mode == "planar_foot" else r))])
            m_ft = np.cross(np.broadcast_to(arm, (nb, 3)), f_world)
        ft_acc[:, :3] += f_ft
        ft_acc[:, 3:] += m_ft
        # IMU on the wheel/foot: rotated about its y axis by the wheel angle / foot pitch.
        cp, sp = np.cos(pitch), np.sin(pitch)
        sf = a_world - gw[None, :]
        imu_acc[:, 0] += 0.0
        imu_acc[:, 1] += gyro_y
        imu_acc[:, 2] += 0.0
        imu_acc[:, 3] += cp * sf[:, 0] - sp * sf[:, 2]
        imu_acc[:, 4] += sf[:, 1]
        imu_acc[:, 5] += sp * sf[:, 0] + cp * sf[:, 2]
        fd_meas = (f_ft[:, 2] - f_bias[:, 2]) - (-m * g)  # tared supporting force the controller reads
        if (step + 1) % _SUBSTEPS_PER_IMU == 0:
            imu_rec[(step + 1) // _SUBSTEPS_PER_IMU - 1] = imu_acc / _SUBSTEPS_PER_IMU
            imu_acc[:] = 0.0
        if (step + 1) % ft_every == 0:
            ft_rec[(step + 1) // ft_every - 1] = ft_acc / ft_every
            ft_acc[:] = 0.0
        tr_f[step] = f_world[:, 2]
        tr_z[step] = z
        tr_x[step] = x_c
        tr_n[step] = normal

    # --- per impact: truth, noise, trimming.
    out: list[Impact] = []
    dt_tr = dt * _TRUTH_DECIMATION
    halfwidth = int(round(0.010 / dt_tr))
    for i, sp_ in enumerate(specs):
        # The segment boundaries and the record length come from the 800 Hz trace as before
        # (F/T-sample resolution; this keeps every sensor record and its noise draws unchanged).
        fz = tr_f[::_TRUTH_DECIMATION, i].astype(np.float32).astype(float)
        contact_idx = np.flatnonzero(fz > 0.0)
        if contact_idx.size == 0:
            raise RuntimeError(f"impact {i} ({sp_}): no contact in the simulation (increase max_reach_m?)")
        s1 = int(contact_idx[0])
        reach = s1 + int(np.flatnonzero(fz[s1:] >= 0.9 * min(fg[i], fz[s1:].max()))[0])
        s2 = -1
        for kk in range(reach, fz.size):
            if fz[kk] >= fz[max(0, kk - halfwidth) : kk + halfwidth + 1].max():
                s2 = kk
                break
        if wheel:
            s3 = int(min(round(period[i] / dt_tr), fz.size - 1))
            end_contact = np.flatnonzero(fz[s3:] <= 0.0)
            seg_end_t = (s3 + (int(end_contact[0]) if end_contact.size else fz.size - 1 - s3)) * dt_tr
        else:
            after = np.flatnonzero(fz[s2:] <= 0.0)
            if after.size == 0:
                raise RuntimeError(f"impact {i} ({sp_}): contact never breaks")
            seg_end_t = (s2 + int(after[0])) * dt_tr
        # The truth: state times located in the step-rate trace, at the exact crossings.
        ev = truth_events(
            tr_f[:, i],
            tr_x[:, i],
            tr_z[:, i],
            dt,
            fg=float(fg[i]),
            t3_s=float(period[i]) if wheel else None,
            normal_n=tr_n[:, i],
        )
        t1 = ev.t_state2_s - ev.t_state1_s
        t2 = ev.t_state3_s - ev.t_state2_s
        trav1 = ev.x2_m - ev.x1_m
        trav2 = ev.x3_m - ev.x2_m
        d1 = float(slippage_m(omega[i], r, t1, trav1))
        d2 = float(slippage_m(omega[i], r, t2, trav2))
        hsink = max(ev.z2_m, 0.0) - max(ev.z1_m, 0.0)
        end_t = seg_end_t + leg.settle_time_s
        nft = min(n_ft, int(math.ceil(end_t * leg.ft_rate_hz)))
        nimu = min(n_imu, int(round(nft * leg.imu_rate_hz / leg.ft_rate_hz)))
        rg = rngs[i]
        ft = ft_rec[:nft, i].astype(np.float64)
        ft[:, :3] += rg.normal(0.0, 1.0, (nft, 3)) * sig_f
        ft[:, 3:] += rg.normal(0.0, 1.0, (nft, 3)) * np.array(leg.torque_noise_n_m)
        imu = imu_rec[:nimu, i].astype(np.float64)
        imu[:, :3] += rg.normal(0.0, leg.gyro_noise_rad_s, (nimu, 3))
        imu[:, 3:] += rg.normal(0.0, leg.accel_noise_m_s2, (nimu, 3))
        out.append(
            Impact(
                spec=sp_,
                ft=ft.astype(np.float32),
                imu=imu.astype(np.float32),
                ft_t0_s=1.0 / leg.ft_rate_hz,
                imu_t0_s=1.0 / leg.imu_rate_hz,
                ft_rate_hz=leg.ft_rate_hz,
                imu_rate_hz=leg.imu_rate_hz,
                omega_rad_s=float(omega[i]),
                sinkage_m=hsink,
                d1_m=d1,
                d2_m=d2,
                travel1_m=trav1,
                travel2_m=trav2,
                t_state1_s=ev.t_state1_s,
                t_state2_s=ev.t_state2_s,
                t_state3_s=ev.t_state3_s,
                segment_start=int(math.floor(s1 * dt_tr * leg.ft_rate_hz)),
                segment_end=int(min(nft, math.ceil(seg_end_t * leg.ft_rate_hz))),
            )
        )
    return out


def simulate_impacts(
    specs: Sequence[ImpactSpec],
    leg: WheelLegConfig | None = None,
    terrains: Mapping[str, TerrainConfig] | None = None,
    seed: int = 0,
    progress: bool = False,
) -> list[Impact]:
    """Simulate impacts (any mix of modes); returns them in the order of ``specs``.

    Deterministic for a given ``seed``: impact ``i`` draws its sensor noise from
    ``default_rng([seed, i])``.
    """
    leg = leg if leg is not None else load_wheel_leg()
    terrains = terrains if terrains is not None else load_terrains()
    specs = list(specs)
    result: list[Impact | None] = [None] * len(specs)
    modes = [mo for mo in MODES if any(s.mode == mo for s in specs)]
    it: Iterable[str] = modes
    if progress:
        from tqdm import tqdm

        it = tqdm(modes, desc="simulating modes", unit="mode")
    for mode in it:
        idx = [i for i, s in enumerate(specs) if s.mode == mode]
        seeds = [int(np.random.SeedSequence([seed, i]).generate_state(1)[0]) for i in idx]
        for i, imp in zip(idx, _simulate_mode(mode, [specs[i] for i in idx], leg, terrains, seeds), strict=True):
            result[i] = imp
    return [imp for imp in result if imp is not None]


# ----------------------------------------------------------------------------- datasets


def dataset_specs(name: str, seed: int = 0, repeats: int = 10) -> list[ImpactSpec]:
    """The control variables of the paper's datasets (Sec. 4.3, 5.3), drawn with ``seed``.

    ``nm``: 2 foot modes x 4 headings x 3 terrains x 5 slopes x ``repeats`` (1,200) + the
    driving wheel x 4 x 3 x 3 slopes (-5, 0, 5) x ``repeats`` (360); speeds U(0, 0.3) m/s for
    feet, U(0.05, 0.2) for the wheel; loads U(25.5, 60) N. ``em``: millet, 3 modes x 4 headings
    x 3 slopes x ``repeats`` (360), loads U(22.5, 32) N. ``mixture``: quartz/garnet 2:3,
    3 modes x 3 slopes x ``repeats`` (90), heading drawn from the four.
    """
    rng = np.random.default_rng(np.random.SeedSequence([seed, {"nm": 1, "em": 2, "mixture": 3}.get(name, 0)]))
    specs: list[ImpactSpec] = []

    def add(mode: str, terrain: str, slope_deg: float, heading_deg: float, load: tuple[float, float]) -> None:
        v = rng.uniform(0.05, 0.2) if mode == "driving_wheel" else rng.uniform(0.0, 0.3)
        specs.append(
            ImpactSpec(
                mode,
                terrain,
                math.radians(slope_deg),
                math.radians(heading_deg),
                float(v),
                float(rng.uniform(*load)),
            )
        )

    if name == "nm":
        for mode in ("planar_foot", "locked_wheel"):
            for h in HEADINGS_DEG:
                for terr in NORMAL_TERRAINS:
                    for sl in (-10.0, -5.0, 0.0, 5.0, 10.0):
                        for _ in range(repeats):
                            add(mode, terr, sl, h, (25.5, 60.0))
        for h in HEADINGS_DEG:
            for terr in NORMAL_TERRAINS:
                for sl in (-5.0, 0.0, 5.0):
                    for _ in range(repeats):
                        add("driving_wheel", terr, sl, h, (25.5, 60.0))
    elif name == "em":
        for mode in MODES:
            for h in HEADINGS_DEG:
                for sl in (-5.0, 0.0, 5.0):
                    for _ in range(repeats):
                        add(mode, EXTREME_TERRAIN, sl, h, (22.5, 32.0))
    elif name == "mixture":
        for mode in MODES:
            for sl in (-5.0, 0.0, 5.0):
                for _ in range(repeats):
                    add(mode, MIXTURE_TERRAIN, sl, float(rng.choice(HEADINGS_DEG)), (25.5, 60.0))
    else:
        raise ValueError(f"unknown dataset {name!r}; known: nm, em, mixture")
    return specs


_META_FLOAT = (
    "slope_rad",
    "heading_rad",
    "speed_m_s",
    "load_n",
    "omega_rad_s",
    "sinkage_m",
    "d1_m",
    "d2_m",
    "travel1_m",
    "travel2_m",
    "t_state1_s",
    "t_state2_s",
    "t_state3_s",
    "ft_t0_s",
    "imu_t0_s",
)


@dataclass(frozen=True)
class ImpactDataset:
    """Impacts stored flat: ``ft[ft_offsets[i]:ft_offsets[i+1]]`` is impact ``i``'s F/T record."""

    ft: NDArray[np.float32]
    imu: NDArray[np.float32]
    ft_offsets: NDArray[np.int64]
    imu_offsets: NDArray[np.int64]
    ft_rate_hz: float
    imu_rate_hz: float
    mode: NDArray[np.str_]
    terrain: NDArray[np.str_]
    meta: Mapping[str, NDArray[np.float64]]
    segment: NDArray[np.int64]  # shape (n, 2), F/T sample indices [start, end)

    def __len__(self) -> int:
        return int(self.mode.size)

    def ft_of(self, i: int) -> NDArray[np.float32]:
        return self.ft[self.ft_offsets[i] : self.ft_offsets[i + 1]]

    def imu_of(self, i: int) -> NDArray[np.float32]:
        return self.imu[self.imu_offsets[i] : self.imu_offsets[i + 1]]

    def targets_m(self) -> NDArray[np.float64]:
        """Ground truth (H, D1, D2) [m], shape (n, 3)."""
        return np.stack([self.meta["sinkage_m"], self.meta["d1_m"], self.meta["d2_m"]], axis=1)

    def subset(self, idx: Sequence[int] | NDArray[np.int64]) -> ImpactDataset:
        idx = np.asarray(idx, dtype=np.int64)
        fts = [self.ft_of(int(i)) for i in idx]
        imus = [self.imu_of(int(i)) for i in idx]
        return ImpactDataset(
            ft=np.concatenate(fts) if fts else self.ft[:0],
            imu=np.concatenate(imus) if imus else self.imu[:0],
            ft_offsets=np.concatenate([[0], np.cumsum([len(a) for a in fts])]).astype(np.int64),
            imu_offsets=np.concatenate([[0], np.cumsum([len(a) for a in imus])]).astype(np.int64),
            ft_rate_hz=self.ft_rate_hz,
            imu_rate_hz=self.imu_rate_hz,
            mode=self.mode[idx],
            terrain=self.terrain[idx],
            meta={k: v[idx] for k, v in self.meta.items()},
            segment=self.segment[idx],
        )


def impacts_to_dataset(impacts: Sequence[Impact]) -> ImpactDataset:
    if not impacts:
        raise ValueError("no impacts")
    fts = [imp.ft for imp in impacts]
    imus = [imp.imu for imp in impacts]
    meta: dict[str, NDArray[np.float64]] = {}
    for k in _META_FLOAT:
        meta[k] = np.array([getattr(imp.spec, k) if hasattr(imp.spec, k) else getattr(imp, k) for imp in impacts])
    return ImpactDataset(
        ft=np.concatenate(fts),
        imu=np.concatenate(imus),
        ft_offsets=np.concatenate([[0], np.cumsum([len(a) for a in fts])]).astype(np.int64),
        imu_offsets=np.concatenate([[0], np.cumsum([len(a) for a in imus])]).astype(np.int64),
        ft_rate_hz=impacts[0].ft_rate_hz,
        imu_rate_hz=impacts[0].imu_rate_hz,
        mode=np.array([imp.spec.mode for imp in impacts]),
        terrain=np.array([imp.spec.terrain for imp in impacts]),
        meta=meta,
        segment=np.array([[imp.segment_start, imp.segment_end] for imp in impacts], dtype=np.int64),
    )


def save_dataset(path: str | Path, data: ImpactDataset | Sequence[Impact]) -> None:
    """Write a dataset as one ``.npz`` (no pickles)."""
    ds = data if isinstance(data, ImpactDataset) else impacts_to_dataset(data)
    arrays: dict[str, Any] = {
        "ft": ds.ft,
        "imu": ds.imu,
        "ft_offsets": ds.ft_offsets,
        "imu_offsets": ds.imu_offsets,
        "rates_hz": np.array([ds.ft_rate_hz, ds.imu_rate_hz]),
        "mode": ds.mode.astype("U16"),
        "terrain": ds.terrain.astype("U24"),
        "segment": ds.segment,
    }
    for k, v in ds.meta.items():
        arrays[f"meta_{k}"] = v
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(path, **arrays)


def load_dataset(path: str | Path) -> ImpactDataset:
    """Read a dataset written by :func:`save_dataset`; raises ValueError on a malformed file."""
    p = Path(path)
    try:
        z = np.load(p, allow_pickle=False)
    except (OSError, ValueError) as e:
        raise ValueError(f"{p}: not a readable impact dataset ({e})") from e
    with z:
        need = {"ft", "imu", "ft_offsets", "imu_offsets", "rates_hz", "mode", "terrain", "segment"}
        missing = need - set(z.files)
        if missing:
            raise ValueError(f"{p}: not an impact dataset (missing {sorted(missing)})")
        meta = {k[5:]: z[k].astype(float) for k in z.files if k.startswith("meta_")}
        ds = ImpactDataset(
            ft=z["ft"],
            imu=z["imu"],
            ft_offsets=z["ft_offsets"].astype(np.int64),
            imu_offsets=z["imu_offsets"].astype(np.int64),
            ft_rate_hz=float(z["rates_hz"][0]),
            imu_rate_hz=float(z["rates_hz"][1]),
            mode=z["mode"],
            terrain=z["terrain"],
            meta=meta,
            segment=z["segment"].astype(np.int64),
        )
    if ds.ft.ndim != 2 or ds.ft.shape[1] != 6 or ds.imu.ndim != 2 or ds.imu.shape[1] != 6:
        raise ValueError(f"{p}: ft and imu must have 6 columns")
    if ds.ft_offsets.size != len(ds) + 1 or ds.imu_offsets.size != len(ds) + 1:
        raise ValueError(f"{p}: offsets do not match the number of impacts")
    return ds


# ----------------------------------------------------------------------------- CLI


def _run(args: argparse.Namespace) -> int:
    out = Path(args.output)
    out.mkdir(parents=True, exist_ok=True)
    leg = load_wheel_leg(args.wheel_leg)
    terrains = load_terrains(args.terrains)
    summary: dict[str, Any] = {"seed": args.seed, "repeats": args.repeats, "datasets": {}}
    for name in args.datasets:
        specs = dataset_specs(name, seed=args.seed, repeats=args.repeats)
        impacts = simulate_impacts(
            specs,
            leg,
            terrains,
            seed=args.seed + {"nm": 0, "em": 1000, "mixture": 2000}[name],
            progress=not args.quiet,
        )
        save_dataset(out / f"{name}.npz", impacts)
        summary["datasets"][name] = {
            "impacts": len(impacts),
            "modes": {mo: sum(1 for i in impacts if i.spec.mode == mo) for mo in MODES},
        }
        if not args.quiet:
            print(f"{name}: {len(impacts)} impacts -> {out / f'{name}.npz'}")
    summary["wheel_leg"] = asdict(leg)
    (out / "manifest.json").write_text(json.dumps(summary, indent=2))
    return 0


def register_sim(sub: Any) -> None:
    """``slipmon sim impacts -o DATA``: the paper's Nm-, Em- and mixture datasets (simulated)."""
    p = sub.add_parser("impacts", help="wheel-leg impacts on granular terrains (contact-model datasets)")
    p.add_argument("-o", "--output", required=True, help="output directory (nm.npz, em.npz, mixture.npz)")
    p.add_argument("--datasets", nargs="+", default=["nm", "em", "mixture"], choices=["nm", "em", "mixture"])
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--repeats", type=int, default=10, help="impacts per condition (paper: 10)")
    p.add_argument("--wheel-leg", default=None, help="wheel-leg module TOML (default configs/contact/wheel_leg.toml)")
    p.add_argument("--terrains", default=None, help="terrains TOML (default configs/contact/terrains.toml)")
    p.add_argument("-q", "--quiet", action="store_true")
    p.set_defaults(func=_run)
