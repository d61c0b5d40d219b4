"""Current indicator (CI): are the drive motors drawing the maximum traction current?

Reina et al. 2006, Sec. II-C, Eq. 2-4. The soil can take at most
F_max = A c + W tan(phi) of shear force under a wheel (Coulomb-Mohr, Eq. 2); the
motor current that produces it is the maximum traction current I_max. A wheel
whose current sits within dI + C_theta |theta| of I_max (Eq. 4) is at the soil's
limit and slips; the CI's AWS condition holds when every non-excluded motor does.

Model of I_max (unless the config gives measured values per motor, as the paper
allows), docs/indicators.md: per wheel, vertical load W from the suspension lever rule
at the IMU pitch (:func:`~monitor.indicators.equations.suspension_loads_n`) times
cos(roll); static sinkage z0 from Bekker's pressure-sinkage law; contact arc from the
entry angle theta_1 = acos(1 - z0/R) to the rear angle -lambda theta_1 (lambda: the
terrain's ``rear_contact_ratio``), patch A = b R theta_1 (1 + lambda); F_max by Eq. 2;
with ``full_slip_shear`` (default) F_max times the Janosi-Hanamoto share of it that
the soil mobilises at 100 % slip over that contact length
(:func:`~monitor.indicators.equations.shear_mobilization`; Eq. 3 is "the condition of
total slippage"); times the terrain's measured ``traction_factor`` (the paper's
"I_max can be determined experimentally for a given terrain": ``slipmon
calibrate-current``). A motor driving several wheels (skid-steer) needs the sum of
their rim torques; I_max through the gearbox and motor constants
(:func:`~monitor.indicators.equations.max_traction_current`).

Fuzzification: u = |I_max - I| / (dI + C_theta |theta|) (u <= 1 is the crisp
condition); each motor's confidence falls piecewise-linearly from 1 at
``u_full`` through 0.5 at u = 1 to 0 at ``u_zero``; the CI confidence is the min
over motors (the fuzzy AND of "all motors meet Eq. 4").
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

from monitor.config import RoverConfig, SoilConfig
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
        self.traction = self.settings.traction(soil.name)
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
        self._measured = np.array([measured.get(m.id, np.nan) for m in rover.motors])
        n = soil.sinkage_exponent
        if n >= 3:
            raise ValueError(f"soil {soil.name!r}: sinkage exponent n must be < 3 for the CI")
        # per wheel (all of them: the lever rule needs the whole rover; the included motors' columns
        # are kept at the end): its motor column, W at level (used when load_transfer is off), R, b,
        # the Bekker static-sinkage coefficient (validated once here)
        sink_coef = []
        for w in rover.wheels:
            stiffness = soil.k_c + w.width_m * soil.k_phi
            if stiffness <= 0:
                raise ValueError(f"soil {soil.name!r}: k_c + b k_phi must be > 0 for the CI")
            sink_coef.append(3.0 / ((3.0 - n) * stiffness * math.sqrt(2.0 * w.radius_m)))
        self._wheel_to_motor = np.zeros((len(rover.wheels), len(rover.motors)))
        for i, w in enumerate(rover.wheels):
            self._wheel_to_motor[i, rover.motor_ids.index(w.motor)] = 1.0
        self._suspension = eq.SuspensionLoads(rover)
        self._level_load_n = np.array([rover.weight_n * w.load_fraction for w in rover.wheels])
        self._radius = np.array([w.radius_m for w in rover.wheels])
        self._width = np.array([w.width_m for w in rover.wheels])
        self._sink_coef = np.array(sink_coef)
        self._sink_exp = 2.0 / (2.0 * n + 1.0)
        self._tan_phi = math.tan(soil.friction_angle_rad)
        # I = torque / (N eta k_t) + I_0 per motor
        self._amps_per_nm = np.array([1.0 / (m.gear_ratio * m.efficiency * m.torque_constant_nm_a)
                                      for m in rover.motors])
        self._no_load_a = np.array([m.no_load_current_a for m in rover.motors])
        membership = self.settings.membership
        self._u = np.array([membership[0], 1.0, membership[1]])
        self._mu = np.array([1.0, 0.5, 0.0])

    def wheel_loads_n(self, pitch_rad: float | FloatArray = 0.0, roll_rad: float | FloatArray = 0.0) -> FloatArray:
        """Normal load W [N] of each wheel in rover order, shape (B, n_wheels).

        With ``load_transfer`` (default) the suspension lever rule at the IMU pitch
        (:func:`~monitor.indicators.equations.suspension_loads_n`: climbing unloads the front
        wheels and loads the centre and rear ones), times cos(roll); otherwise the level split
        times cos(pitch) cos(roll).
        """
        pitch = np.atleast_1d(np.asarray(pitch_rad, dtype=np.float64)).ravel()
        roll = np.broadcast_to(np.atleast_1d(np.asarray(roll_rad, dtype=np.float64)).ravel(), pitch.shape)
        if self.settings.load_transfer:
            loads = self._suspension(pitch)
            return np.asarray(loads * np.maximum(np.cos(roll), 0.0)[:, None], dtype=np.float64)
        tilt = np.maximum(np.cos(pitch) * np.cos(roll), 0.0)
        return np.asarray(tilt[:, None] * self._level_load_n[None, :], dtype=np.float64)

    def max_traction_current_a(self, pitch_rad: float | FloatArray = 0.0,
                               roll_rad: float | FloatArray = 0.0) -> FloatArray:
        """I_max per included motor (:attr:`motor_ids`) [A] at the given attitude (measured values where configured).

        Scalars give shape (n_motors,); arrays of B attitudes give (B, n_motors). The same
        equations as :mod:`monitor.indicators.equations` (tested equal), vectorised over the
        wheels, with the constants and the validation done once at construction: this runs
        per sample. Per wheel: Bekker static sinkage z, entry angle theta_1 = acos(1 - z/R),
        contact length l = R theta_1 (1 + lambda), patch A = b l, Eq. 2 F = A c + W tan(phi),
        times the Janosi-Hanamoto share mobilised at 100 % slip over l (``full_slip_shear``)
        and the terrain's calibrated ``traction_factor``; a motor sums its wheels' torques F R.
        """
        pitch = np.asarray(pitch_rad, dtype=np.float64)
        roll = np.asarray(roll_rad, dtype=np.float64)
        if not (np.isfinite(pitch).all() and np.isfinite(roll).all()):
            raise ValueError("pitch_rad/roll_rad: non-finite value (NaN or inf)")
        shape = np.broadcast_shapes(pitch.shape, roll.shape)
        w_n = self.wheel_loads_n(np.broadcast_to(pitch, shape), np.broadcast_to(roll, shape))  # (B, n_w)
        r = self._radius
        # Bekker static sinkage (x^e as exp(e log x): several times faster than a float power)
        z = np.maximum(np.exp(self._sink_exp * np.log(np.maximum(w_n * self._sink_coef, 1e-300))),
                       self.settings.min_sinkage_m)
        theta1 = np.arccos(1.0 - np.minimum(z, r) / r)
        length = r * theta1 * (1.0 + self.traction.rear_contact_ratio)                       # contact length
        force = self._width * length * self.soil.cohesion_pa + w_n * self._tan_phi            # Eq. 2
        if self.settings.full_slip_shear:
            jj = length / self.soil.shear_modulus_m                                           # s l / K at s = 1
            safe = np.where(jj > 1e-12, jj, 1.0)
            force = force * np.where(jj > 1e-12, 1.0 - (1.0 - np.exp(-jj)) / safe, 0.5 * jj)
        torque = (force * r) @ self._wheel_to_motor                                           # (B, n_motors)
        i_max = self.traction.traction_factor * torque * self._amps_per_nm + self._no_load_a
        measured = np.isfinite(self._measured)
        if measured.any():
            i_max = np.where(measured[None, :], self._measured[None, :], i_max)
        i_max = i_max[:, self._motor_index]
        return np.asarray(i_max.reshape(shape + (len(self.motor_ids),)), dtype=np.float64)

    def margins(self, current_a: FloatArray, pitch_rad: FloatArray, i_max_a: FloatArray) -> FloatArray:
        """u per motor: currents (B, n_all_motors) in rover motor order, pitch (B,), I_max (B, n_incl)."""
        i = current_a[..., self._motor_index]
        dI = self.settings.delta_fraction * i_max_a
        return np.abs(i_max_a - i) / (dI + self.settings.c_theta_a_rad * np.abs(pitch_rad)[..., None])

    def membership(self, u: FloatArray) -> FloatArray:
        return np.asarray(np.interp(u, self._u, self._mu), dtype=np.float64)

    def confidences(self, current_a: FloatArray, pitch_rad: FloatArray,
                    i_max_a: FloatArray) -> tuple[FloatArray, npt.NDArray[np.bool_], FloatArray]:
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
