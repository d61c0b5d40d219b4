"""Closed-form equations of the AWS indicators (Reina et al. 2006, Sec. II).

Pure functions on floats or numpy arrays; invalid arguments raise ``ValueError``
naming the argument.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

from monitor.config import RoverConfig

__all__ = [
    "longitudinal_speeds",
    "encoder_turn_rate",
    "bekker_static_sinkage",
    "contact_angle_from_sinkage",
    "contact_patch_area",
    "SuspensionLoads",
    "suspension_loads_n",
    "max_tractive_force",
    "shear_mobilization",
    "arc_shear_mobilization",
    "max_traction_current",
    "current_slip_margin",
]

ArrayLike = float | npt.NDArray[np.float64]


def _finite(name: str, value: ArrayLike) -> npt.NDArray[np.float64]:
    a = np.asarray(value, dtype=np.float64)
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name}: non-finite value (NaN or inf)")
    return a


def _positive(name: str, value: ArrayLike) -> npt.NDArray[np.float64]:
    a = _finite(name, value)
    if np.any(a <= 0):
        raise ValueError(f"{name}: must be > 0, got {value}")
    return a


def _out(a: npt.NDArray[np.float64]) -> ArrayLike:
    return float(a) if a.ndim == 0 else a


def longitudinal_speeds(speed_m_s: ArrayLike, steer_rad: ArrayLike) -> ArrayLike:
    """V' = V cos(phi): the projection of each wheel's velocity on the body's longitudinal axis.

    ``speed_m_s`` is the wheel's linear speed along its own heading (rim speed,
    omega * r); ``steer_rad`` the steering angle measured from the body x axis.
    On a rigid rover that does not slip, all wheels of one side have the same V'.
    """
    v = _finite("speed_m_s", speed_m_s)
    phi = _finite("steer_rad", steer_rad)
    try:
        return _out(v * np.cos(phi))
    except ValueError as e:
        raise ValueError(f"speed_m_s and steer_rad: shapes {v.shape} and {phi.shape} do not match") from e


def encoder_turn_rate(d_right_m: ArrayLike, steer_right_rad: ArrayLike, d_left_m: ArrayLike,
                      steer_left_rad: ArrayLike, track_width_m: float, period_s: float) -> ArrayLike:
    """Eq. 1: rate of turn of the body from one left/right wheel pair.

    omega_Enc = (d_r cos(phi_r) - d_l cos(phi_l)) / (b T), CCW positive (body z up),
    with d the distance each wheel travelled in the sampling interval T.
    """
    b = float(_positive("track_width_m", track_width_m))
    t = float(_positive("period_s", period_s))
    dr = _finite("d_right_m", d_right_m)
    dl = _finite("d_left_m", d_left_m)
    pr = _finite("steer_right_rad", steer_right_rad)
    pl = _finite("steer_left_rad", steer_left_rad)
    return _out((dr * np.cos(pr) - dl * np.cos(pl)) / (b * t))


def bekker_static_sinkage(load_n: ArrayLike, width_m: float, radius_m: float, sinkage_exponent: float,
                          k_c: float, k_phi: float) -> ArrayLike:
    """Static sinkage of a rigid wheel by Bekker's pressure-sinkage law.

    With p = (k_c / b + k_phi) z^n and a contact arc approximated by its chord
    (Bekker 1969; Wong 2001, Eq. 2.62):

        z0 = [ 3 W / ((3 - n) (k_c + b k_phi) sqrt(D)) ]^(2 / (2n + 1)),  D = 2 R.

    Returns metres; 0 for zero load. Raises for a soil with k_c + b k_phi <= 0 or n >= 3.
    """
    w = _finite("load_n", load_n)
    if np.any(w < 0):
        raise ValueError(f"load_n: must be >= 0, got {load_n}")
    b = float(_positive("width_m", width_m))
    r = float(_positive("radius_m", radius_m))
    n = float(_positive("sinkage_exponent", sinkage_exponent))
    if n >= 3:
        raise ValueError(f"sinkage_exponent: must be < 3, got {n}")
    stiffness = k_c + b * k_phi
    if not math.isfinite(stiffness) or stiffness <= 0:
        raise ValueError(f"k_c + b k_phi must be > 0, got {stiffness}")
    z = (3.0 * w / ((3.0 - n) * stiffness * math.sqrt(2.0 * r))) ** (2.0 / (2.0 * n + 1.0))
    return _out(z)


def contact_angle_from_sinkage(sinkage_m: ArrayLike, radius_m: float) -> ArrayLike:
    """Entry contact angle theta = acos(1 - z/R) of a rigid wheel sunk by z (z clipped to [0, R])."""
    r = float(_positive("radius_m", radius_m))
    z = _finite("sinkage_m", sinkage_m)
    if np.any(z < 0):
        raise ValueError(f"sinkage_m: must be >= 0, got {sinkage_m}")
    return _out(np.arccos(1.0 - np.minimum(z, r) / r))


def contact_patch_area(sinkage_m: ArrayLike, width_m: float, radius_m: float,
                       rear_ratio: float = 0.0) -> ArrayLike:
    """Contact patch A = b R theta1 (1 + lambda) of a rigid wheel sunk by z, theta1 = acos(1 - z/R).

    The contact arc runs from the entry angle theta1 in front of the bottom dead centre to
    the rear (exit) angle theta2 = -lambda theta1 behind it (Wong & Reece 1967; Wong 2001,
    Sec. 2.7): soil that rebounds behind the bottom still bears on the rim and is sheared.
    ``rear_ratio`` = lambda = 0 is Bekker's classic front-arc patch; it is a property of the
    wheel on its soil (0.6 for a 50-60 mm wheel on the CMU testbed sand, fitted to the
    testbed's measured drawbar pull, docs/sim.md). The contact length is ``A / b``.
    """
    b = float(_positive("width_m", width_m))
    r = float(_positive("radius_m", radius_m))
    lam = float(_finite("rear_ratio", rear_ratio))
    if not 0.0 <= lam < 1.0:
        raise ValueError(f"rear_ratio: must be in [0, 1), got {lam}")
    theta1 = np.asarray(contact_angle_from_sinkage(sinkage_m, r))
    return _out(b * r * theta1 * (1.0 + lam))


class SuspensionLoads:
    """Normal load per wheel from the body pitch: the suspension lever rule, precomputed for one rover.

    Lever rule through the suspension, with the level-ground ``load_fraction`` s defining the
    equivalent pivot positions: rocker-bogie for three axles per side (the rocker pivot carries
    the front wheel and the bogie pivot; the bogie carries centre and rear), rigid two-axle
    otherwise. The total normal load is ``m g cos(pitch)``; climbing (pitch > 0, nose up)
    moves the centre of gravity's ground projection rearward by ``h_cg tan(pitch)``, with
    ``h_cg`` the body origin's height over the contact points (from the wheel positions), so
    the front wheels unload and the centre and rear wheels take more. Loads are clipped at 0
    (lift-off). Moments of the tractive forces about the pivots are neglected. Other layouts
    keep their level split times ``cos(pitch)``.

    Every layout is written as ``W_j = m g cos(pitch) (p_j + q_j a_s)`` with the front share of
    wheel j's side ``a_s = clip(u_s - v_s tan(pitch), 0, 1)``; the constants come from the config.
    """

    def __init__(self, rover: RoverConfig) -> None:
        n = len(rover.wheels)
        h_cg = -float(np.mean([w.position_m[2] for w in rover.wheels]))
        p, q, side_of = np.zeros(n), np.zeros(n), np.zeros(n, dtype=np.intp)
        u: list[float] = []
        v: list[float] = []
        sides: dict[str, dict[str, int]] = {}
        for i, w in enumerate(rover.wheels):
            sides.setdefault(w.side, {})[w.axle] = i
        for ax in sides.values():
            f_side = sum(rover.wheels[i].load_fraction for i in ax.values())
            x = {a: rover.wheels[i].position_m[0] for a, i in ax.items()}
            f = {a: rover.wheels[i].load_fraction for a, i in ax.items()}
            k = len(u)
            if f_side > 0 and set(ax) == {"front", "center", "rear"}:
                x_b = x["rear"] + (x["center"] - x["rear"]) * f["center"] / max(f["center"] + f["rear"], 1e-12)
                x_p = x_b + (x["front"] - x_b) * f["front"] / f_side
                c_frac = (x_b - x["rear"]) / (x["center"] - x["rear"])
                u.append((x_p - x_b) / (x["front"] - x_b))
                v.append(h_cg / (x["front"] - x_b))
                for a, pp, qq in (("front", 0.0, 1.0), ("center", c_frac, -c_frac),
                                  ("rear", 1.0 - c_frac, -(1.0 - c_frac))):
                    p[ax[a]], q[ax[a]], side_of[ax[a]] = f_side * pp, f_side * qq, k
            elif f_side > 0 and len(ax) == 2 and "front" in ax and "rear" in ax:
                x_cg = (f["front"] * x["front"] + f["rear"] * x["rear"]) / f_side
                u.append((x_cg - x["rear"]) / (x["front"] - x["rear"]))
                v.append(h_cg / (x["front"] - x["rear"]))
                p[ax["front"]], q[ax["front"]], side_of[ax["front"]] = 0.0, f_side, k
                p[ax["rear"]], q[ax["rear"]], side_of[ax["rear"]] = f_side, -f_side, k
            else:
                u.append(0.0)
                v.append(0.0)
                for a, i in ax.items():
                    p[i], q[i], side_of[i] = f[a], 0.0, k
        self.weight_n = rover.weight_n
        self._p, self._q, self._side = p, q, side_of
        self._u, self._v = np.array(u), np.array(v)

    def __call__(self, pitch_rad: ArrayLike) -> npt.NDArray[np.float64]:
        """Loads [N], shape (T, n_wheels), for pitch [rad] of shape (T,) (or a scalar: T = 1)."""
        pitch = np.atleast_1d(_finite("pitch_rad", pitch_rad)).ravel()
        a = np.clip(self._u[None, :] - self._v[None, :] * np.tan(pitch)[:, None], 0.0, 1.0)  # (T, n_sides)
        share = self._p[None, :] + self._q[None, :] * a[:, self._side]
        return np.asarray(self.weight_n * np.cos(pitch)[:, None] * share, dtype=np.float64)


def suspension_loads_n(rover: RoverConfig, pitch_rad: ArrayLike) -> npt.NDArray[np.float64]:
    """Normal load per wheel [N] at body pitch ``pitch_rad`` (shape (T,) or scalar) -> shape (T, n_wheels).

    The lever rule of :class:`SuspensionLoads` (which see) for ``rover``.
    """
    return SuspensionLoads(rover)(pitch_rad)


def max_tractive_force(contact_area_m2: ArrayLike, cohesion_pa: float, load_n: ArrayLike,
                       friction_angle_rad: float) -> ArrayLike:
    """Eq. 2 (Coulomb-Mohr): F_max = A c + W tan(phi)."""
    a = _finite("contact_area_m2", contact_area_m2)
    w = _finite("load_n", load_n)
    c = float(_finite("cohesion_pa", cohesion_pa))
    phi = float(_finite("friction_angle_rad", friction_angle_rad))
    if np.any(a < 0):
        raise ValueError("contact_area_m2: must be >= 0")
    if np.any(w < 0):
        raise ValueError("load_n: must be >= 0")
    if c < 0:
        raise ValueError("cohesion_pa: must be >= 0")
    if not 0 <= phi < math.pi / 2:
        raise ValueError(f"friction_angle_rad: must be in [0, pi/2), got {phi}")
    return _out(a * c + w * math.tan(phi))


def shear_mobilization(slip: ArrayLike, contact_length_m: ArrayLike, shear_modulus_m: float) -> ArrayLike:
    """Fraction of F_max that a slipping wheel mobilises (Janosi-Hanamoto, integrated over the contact).

    The shear displacement grows from 0 at the entry point to j = s l at the exit, and
    tau = tau_max (1 - exp(-j/K)); averaged over the contact length l (Wong 2001, Eq. 2.56):

        F(s) / F_max = 1 - K / (s l) * (1 - exp(-s l / K)),

    which tends to 1 only when s l >> K. At full slip (s = 1) it is the share of Eq. 2's
    F_max that the soil can actually deliver to a wheel of contact length l.
    """
    s = _finite("slip", slip)
    length = _finite("contact_length_m", contact_length_m)
    k = float(_positive("shear_modulus_m", shear_modulus_m))
    if np.any(s < 0) or np.any(s > 1):
        raise ValueError(f"slip: must be in [0, 1], got {slip}")
    if np.any(length < 0):
        raise ValueError("contact_length_m: must be >= 0")
    j = s * length / k
    with np.errstate(divide="ignore", invalid="ignore"):
        frac = np.where(j > 1e-12, 1.0 - (1.0 - np.exp(-j)) / np.where(j > 1e-12, j, 1.0), 0.5 * j)
    return _out(frac)


def arc_shear_mobilization(slip: ArrayLike, theta1_rad: ArrayLike, radius_m: float, shear_modulus_m: float,
                           rear_ratio: float = 0.0, n_points: int = 257) -> ArrayLike:
    """Share of F_max a rigid wheel mobilises at slip ``slip``, with Wong's shear displacement on the arc.

    Along the contact arc, from the entry angle theta_1 to the rear angle theta_2 = -lambda
    theta_1, a rigid wheel shears the soil by (Wong & Reece 1967; Wong 2001, Eq. 2.55)

        j(theta) = R [(theta_1 - theta) - (1 - i)(sin theta_1 - sin theta)],

    which for a shallow contact (small theta_1) is i R (theta_1 - theta), the linear
    displacement behind :func:`shear_mobilization`. The second term is the arc longer than
    its chord: a wheel sunk deep (theta_1 of 0.6-0.8 rad, Fluffy on the CMU sand) shears the
    soil even at zero slip, and that shear carries the torque that overcomes the compaction
    resistance. With the shear strength taken uniform along the arc (as Eq. 2's F_max does),
    tau = tau_max sign(j) (1 - exp(-|j| / K)) averaged over the arc:

        F(i) / F_max = 1 / (theta_1 (1 + lambda)) int_{theta_2}^{theta_1} sign(j) (1 - e^{-|j|/K}) dtheta.

    Skidding (i < 0) uses Wong's kinematic ratio v / (R omega) = 1 / (1 + i) in place of
    1 - i; i = -1 (locked wheel) gives -1. At i = 1 it equals :func:`shear_mobilization` at
    s = 1 exactly (the displacement is linear then). Trapezoidal rule on ``n_points`` angles
    (the reference the current indicator's table is tested against).

    Parameters
    ----------
    slip : Wong's slip in [-1, 1], broadcast against ``theta1_rad``.
    theta1_rad : entry angle(s) [rad], in (0, pi/2].
    radius_m, shear_modulus_m : wheel radius R and Janosi-Hanamoto shear modulus K [m].
    rear_ratio : lambda in [0, 1).
    """
    s = _finite("slip", slip)
    th1 = _finite("theta1_rad", theta1_rad)
    r = float(_positive("radius_m", radius_m))
    k = float(_positive("shear_modulus_m", shear_modulus_m))
    lam = float(_finite("rear_ratio", rear_ratio))
    if np.any(s < -1) or np.any(s > 1):
        raise ValueError(f"slip: must be in [-1, 1], got {slip}")
    if np.any(th1 <= 0) or np.any(th1 > math.pi / 2):
        raise ValueError(f"theta1_rad: must be in (0, pi/2], got {theta1_rad}")
    if not 0.0 <= lam < 1.0:
        raise ValueError(f"rear_ratio: must be in [0, 1), got {lam}")
    if n_points < 3:
        raise ValueError(f"n_points: must be >= 3, got {n_points}")
    shape = np.broadcast_shapes(s.shape, th1.shape)
    # kinematic ratio v / (R omega); a locked wheel (s = -1) is set to -1 at the end
    rho = np.where(s >= 0, 1.0 - s, 1.0 / np.maximum(1.0 + s, 1e-12))[..., None]
    frac = np.linspace(1.0, -lam, n_points)                       # theta / theta_1, entry to exit
    th = th1[..., None] * frac                                     # the geometry: th1's shape only
    arc = (r / k) * (th1[..., None] - th)                          # R (theta_1 - theta) / K
    chord = (r / k) * (np.sin(th1[..., None]) - np.sin(th))         # R (sin theta_1 - sin theta) / K
    jk = arc - rho * chord                                         # j / K, broadcast over the slips
    tau = np.copysign(-np.expm1(-np.abs(jk)), jk)
    mean = (tau.sum(axis=-1) - 0.5 * (tau[..., 0] + tau[..., -1])) / (n_points - 1)
    return _out(np.where(np.broadcast_to(s, shape) <= -1.0, -1.0, np.broadcast_to(mean, shape)))


def max_traction_current(wheel_force_n: ArrayLike, radius_m: float, gear_ratio: float,
                         torque_constant_nm_a: float, efficiency: float, no_load_current_a: float) -> ArrayLike:
    """Maximum traction current: the motor current that delivers F_max at the rim.

    Wheel torque F R reaches the motor through the gearbox (ratio N, efficiency eta):
    tau_m = F R / (N eta); the current is I = tau_m / k_t + I_0.
    ``wheel_force_n`` may be the sum over the wheels one motor drives.
    """
    f = _finite("wheel_force_n", wheel_force_n)
    r = float(_positive("radius_m", radius_m))
    n = float(_positive("gear_ratio", gear_ratio))
    kt = float(_positive("torque_constant_nm_a", torque_constant_nm_a))
    eta = float(_positive("efficiency", efficiency))
    if eta > 1:
        raise ValueError(f"efficiency: must be <= 1, got {eta}")
    i0 = float(_finite("no_load_current_a", no_load_current_a))
    if i0 < 0:
        raise ValueError("no_load_current_a: must be >= 0")
    return _out(f * r / (n * eta) / kt + i0)


def current_slip_margin(i_max_a: ArrayLike, current_a: ArrayLike, delta_fraction: float,
                        c_theta_a_rad: float, pitch_rad: ArrayLike) -> ArrayLike:
    """Eq. 4 as a ratio: u = |I_max - I| / (dI + C_theta |theta|), dI = delta_fraction I_max.

    The wheel meets the slip condition |I_max - I| <= dI + C_theta |theta| exactly when u <= 1.
    The pitch enters by magnitude: on any slope less weight presses on the soil.
    """
    imax = _positive("i_max_a", i_max_a)
    i = _finite("current_a", current_a)
    d = float(_positive("delta_fraction", delta_fraction))
    ct = float(_finite("c_theta_a_rad", c_theta_a_rad))
    if ct < 0:
        raise ValueError("c_theta_a_rad: must be >= 0")
    th = _finite("pitch_rad", pitch_rad)
    return _out(np.abs(imax - i) / (d * imax + ct * np.abs(th)))
