"""Terramechanics rover world: a configured rover on a configured soil and terrain profile.

Quasi-static, vectorised over the whole run (docs/sim.md has the equations):

1. The drive command (speed v_c, turn rate w_c) sets each wheel's setpoint: steerable wheels
   point at the instantaneous centre of rotation, each wheel's speed loop holds
   ``omega_i = |v_c - w_c y_i, w_c x_i| / r_i`` (plus a small AR(1) tracking error).
2. The body moves along its path at ``v_b = k v_c`` and turns at ``k w_c``; per wheel the
   ground speed along its local surface is ``k g_i / cos(delta_i)`` (``delta_i``: local terrain
   angle minus body pitch), so Wong's slip is ``i_i = (r omega_i - v_i) / max(r omega_i, v_i)``.
3. Normal loads come from the rocker-bogie (or rigid two-axle) lever rule with the centre of
   gravity shifted by ``h_cg tan(pitch)`` and the total ``m g cos(pitch)``.
4. ``k`` solves the force balance along the mean slope (bisection at every time step at once)::

       sum_i DP_i(i_i, W_i) cos(delta_i) - W_i sin(delta_i) = m g sin(pitch) + F_ext + m dv/dt

   with DP from the Wong-Reece/Bekker/Janosi-Hanamoto table of
   :mod:`monitor.sim.terramechanics`. The trajectory (which sets pitch and loads) is found by
   Picard iteration on the whole run.
5. Wheel torques -> motor currents through ``T = G eta k_t (I - I_0)``; sensors get noise,
   bias, quantisation; ground truth is kept exactly.

Pure: a :class:`~monitor.sim.scenario.Scenario` in, a :class:`SimRun` (arrays) out.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from monitor.config import GRAVITY_M_S2, RoverConfig, SoilConfig
from monitor.indicators.equations import suspension_loads_n
from monitor.sim.scenario import Scenario, Terrain
from monitor.sim.terramechanics import WheelSoilTable, slip_from_speeds

__all__ = [
    "SimRun",
    "simulate",
    "run_metadata",
    "terrain_height_m",
    "terrain_slope_rad",
    "wheel_loads_n",
    "aws_truth",
]

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]

TOPIC_WHEELS = "rover/wheels"
TOPIC_IMU = "rover/imu"
TOPIC_CMD = "rover/cmd"
TOPIC_TRUTH_POSE = "truth/pose"
TOPIC_TRUTH_WHEELS = "truth/wheels"
TOPIC_TRUTH_AWS = "truth/aws"


# ----------------------------------------------------------------------------- terrain


def terrain_height_m(terrain: Terrain, p_m: npt.ArrayLike) -> FloatArray:
    """Terrain height [m] at horizontal path coordinate ``p_m`` [m] (any shape)."""
    p = np.asarray(p_m, dtype=np.float64)
    if terrain.profile == "flat":
        return np.zeros(p.shape)
    if terrain.profile == "slope":
        u = np.clip(p - terrain.approach_m, 0.0, terrain.length_m)
        return u * math.tan(terrain.slope_rad)
    q = np.mod(p, terrain.period_m) if terrain.period_m > 0 else p
    h = np.zeros(p.shape)
    for m in terrain.mounds:
        x = (q - m.center_m) / m.length_m
        h += np.where(np.abs(x) < 0.5, 0.5 * m.height_m * (1.0 + np.cos(2.0 * math.pi * x)), 0.0)
    return h


def terrain_slope_rad(terrain: Terrain, p_m: npt.ArrayLike, dp_m: float = 1e-3) -> FloatArray:
    """Local terrain angle [rad] (central difference of :func:`terrain_height_m`)."""
    p = np.asarray(p_m, dtype=np.float64)
    dh = terrain_height_m(terrain, p + dp_m) - terrain_height_m(terrain, p - dp_m)
    return np.arctan(dh / (2.0 * dp_m))


# ----------------------------------------------------------------------------- loads


def wheel_loads_n(rover: RoverConfig, pitch_rad: npt.ArrayLike) -> FloatArray:
    """Normal load per wheel [N] for body pitch ``pitch_rad`` (shape (T,)) -> shape (T, n_wheels).

    The rocker-bogie (or rigid two-axle) lever rule of
    :func:`monitor.indicators.equations.suspension_loads_n`: one statement of the rover's
    suspension geometry, which the current indicator also uses with the IMU pitch.
    """
    return suspension_loads_n(rover, np.asarray(pitch_rad, dtype=np.float64))


def aws_truth(
    body_speed_m_s: FloatArray, nominal_speed_m_s: FloatArray, slip: FloatArray, threshold: float
) -> BoolArray:
    """The paper's ground-truth AWS flag.

    Raised when the measured (absolute) speed differs from the nominal speed by more than
    ``threshold`` (a fraction of the nominal speed) while every wheel slips or skids by more
    than ``threshold`` (|Wong's slip| > threshold). Never raised when the nominal speed is ~0.
    """
    v = np.asarray(body_speed_m_s, dtype=np.float64)
    vn = np.asarray(nominal_speed_m_s, dtype=np.float64)
    moving = np.abs(vn) > 1e-6
    deficit = np.abs(v - vn) / np.maximum(np.abs(vn), 1e-12)
    all_slip = np.all(np.abs(slip) > threshold, axis=-1)
    return np.asarray(moving & (deficit > threshold) & all_slip, dtype=np.bool_)


# ----------------------------------------------------------------------------- result


@dataclass(frozen=True, eq=False)
class SimRun:
    """One simulated run: sensor streams and ground truth as arrays (SI units).

    Shapes: T wheel-state samples, M IMU samples, C commands, n wheels, m motors.
    """

    scenario: Scenario
    t_s: FloatArray  # (T,) wheel-state / truth stamps
    counts: FloatArray  # (T, n) cumulative encoder counts (integers as floats)
    steer_rad: FloatArray  # (T, n) measured steering angles
    current_a: FloatArray  # (T, m) measured motor current magnitudes
    t_imu_s: FloatArray  # (M,)
    gyro_rad_s: FloatArray  # (M, 3)
    accel_m_s2: FloatArray  # (M, 3)
    roll_rad: FloatArray  # (M,)
    pitch_rad: FloatArray  # (M,)
    t_cmd_s: FloatArray  # (C,)
    cmd_speed_m_s: FloatArray  # (C,)
    cmd_turn_rad_s: FloatArray  # (C,)
    # ground truth at t_s
    pos_m: FloatArray  # (T, 3) world position of the body reference point
    yaw_rad: FloatArray  # (T,)
    true_pitch_rad: FloatArray  # (T,)
    body_speed_m_s: FloatArray  # (T,) along the body x axis
    nominal_speed_m_s: FloatArray  # (T,) commanded speed
    yaw_rate_rad_s: FloatArray  # (T,)
    slip: FloatArray  # (T, n) Wong's slip per wheel
    sinkage_m: FloatArray  # (T, n)
    load_n: FloatArray  # (T, n) normal load
    torque_nm: FloatArray  # (T, n) wheel driving torque
    true_rate_rad_s: FloatArray  # (T, n) true wheel angular rates
    aws: BoolArray  # (T,) ground-truth AWS flag
    stalled: BoolArray  # (T,) the soil cannot hold the rover's resistance (k = 0)

    @property
    def duration_s(self) -> float:
        return float(self.t_s[-1] - self.t_s[0]) if self.t_s.size else 0.0

    def messages(self) -> Iterator[tuple[str, float, dict[str, Any]]]:
        """All messages in time order as ``(topic, stamp_s, dict)``; dicts are the log/Zenoh form."""
        rover = self.scenario.rover
        wheel_ids = list(rover.wheel_ids)
        motor_ids = list(rover.motor_ids)
        thr = self.scenario.aws_threshold
        streams: list[tuple[FloatArray, int]] = [(self.t_cmd_s, 0), (self.t_imu_s, 1), (self.t_s, 2)]
        stamps = np.concatenate([s for s, _ in streams])
        kinds = np.concatenate([np.full(s.size, k) for s, k in streams])
        idx = np.concatenate([np.arange(s.size) for s, _ in streams])
        order = np.lexsort((kinds, stamps))
        counts = self.counts.tolist()
        steer = self.steer_rad.tolist()
        cur = self.current_a.tolist()
        gyro = self.gyro_rad_s.tolist()
        acc = self.accel_m_s2.tolist()
        slip = self.slip.tolist()
        sink = self.sinkage_m.tolist()
        load = self.load_n.tolist()
        pos = self.pos_m.tolist()
        for j in order:
            k, i = int(kinds[j]), int(idx[j])
            if k == 0:
                t = float(self.t_cmd_s[i])
                yield (
                    TOPIC_CMD,
                    t,
                    {
                        "stamp_s": t,
                        "speed_m_s": float(self.cmd_speed_m_s[i]),
                        "turn_rate_rad_s": float(self.cmd_turn_rad_s[i]),
                    },
                )
            elif k == 1:
                t = float(self.t_imu_s[i])
                yield (
                    TOPIC_IMU,
                    t,
                    {
                        "stamp_s": t,
                        "gyro_rad_s": gyro[i],
                        "accel_m_s2": acc[i],
                        "roll_rad": float(self.roll_rad[i]),
                        "pitch_rad": float(self.pitch_rad[i]),
                    },
                )
            else:
                t = float(self.t_s[i])
                yield (
                    TOPIC_WHEELS,
                    t,
                    {
                        "stamp_s": t,
                        "wheel_ids": wheel_ids,
                        "steer_rad": steer[i],
                        "counts": counts[i],
                        "motor_ids": motor_ids,
                        "current_a": cur[i],
                    },
                )
                yield (
                    TOPIC_TRUTH_POSE,
                    t,
                    {
                        "stamp_s": t,
                        "position_m": pos[i],
                        "yaw_rad": float(self.yaw_rad[i]),
                        "pitch_rad": float(self.true_pitch_rad[i]),
                        "speed_m_s": float(self.body_speed_m_s[i]),
                        "nominal_speed_m_s": float(self.nominal_speed_m_s[i]),
                        "yaw_rate_rad_s": float(self.yaw_rate_rad_s[i]),
                    },
                )
                yield (
                    TOPIC_TRUTH_WHEELS,
                    t,
                    {
                        "stamp_s": t,
                        "wheel_ids": wheel_ids,
                        "slip": slip[i],
                        "sinkage_m": sink[i],
                        "normal_load_n": load[i],
                    },
                )
                yield (
                    TOPIC_TRUTH_AWS,
                    t,
                    {
                        "stamp_s": t,
                        "aws": bool(self.aws[i]),
                        "threshold": thr,
                        "stalled": bool(self.stalled[i]),
                    },
                )


# ----------------------------------------------------------------------------- simulation


def _ar1(rng: np.random.Generator, shape: tuple[int, ...], dt: float, tau: float, sigma: float) -> FloatArray:
    """Stationary AR(1) noise (first-order Gauss-Markov) along axis 0."""
    a = math.exp(-dt / tau)
    e = rng.standard_normal(shape) * sigma * math.sqrt(1.0 - a * a)
    out = np.empty(shape)
    out[0] = rng.standard_normal(shape[1:]) * sigma
    # vectorised recursion via scipy's lfilter
    from scipy.signal import lfilter

    out[1:] = lfilter([1.0], [1.0, -a], e[1:], axis=0, zi=(a * out[0])[None, ...])[0]
    return out


@functools.lru_cache(maxsize=32)
def _table(soil: SoilConfig, radius_m: float, width_m: float, max_load_n: float, rear_ratio: float) -> WheelSoilTable:
    """The (immutable) wheel-soil table, cached: building one takes about a second."""
    return WheelSoilTable.build(soil, radius_m, width_m, max_load_n, rear_ratio=rear_ratio)


def _slip_yaw_rate(
    sc: Scenario,
    rover: RoverConfig,
    slip: FloatArray,
    loads: FloatArray,
    stren: FloatArray,
    sink: FloatArray,
    v_b: FloatArray,
    tabs: list[WheelSoilTable],
) -> FloatArray:
    """Yaw rate [rad/s] from unequal pull of the two sides (soil under them differs), (T,).

    Moment of the drawbar pulls about z, ``M = sum_i -y_i DP_i``, balanced by the lateral
    (Janosi-Hanamoto, linearised) shear of the wheels that a yaw rate r makes slide sideways:
    wheel i slides at angle ``beta_i = r x_i / v``, its lateral shear displacement over the contact
    length ``L_i`` is ``L_i beta_i``, so ``F_y,i = W_i tan(phi) L_i beta_i / K`` and
    ``r = M / sum_i(W_i tan(phi) L_i x_i^2 / (K v))``, capped where ``L_i beta_i`` reaches K.
    """
    xw = np.array([w.position_m[0] for w in rover.wheels])
    yw = np.array([w.position_m[1] for w in rover.wheels])
    rw = np.array([w.radius_m for w in rover.wheels])
    dp = np.stack([tabs[j].lookup_scaled(slip[:, j], loads[:, j], stren[:, j])[0] for j in range(len(xw))], axis=1)
    moment = np.sum(-yw[None, :] * dp, axis=1)
    th1 = np.arccos(np.clip(1.0 - sink / rw[None, :], -1.0, 1.0))
    length = rw[None, :] * th1 * (1.0 + sc.rear_ratio)
    k_shear = sc.soil.shear_modulus_m
    v = np.maximum(np.abs(v_b), 1e-4)
    c_r = np.sum(loads * math.tan(sc.soil.friction_angle_rad) * stren * length * xw[None, :] ** 2, axis=1) / (
        k_shear * v
    )
    r = np.where(c_r > 0, moment / np.maximum(c_r, 1e-12), 0.0)
    lever = np.abs(xw)[None, :]
    with np.errstate(divide="ignore"):
        per_wheel = np.where(lever > 1e-6, k_shear / np.maximum(length, 1e-6) * v[:, None] / lever, np.inf)
    cap = np.min(per_wheel, axis=1)
    return np.where(np.abs(v_b) > 1e-6, np.clip(r, -cap, cap), 0.0)


def _strength_field(sc: Scenario, rng: np.random.Generator, length_m: float) -> FloatArray:
    """Spatially varying shear-strength factor along the left and right wheel tracks.

    Returns rows (p [m], factor_left, factor_right) on a 1 cm grid from -1 m to ``length_m``:
    a stationary Gaussian field (exponential-like correlation from smoothing white noise with a
    Gaussian kernel of ``strength_corr_length_m``), mean 1, standard deviation ``strength_cov``,
    clipped to [0.5, 1.5]. ``strength_cov = 0`` gives a uniform soil.
    """
    step = 0.01
    p = np.arange(-1.0, max(length_m, 1.0) + step, step)
    if sc.strength_cov <= 0:
        return np.stack([p, np.ones(p.size), np.ones(p.size)])
    from scipy.ndimage import gaussian_filter1d

    sig = sc.strength_corr_length_m / step
    rows = [p]
    for _ in range(2):
        g = gaussian_filter1d(rng.standard_normal(p.size), sig, mode="wrap")
        g = (g - g.mean()) / max(float(g.std()), 1e-12)
        rows.append(np.clip(1.0 + sc.strength_cov * g, 0.5, 1.5))
    return np.stack(rows)


def _command(sc: Scenario, t: FloatArray) -> tuple[FloatArray, FloatArray]:
    ramp = np.clip(t * sc.accel_m_s2 / max(abs(sc.speed_m_s), 1e-9), 0.0, 1.0) if sc.speed_m_s else np.ones(t.shape)
    return sc.speed_m_s * ramp, sc.turn_rate_rad_s * ramp


def simulate(sc: Scenario, picard_iterations: int = 30) -> SimRun:
    """Run a scenario; deterministic for a given scenario (its seed drives every random draw)."""
    rover = sc.rover
    nz = sc.noise
    rng = np.random.default_rng(sc.seed)
    dt = rover.sample_period_s
    n_t = int(math.floor(sc.duration_s / dt)) + 1
    t = np.arange(n_t) * dt
    n = len(rover.wheels)
    xw = np.array([w.position_m[0] for w in rover.wheels])
    yw = np.array([w.position_m[1] for w in rover.wheels])
    rw = np.array([w.radius_m for w in rover.wheels])
    steerable = np.array([w.steerable for w in rover.wheels])

    v_c, w_c = _command(sc, np.asarray(t, dtype=np.float64))
    # wheel setpoints: ground-velocity vector of each wheel for the commanded twist
    gx = v_c[:, None] - w_c[:, None] * yw[None, :]
    gy = w_c[:, None] * xw[None, :]
    steer_true = np.where(steerable[None, :], np.arctan2(gy, np.where(np.abs(gx) < 1e-12, 1e-12, gx)), 0.0)
    steer_true = np.where(np.abs(steer_true) > math.pi / 2, steer_true - np.sign(steer_true) * math.pi, steer_true)
    g_speed = np.where(steerable[None, :], np.hypot(gx, gy), gx)  # signed along the wheel heading
    jitter = _ar1(rng, (n_t, n), dt, nz.wheel_speed_jitter_tau_s, nz.wheel_speed_jitter)
    omega = g_speed / rw[None, :] * (1.0 + jitter)

    # terramechanics tables, one per distinct wheel geometry
    max_load = 2.5 * rover.weight_n * max(w.load_fraction for w in rover.wheels) + 1.0
    wheel_tab = [_table(sc.soil, w.radius_m, w.width_m, max_load, sc.rear_ratio) for w in rover.wheels]

    f_ext = np.zeros(n_t)
    for f in sc.forces:
        f_ext += np.where((t >= f.start_s) & (t < f.end_s), f.force_n, 0.0)

    mass = rover.mass_kg
    xc = xw - xw.mean()
    denom = float(np.sum(xc * xc))
    rim = omega * rw[None, :]
    side_idx = [np.array([j for j, w in enumerate(rover.wheels) if w.side == sd]) for sd in ("left", "right")]
    y_side = np.array([float(np.mean(yw[ix])) for ix in side_idx])  # side centre lines
    b_track = float(y_side[0] - y_side[1])
    # commanded ground speed of each side's centre line (the body's speed is their mean)
    g_side = np.stack([v_c - w_c * y_side[0], v_c - w_c * y_side[1]], axis=1)
    # the soil field has its own random stream and a length fixed by the scenario's path, so
    # changing sensor noise or the duration does not move the weak and strong patches
    path_len = max(sc.stop_at_m or 0.0, sc.duration_s * abs(sc.speed_m_s)) + 2.0
    field = _strength_field(sc, np.random.default_rng([sc.seed, 1]), path_len)

    def strength(p_c: FloatArray) -> FloatArray:
        """Shear-strength factor under each wheel, (T, n): one random field per wheel track."""
        pw = p_c[:, None] + xw[None, :]
        return np.stack(
            [np.interp(pw[:, j], field[0], field[1 + (0 if rover.wheels[j].side == "left" else 1)]) for j in range(n)],
            axis=1,
        )

    def state(p_c: FloatArray, sl: slice, kk: FloatArray) -> tuple[FloatArray, ...]:
        pw = p_c[:, None] + xw[None, :]
        hw = terrain_height_m(sc.terrain, pw)
        alpha = terrain_slope_rad(sc.terrain, pw)
        # body pitch: least-squares line through the wheel contact heights
        pitch_c = np.arctan((hw - hw.mean(axis=1, keepdims=True)) @ xc / denom) if denom > 0 else np.zeros(p_c.size)
        delta = alpha - pitch_c[:, None]
        loads_c = wheel_loads_n(rover, pitch_c)
        v_prev = 0.5 * (kk[:, 0] * g_side[sl, 0] + kk[:, 1] * g_side[sl, 1])
        acc = np.gradient(v_prev, dt) if v_prev.size > 2 else np.zeros(v_prev.size)
        resist = mass * GRAVITY_M_S2 * np.sin(pitch_c) + f_ext[sl] + mass * acc
        return pitch_c, np.cos(delta), np.sin(delta), loads_c, resist, strength(p_c)

    def solve_k(
        sl: slice,
        cosd: FloatArray,
        sind: FloatArray,
        loads_c: FloatArray,
        resist: FloatArray,
        stren: FloatArray,
    ) -> tuple[FloatArray, BoolArray]:
        """Speed factor (T, 2), the same for both sides (the rigid body's wheels share the
        resistance), and the stall mask (T,)."""
        g_c, rim_c = g_speed[sl], rim[sl]
        m_c = cosd.shape[0]
        moving = np.abs(v_c[sl]) > 1e-9

        def net_force(kk: FloatArray) -> FloatArray:
            tot = np.zeros(kk.size)
            for j in range(n):
                s_j = slip_from_speeds(kk * g_c[:, j] / cosd[:, j], rim_c[:, j])
                dp_j, _, _ = wheel_tab[j].lookup_scaled(s_j, loads_c[:, j], stren[:, j])
                tot += dp_j * cosd[:, j] - loads_c[:, j] * sind[:, j]
            return tot - resist

        lo, hi = np.zeros(m_c), np.full(m_c, 3.0)
        f_lo = net_force(lo)
        for _ in range(26):
            mid = 0.5 * (lo + hi)
            pos_ = net_force(mid) > 0
            lo = np.where(pos_, mid, lo)
            hi = np.where(pos_, hi, mid)
        stall = (f_lo <= 0) & moving
        k_c = np.where(stall | ~moving, 0.0, 0.5 * (lo + hi))
        return np.stack([k_c, k_c], axis=1), stall

    def advance(p0: float, kk: FloatArray, pitch_c: FloatArray, sl: slice) -> FloatArray:
        vb = 0.5 * (kk[:, 0] * g_side[sl, 0] + kk[:, 1] * g_side[sl, 1])
        pos: FloatArray = p0 + np.concatenate([[0.0], np.cumsum((vb * np.cos(pitch_c))[:-1] * dt)])
        return pos

    # Picard iteration on windows of the run: the trajectory p(t) sets pitch, loads and the soil
    # under each wheel, which set the speed factors k(t), which integrate to p(t). Windows keep it
    # converging where the rover stalls.
    p = np.zeros(n_t)
    k = np.ones((n_t, 2))
    pitch = np.zeros(n_t)
    cosd = np.ones((n_t, n))
    sind = np.zeros((n_t, n))
    loads = np.zeros((n_t, n))
    stren = np.ones((n_t, n))
    stalled = np.zeros(n_t, dtype=bool)
    win = max(2, int(round(5.0 / dt)))
    for a0 in range(0, n_t, win):
        sl = slice(a0, min(n_t, a0 + win))
        p0 = p[a0]
        k_c = np.repeat(k[a0 - 1][None, :] if a0 > 0 else np.ones((1, 2)), sl.stop - a0, axis=0)
        p_c = advance(p0, k_c, np.zeros(sl.stop - a0), sl)
        for _ in range(picard_iterations):
            pitch_c, cd, sd, ld, rs, sf = state(p_c, sl, k_c)
            k_c, st_c = solve_k(sl, cd, sd, ld, rs, sf)
            p_new = advance(p0, k_c, pitch_c, sl)
            done = float(np.max(np.abs(p_new - p_c))) < 1e-5
            p_c = p_new
            if done:
                break
        p[sl], k[sl], pitch[sl], cosd[sl], sind[sl], loads[sl], stren[sl], stalled[sl] = (
            p_c,
            k_c,
            pitch_c,
            cd,
            sd,
            ld,
            sf,
            st_c,
        )
        if sl.stop < n_t:
            vb_last = 0.5 * (k_c[-1, 0] * g_side[sl.stop - 1, 0] + k_c[-1, 1] * g_side[sl.stop - 1, 1])
            p[sl.stop] = p_c[-1] + vb_last * math.cos(float(pitch_c[-1])) * dt

    # final per-wheel state
    k_wheel = np.where(np.array([w.side == "left" for w in rover.wheels])[None, :], k[:, :1], k[:, 1:])
    v_i = k_wheel * g_speed / cosd
    slip = slip_from_speeds(v_i, rim)
    slip = np.where(np.abs(rim) < 1e-12, 0.0, slip)
    torque = np.zeros((n_t, n))
    sink = np.zeros((n_t, n))
    for j in range(n):
        _, torque[:, j], sink[:, j] = wheel_tab[j].lookup_scaled(slip[:, j], loads[:, j], stren[:, j])
    v_left, v_right = k[:, 0] * g_side[:, 0], k[:, 1] * g_side[:, 1]
    v_b = 0.5 * (v_left + v_right)
    yaw_rate = (v_right - v_left) / b_track + _slip_yaw_rate(sc, rover, slip, loads, stren, sink, v_b, wheel_tab)
    yaw = np.concatenate([[0.0], np.cumsum(yaw_rate[:-1] * dt)])
    ds = v_b * np.cos(pitch) * dt
    x = np.concatenate([[0.0], np.cumsum((ds * np.cos(yaw))[:-1])])
    y = np.concatenate([[0.0], np.cumsum((ds * np.sin(yaw))[:-1])])
    z = terrain_height_m(sc.terrain, p)

    # end of path
    end = n_t
    if sc.stop_at_m is not None:
        reached = np.nonzero(p >= sc.stop_at_m)[0]
        if reached.size:
            end = int(reached[0]) + 1
    sl = slice(0, end)
    t, v_c, w_c, omega, steer_true, slip, sink, loads, torque = (
        np.asarray(a[sl], dtype=np.float64) for a in (t, v_c, w_c, omega, steer_true, slip, sink, loads, torque)
    )
    v_b, yaw_rate, yaw, pitch, stalled = v_b[sl], yaw_rate[sl], yaw[sl], pitch[sl], stalled[sl]
    pos = np.stack([x[sl], y[sl], z[sl]], axis=1)
    n_t = t.size

    # ---- sensors: encoders
    cpr = np.array([w.encoder_counts_per_rev for w in rover.wheels])
    angle = np.concatenate([np.zeros((1, n)), np.cumsum(omega[:-1] * dt, axis=0)])
    counts = np.floor(angle * cpr[None, :] / (2 * math.pi) + rng.uniform(0, 1, n)[None, :])
    steer_meas = steer_true + rng.standard_normal((n_t, n)) * nz.steer_noise_rad
    if nz.steer_lsb_rad > 0:
        steer_meas = np.round(steer_meas / nz.steer_lsb_rad) * nz.steer_lsb_rad
    steer_meas = np.where(steerable[None, :], steer_meas, 0.0)

    # ---- motor currents: T_motor = G eta k_t (I - I_0), summed over the wheels a motor drives
    motor_ids = rover.motor_ids
    m = len(motor_ids)
    cur = np.zeros((n_t, m))
    for mi, mid in enumerate(motor_ids):
        mc = rover.motor(mid)
        idx = [j for j, w in enumerate(rover.wheels) if w.motor == mid]
        tq = torque[:, idx].sum(axis=1)
        shaft_rate = omega[:, idx].mean(axis=1) * mc.gear_ratio
        i_load = tq / (mc.gear_ratio * mc.efficiency * mc.torque_constant_nm_a)
        i_true = i_load + mc.no_load_current_a * np.sign(np.where(shaft_rate == 0, 1.0, shaft_rate))
        # commutation ripple at the motor's electrical frequency (3 slots assumed), random phase
        phase = np.concatenate([[0.0], np.cumsum(shaft_rate[:-1] * dt)]) * 3.0 + rng.uniform(0, 2 * math.pi)
        ripple = nz.current_ripple_fraction * np.abs(i_true) * np.sin(phase)
        cur[:, mi] = np.abs(i_true + ripple + rng.standard_normal(n_t) * nz.current_noise_a)
    if nz.current_lsb_a > 0:
        cur = np.round(cur / nz.current_lsb_a) * nz.current_lsb_a

    # ---- IMU at its own rate
    t_imu = np.arange(0.0, t[-1] + 1e-9, 1.0 / nz.imu_rate_hz)
    n_i = t_imu.size
    pitch_i = np.interp(t_imu, t, pitch)
    yaw_rate_i = np.interp(t_imu, t, yaw_rate)
    pitch_rate_i = np.gradient(pitch_i, t_imu) if n_i > 2 else np.zeros(n_i)
    v_i_imu = np.interp(t_imu, t, v_b)
    ax_i = np.gradient(v_i_imu, t_imu) if n_i > 2 else np.zeros(n_i)
    bias = rng.standard_normal(3) * nz.gyro_bias_rad_s
    walk = (
        np.cumsum(rng.standard_normal((n_i, 3)), axis=0)
        * nz.gyro_bias_walk_rad_s_per_sqrt_s
        * math.sqrt(1.0 / nz.imu_rate_hz)
    )
    gyro = np.stack([np.zeros(n_i), pitch_rate_i * -1.0, yaw_rate_i], axis=1)  # y left: nose-up = -wy
    gyro = gyro + bias[None, :] + walk + rng.standard_normal((n_i, 3)) * nz.gyro_noise_rad_s
    g = GRAVITY_M_S2
    acc = np.stack([ax_i + g * np.sin(pitch_i), v_i_imu * yaw_rate_i, g * np.cos(pitch_i)], axis=1)
    acc = acc + rng.standard_normal((n_i, 3)) * nz.accel_noise_m_s2
    roll_m = rng.standard_normal(n_i) * nz.attitude_noise_rad
    pitch_m = pitch_i + rng.standard_normal(n_i) * nz.attitude_noise_rad

    # ---- commands
    t_cmd = np.arange(0.0, t[-1] + 1e-9, 1.0 / nz.command_rate_hz)
    vc_cmd, wc_cmd = _command(sc, t_cmd)

    aws = aws_truth(v_b, v_c, slip, sc.aws_threshold)
    true_rate = omega
    return SimRun(
        scenario=sc,
        t_s=t,
        counts=counts,
        steer_rad=steer_meas,
        current_a=cur,
        t_imu_s=t_imu,
        gyro_rad_s=gyro,
        accel_m_s2=acc,
        roll_rad=roll_m,
        pitch_rad=pitch_m,
        t_cmd_s=t_cmd,
        cmd_speed_m_s=vc_cmd,
        cmd_turn_rad_s=wc_cmd,
        pos_m=pos,
        yaw_rad=yaw,
        true_pitch_rad=pitch,
        body_speed_m_s=v_b,
        nominal_speed_m_s=v_c,
        yaw_rate_rad_s=yaw_rate,
        slip=slip,
        sinkage_m=sink,
        load_n=loads,
        torque_nm=torque,
        true_rate_rad_s=true_rate,
        aws=aws,
        stalled=stalled,
    )


def run_metadata(run: SimRun) -> dict[str, str]:
    """The ``slipmon`` metadata record of a simulated log (configs as TOML text, provenance)."""
    from pathlib import Path

    sc = run.scenario
    meta = {
        "source": "simulated",
        "ground_truth": "simulated",
        "scenario": sc.name,
        "scenario_description": sc.description,
        "seed": str(sc.seed),
        "rover": sc.rover.name,
        "soil": sc.soil.name,
        "rover_toml": Path(sc.rover_source).read_text(),
        "soil_toml": Path(sc.soil_source).read_text(),
        "aws_threshold": repr(sc.aws_threshold),
        "simulator": "monitor.sim.world (Wong-Reece / Bekker / Janosi-Hanamoto, quasi-static)",
    }
    return meta
