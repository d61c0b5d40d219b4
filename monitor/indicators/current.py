"""Current indicator (CI): are the drive motors drawing the maximum traction current?

Reina et al. 2006, Sec. II-C, Eq. 2-4. The soil can take at most
F_max = A c + W tan(phi) of shear force under a wheel (Coulomb-Mohr, Eq. 2); the
motor current that produces it is the maximum traction current I_max. A wheel
whose current sits within dI + C_theta |theta| of I_max (Eq. 4) is at the soil's
limit and slips; the CI's AWS condition holds when every non-excluded motor does.

Model of I_max (unless the config gives measured values per motor, as the paper
allows): per wheel, vertical load W = m g f cos(pitch) cos(roll) from the config's
load split f; static sinkage z0 from Bekker's pressure-sinkage law; contact patch
A = b R acos(1 - z0/R) (wetted arc times width); F_max by Eq. 2; a motor driving
several wheels (skid-steer) needs the sum of their rim torques; I_max through the
gearbox and motor constants (see :func:`~monitor.indicators.equations.max_traction_current`).
With ``full_slip_shear`` (default) F_max is scaled by the Janosi-Hanamoto share of it
that a wheel of contact length l can mobilise at 100 % slip
(:func:`~monitor.indicators.equations.shear_mobilization`): Eq. 3 is "the condition of
total slippage", and for small wheels (l of a few K) Eq. 2 alone overestimates it.

Fuzzification: u = |I_max - I| / (dI + C_theta |theta|) (u <= 1 is the crisp
condition); each motor's confidence falls piecewise-linearly from 1 at
``u_full`` through 0.5 at u = 1 to 0 at ``u_zero``; the CI confidence is the min
over motors (the fuzzy AND of "all motors meet Eq. 4").
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

from monitor.config import GRAVITY_M_S2, RoverConfig, SoilConfig
from monitor.indicators import equations as eq
from monitor.status import IndicatorStatus, Level

__all__ = ["CurrentIndicator"]

FloatArray = npt.NDArray[np.float64]


class CurrentIndicator:
    """The CI for one rover on one soil. Stateless."""

    name = "current"

    def __init__(self, rover: RoverConfig, soil: SoilConfig) -> None:
        self.rover = rover
        self.soil = soil
        self.settings = rover.current
        measured = self.settings.max_traction_current_a or {}
        included = []
        for m in rover.motors:
            wheels = [w for w in rover.wheels if w.motor == m.id]
            if all(w.current_indicator for w in wheels):
                included.append(m.id)
        self.motor_ids = tuple(included)
        self._motor_index = np.array([rover.motor_ids.index(m) for m in included], dtype=np.intp)
        self.applicable = bool(included)
        self.not_applicable_reason = "" if included else "every motor is excluded from the current indicator"
        self._measured = np.array([measured.get(m, np.nan) for m in included])
        # Per included motor: its wheels' (load fraction, width, radius), and the motor constants.
        self._wheels = [[(w.load_fraction, w.width_m, w.radius_m) for w in rover.wheels if w.motor == m]
                        for m in included]
        self._motors = [rover.motor(m) for m in included]
        # per wheel: weight [N], b, R, Bekker coefficient and exponent, b R, 1/K (validated once here)
        n, stiffness = soil.sinkage_exponent, None
        self._tan_phi = math.tan(soil.friction_angle_rad)
        self._wheel_consts = []
        for wheels in self._wheels:
            consts = []
            for load_fraction, width, radius in wheels:
                stiffness = soil.k_c + width * soil.k_phi
                if stiffness <= 0 or n >= 3:
                    raise ValueError(f"soil {soil.name!r}: k_c + b k_phi must be > 0 and n < 3 for the CI")
                consts.append((rover.mass_kg * GRAVITY_M_S2 * load_fraction, width, radius,
                               3.0 / ((3.0 - n) * stiffness * math.sqrt(2.0 * radius)), 2.0 / (2.0 * n + 1.0),
                               width * radius, 1.0 / soil.shear_modulus_m))
            self._wheel_consts.append(consts)
        membership = self.settings.membership
        self._u = np.array([membership[0], 1.0, membership[1]])
        self._mu = np.array([1.0, 0.5, 0.0])

    def max_traction_current_a(self, pitch_rad: float | FloatArray = 0.0,
                               roll_rad: float | FloatArray = 0.0) -> FloatArray:
        """I_max per included motor [A] at the given attitude (measured values where configured).

        Scalars give shape (n_motors,); arrays of B attitudes give (B, n_motors). The same
        equations as :mod:`monitor.indicators.equations` (tested equal), with the per-wheel
        constants and the validation done once at construction: this runs per sample.
        """
        pitch = np.asarray(pitch_rad, dtype=np.float64)
        roll = np.asarray(roll_rad, dtype=np.float64)
        if not (np.isfinite(pitch).all() and np.isfinite(roll).all()):
            raise ValueError("pitch_rad/roll_rad: non-finite value (NaN or inf)")
        tilt = np.maximum(np.cos(pitch) * np.cos(roll), 0.0)
        cols = []
        for j, wheels in enumerate(self._wheel_consts):
            if math.isfinite(self._measured[j]):
                cols.append(np.full(tilt.shape, self._measured[j]))
                continue
            torque = np.zeros(tilt.shape)
            for weight_n, width, radius, sink_coef, sink_exp, area_coef, k_ratio in wheels:
                w_n = weight_n * tilt
                z = np.maximum((w_n * sink_coef) ** sink_exp, self.settings.min_sinkage_m)  # Bekker static sinkage
                theta0 = np.arccos(1.0 - np.minimum(z, radius) / radius)
                area = area_coef * theta0                                                  # b R theta0
                force = area * self.soil.cohesion_pa + w_n * self._tan_phi                 # Eq. 2
                if self.settings.full_slip_shear:
                    jj = radius * theta0 * k_ratio                                         # s l / K at s = 1
                    force = force * np.where(jj > 1e-12, 1.0 - (1.0 - np.exp(-jj)) / np.where(jj > 1e-12, jj, 1.0),
                                             0.5 * jj)
                torque = torque + force * radius
            m = self._motors[j]
            cols.append(torque / (m.gear_ratio * m.efficiency) / m.torque_constant_nm_a + m.no_load_current_a)
        return np.stack(cols, axis=-1)

    def margins(self, current_a: FloatArray, pitch_rad: FloatArray, i_max_a: FloatArray) -> FloatArray:
        """u per motor: currents (B, n_all_motors) in rover motor order, pitch (B,), I_max (B, n_incl)."""
        i = current_a[..., self._motor_index]
        dI = self.settings.delta_fraction * i_max_a
        return np.abs(i_max_a - i) / (dI + self.settings.c_theta_a_rad * np.abs(pitch_rad)[..., None])

    def membership(self, u: FloatArray) -> FloatArray:
        return np.interp(u, self._u, self._mu)

    def confidences(self, current_a: FloatArray, pitch_rad: FloatArray,
                    i_max_a: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Batch: returns confidence (B,), flag (B,) bool, margins u (B, n_incl)."""
        u = self.margins(current_a, pitch_rad, i_max_a)
        conf = np.min(self.membership(u), axis=-1)
        return conf, np.all(u <= 1.0, axis=-1), u

    def status_from(self, i: int, conf: FloatArray, flag: npt.NDArray[np.bool_], u: FloatArray,
                    current_a: FloatArray, i_max_a: FloatArray, pitch: FloatArray, stamp_s: float | None,
                    level: Level = Level.OK, reason: str = "") -> IndicatorStatus:
        values: dict[str, float] = {"pitch_rad": float(pitch[i])}
        for j, m in enumerate(self.motor_ids):
            values[f"current_{m}_a"] = float(current_a[i, self._motor_index[j]])
            values[f"i_max_{m}_a"] = float(i_max_a[i, j])
            values[f"margin_{m}"] = float(u[i, j])
        return IndicatorStatus(name=self.name, level=level, confidence=float(conf[i]), flag=bool(flag[i]),
                               reason=reason, stamp_s=stamp_s, values=values)

    def evaluate(self, current_a: FloatArray, pitch_rad: float = 0.0, roll_rad: float = 0.0,
                 stamp_s: float | None = None) -> IndicatorStatus:
        """CI status for one sample: motor currents in rover motor order [A], IMU pitch/roll [rad]."""
        if not self.applicable:
            return IndicatorStatus.unusable(self.name, Level.NOT_APPLICABLE, self.not_applicable_reason, stamp_s)
        cur = np.asarray(current_a, dtype=np.float64)
        if cur.shape != (len(self.rover.motors),):
            raise ValueError(f"current_a: expected {len(self.rover.motors)} values (one per motor), got {cur.shape}")
        if not np.all(np.isfinite(cur)):
            raise ValueError("current_a: non-finite value (NaN or inf)")
        if not (math.isfinite(pitch_rad) and math.isfinite(roll_rad)):
            raise ValueError("pitch_rad/roll_rad: non-finite value (NaN or inf)")
        imax = self.max_traction_current_a(pitch_rad, roll_rad)[None, :]
        pitch = np.array([pitch_rad])
        conf, flag, u = self.confidences(cur[None, :], pitch, imax)
        return self.status_from(0, conf, flag, u, cur[None, :], imax, pitch, stamp_s)
