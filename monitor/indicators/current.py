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
from typing import Any

import numpy as np
import numpy.typing as npt

from monitor.config import RoverConfig, SoilConfig
from monitor.indicators import equations as eq
from monitor.status import IndicatorStatus, Level

__all__ = ["CurrentIndicator"]

FloatArray = npt.NDArray[np.float64]


SLIP_OBSERVABLE_SIGMAS = 5.0   # current span (no thrust -> full slip) needed for a slip estimate, in noise sigmas


def _mobilised(x: FloatArray) -> FloatArray:
    """G(x) = 1 - (1 - e^-x) / x: the share of F_max a wheel mobilises at shear displacement ratio
    x = s l / K (Janosi-Hanamoto integrated over the contact length); G(0) = 0, increasing to 1."""
    safe = np.where(x > 1e-12, x, 1.0)
    return np.asarray(np.where(x > 1e-12, 1.0 - (1.0 - np.exp(-x)) / safe, 0.5 * x), dtype=np.float64)


# G on a dense grid, for inverting it with np.interp (G is smooth and increasing: the linear
# interpolation error of x is below 1e-6 relative on this grid)
_X_TABLE = np.concatenate([np.linspace(0.0, 1.0, 2001)[:-1], np.geomspace(1.0, 1e4, 6001)])
_G_TABLE = _mobilised(_X_TABLE)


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
        self._contact_cache: tuple[Any, Any] | None = None
        self._estimate_cache: tuple[Any, Any, Any] | None = None
        self._last_attitude: tuple[Any, Any] | None = None
        self._single_wheel_motors = bool(np.all(self._wheel_to_motor.sum(axis=0) <= 1.0))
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
        self._last_attitude = (pitch_rad, roll_rad)   # status_from finds the roll of these rows here
        pitch = np.asarray(pitch_rad, dtype=np.float64)
        roll = np.asarray(roll_rad, dtype=np.float64)
        if not (np.isfinite(pitch).all() and np.isfinite(roll).all()):
            raise ValueError("pitch_rad/roll_rad: non-finite value (NaN or inf)")
        shape = np.broadcast_shapes(pitch.shape, roll.shape)
        _, _, _, f_max, mobilised = self._contact(np.broadcast_to(pitch, shape), np.broadcast_to(roll, shape))
        force = f_max * mobilised if self.settings.full_slip_shear else f_max
        torque = (force * self._radius) @ self._wheel_to_motor                                # (B, n_motors)
        i_max = self.traction.traction_factor * torque * self._amps_per_nm + self._no_load_a
        measured = np.isfinite(self._measured)
        if measured.any():
            i_max = np.where(measured[None, :], self._measured[None, :], i_max)
        i_max = i_max[:, self._motor_index]
        return np.asarray(i_max.reshape(shape + (len(self.motor_ids),)), dtype=np.float64)

    def _contact(self, pitch: FloatArray, roll: FloatArray
                 ) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray, FloatArray]:
        """Per wheel (B, n_wheels): load W, static sinkage z, contact length l, Eq. 2 F_max over l,
        and the Janosi-Hanamoto share of F_max mobilised at 100 % slip, G(l / K).

        The last result is kept (one entry, keyed by the exact attitude values): the CI's
        I_max and the per-wheel estimates of the same sample share one computation."""
        key = (pitch.shape, pitch.tobytes(), roll.tobytes())
        if self._contact_cache is not None and self._contact_cache[0] == key:
            return self._contact_cache[1]
        w_n = self.wheel_loads_n(pitch, roll)
        r = self._radius
        # Bekker static sinkage (x^e as exp(e log x): several times faster than a float power)
        z = np.maximum(np.exp(self._sink_exp * np.log(np.maximum(w_n * self._sink_coef, 1e-300))),
                       self.settings.min_sinkage_m)
        theta1 = np.arccos(1.0 - np.minimum(z, r) / r)
        length = r * theta1 * (1.0 + self.traction.rear_contact_ratio)                       # contact length
        f_max = self._width * length * self.soil.cohesion_pa + w_n * self._tan_phi            # Eq. 2
        jj = length / self.soil.shear_modulus_m                                               # s l / K at s = 1
        mobilised = _mobilised(jj)
        out = (w_n, z, length, f_max, mobilised)
        self._contact_cache = (key, out)
        return out

    def wheel_estimates(self, current_a: FloatArray, pitch_rad: FloatArray,
                        roll_rad: FloatArray | None = None) -> tuple[FloatArray, FloatArray]:
        """Slip ratio and sinkage of every wheel from the motor currents and the attitude.

        The CI's own contact model, read the other way round: a wheel's thrust at slip s is the
        Janosi-Hanamoto shear integrated over its contact length l (Wong, *Theory of Ground
        Vehicles*, Eq. 2.56), F(s) = kappa F_max G(s l / K), G(x) = 1 - (1 - e^-x) / x, and the
        motor's current gives the thrust, F r = (I - I_0) N eta k_t summed over the motor's
        wheels. Solving for s gives the slip (negative for a braking torque); a current at or
        above the full-slip value gives s = +-1 (the wheel spins; the CI's Eq. 3 case). This is
        the "shear stress-shear displacement relationship" route to quantitative slippage that
        Reina et al. cite ([17]); it inherits the model's assumptions (static Bekker sinkage,
        rigid wheel, no rolling-resistance torque) and the current noise, and is scored against
        ground truth by ``slipmon evaluate``. Motors with a measured ``max_traction_current_a``
        scale the model's F_max to that current. Sinkage: the static Bekker sinkage z under the
        wheel's load, at most R (no slip-sinkage: a lower bound on a slipping wheel).

        Parameters
        ----------
        current_a : (B, n_motors) motor currents in rover motor order [A].
        pitch_rad, roll_rad : (B,) attitude [rad] (roll 0 when None).

        Returns
        -------
        slip (B, n_wheels) in [-1, 1], sinkage_m (B, n_wheels) [m], both in rover wheel order.
        Slip is NaN for a wheel whose current from no thrust to full slip spans less than
        ``SLIP_OBSERVABLE_SIGMAS`` times the config's ``current_noise_a`` (e.g. Fluffy's front
        wheels on a steep climb, with ~2 N of load): its slip is not observable from its current.
        """
        cur = np.atleast_2d(np.asarray(current_a, dtype=np.float64))
        pitch = np.atleast_1d(np.asarray(pitch_rad, dtype=np.float64))
        roll = np.zeros_like(pitch) if roll_rad is None else np.atleast_1d(np.asarray(roll_rad, dtype=np.float64))
        _, z, length, f_max, mobilised = self._contact(pitch, roll)
        measured = np.isfinite(self._measured)
        if measured.any():   # a measured I_max: the F_max that delivers it at full slip
            scale = np.full(len(self.rover.motors), self.traction.traction_factor)
            full = ((f_max * mobilised * self._radius) @ self._wheel_to_motor) * self._amps_per_nm
            with np.errstate(divide="ignore", invalid="ignore"):
                meas = (self._measured[None, :] - self._no_load_a[None, :]) / full
            wheel_scale = np.where(measured[None, :], meas, scale[None, :]) @ self._wheel_to_motor.T
            capacity = wheel_scale * f_max * self._radius
        else:
            capacity = (self.traction.traction_factor * self._radius) * f_max   # kappa F_max r per wheel [N m]
        torque = (cur - self._no_load_a[None, :]) / self._amps_per_nm[None, :]   # motor torque at the wheels
        jj = np.maximum(length / self.soil.shear_modulus_m, 1e-12)
        sign = np.sign(torque)
        demand = np.abs(torque)
        if self._single_wheel_motors:
            # one wheel per motor: G(s jj) = T / (kappa F_max r), inverted on a table of G
            t_w = demand @ self._wheel_to_motor.T
            ratio = np.where(capacity > 0, t_w / np.where(capacity > 0, capacity, 1.0), np.inf)
            g_full = mobilised
            x = np.interp(np.minimum(ratio, g_full), _G_TABLE, _X_TABLE)
            slip = np.where(ratio >= g_full, 1.0, np.minimum(x / jj, 1.0))
        else:
            # several wheels per motor (skid-steer): sum_i cap_i G(s jj_i) = T, s by bisection
            lo = np.zeros_like(demand)
            hi = np.ones_like(demand)
            full = (capacity * mobilised) @ self._wheel_to_motor
            for _ in range(40):
                mid = 0.5 * (lo + hi)
                s_w = mid @ self._wheel_to_motor.T
                got = (capacity * _mobilised(s_w * jj)) @ self._wheel_to_motor
                below = got < demand
                lo = np.where(below, mid, lo)
                hi = np.where(below, hi, mid)
            s_m = np.where(demand >= full, 1.0, 0.5 * (lo + hi))
            slip = s_m @ self._wheel_to_motor.T
        slip = slip * (sign @ self._wheel_to_motor.T)
        # observable only where the current between no thrust and full slip spans at least
        # SLIP_OBSERVABLE_SIGMAS current-noise sigmas (a lightly loaded wheel: NaN, not a guess)
        span_a = ((capacity * mobilised) @ self._wheel_to_motor) * self._amps_per_nm[None, :]
        observable = (span_a @ self._wheel_to_motor.T) >= SLIP_OBSERVABLE_SIGMAS * self.settings.current_noise_a
        slip = np.where(observable, slip, np.nan)
        # the rigid-wheel model cannot sink a wheel deeper than its radius (deep snow under a Husky)
        return np.asarray(np.clip(slip, -1.0, 1.0), dtype=np.float64), np.asarray(np.minimum(z, self._radius),
                                                                                  dtype=np.float64)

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

    def _batch_estimates(self, current_a: FloatArray, pitch: FloatArray) -> tuple[FloatArray, FloatArray]:
        """:meth:`wheel_estimates` of a whole batch, computed once for the batch's rows (the arrays
        the caller passes to :meth:`status_from` row by row; the roll is the one given to the
        last :meth:`max_traction_current_a` call for the same pitch array)."""
        c = self._estimate_cache
        if c is not None and c[0] is current_a and c[1] is pitch:
            return c[2]  # type: ignore[no-any-return]
        last = self._last_attitude
        roll = None
        if last is not None and last[0] is pitch and np.shape(last[1]) == np.shape(pitch):
            roll = np.asarray(last[1], dtype=np.float64)
        est = self.wheel_estimates(current_a, pitch, roll)
        self._estimate_cache = (current_a, pitch, est)
        return est

    def status_from(self, i: int, conf: FloatArray, flag: npt.NDArray[np.bool_], u: FloatArray,
                    current_a: FloatArray, i_max_a: FloatArray, pitch: FloatArray, stamp_s: float | None,
                    level: Level = Level.OK, reason: str = "") -> IndicatorStatus:
        values: dict[str, float] = {"pitch_rad": float(pitch[i])}
        for j, m in enumerate(self.motor_ids):
            values[f"current_{m}_a"] = float(current_a[i, self._motor_index[j]])
            values[f"i_max_{m}_a"] = float(i_max_a[i, j])
            values[f"margin_{m}"] = float(u[i, j])
        # per-wheel slip and sinkage from the same contact model (scored by slipmon evaluate)
        slip, sinkage = self._batch_estimates(current_a, pitch)
        for k, wid in enumerate(self.rover.wheel_ids):
            values[f"slip_{wid}"] = float(slip[i, k])
            values[f"sinkage_{wid}_m"] = float(sinkage[i, k])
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
        pitch, roll = np.array([pitch_rad]), np.array([roll_rad])
        imax = self.max_traction_current_a(pitch, roll).reshape(1, -1)
        conf, flag, u = self.confidences(cur[None, :], pitch, imax)
        return self.status_from(0, conf, flag, u, cur[None, :], imax, pitch, stamp_s)
