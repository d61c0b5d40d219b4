"""Closed-form equations of the AWS indicators (Reina et al. 2006, Sec. II).

Pure functions on floats or numpy arrays; invalid arguments raise ``ValueError``
naming the argument.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

__all__ = [
    "longitudinal_speeds",
    "encoder_turn_rate",
    "bekker_static_sinkage",
    "contact_angle_from_sinkage",
    "contact_patch_area",
    "max_tractive_force",
    "shear_mobilization",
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


def contact_patch_area(sinkage_m: ArrayLike, width_m: float, radius_m: float) -> ArrayLike:
    """Contact patch A = b R theta0 of a rigid wheel: the wetted arc from the bottom to the entry angle.

    This is the area over which soil shear acts in Eq. 2 (the rear arc of a rigid
    wheel on sand is small and neglected, as in Bekker's analysis).
    """
    b = float(_positive("width_m", width_m))
    r = float(_positive("radius_m", radius_m))
    theta0 = np.asarray(contact_angle_from_sinkage(sinkage_m, r))
    return _out(b * r * theta0)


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
