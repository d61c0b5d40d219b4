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

Beyond the paper, partial slip (docs/indicators.md): Eq. 3-4 see only *total* slip, while an
all-wheel slip of 25-60 % draws 56-87 % of I_max. The same contact model read the other way
round gives each wheel's slip estimate s_k (:meth:`CurrentIndicator.wheel_estimates`, with
Wong's shear displacement on the rigid wheel's arc) and its standard deviation sigma_k (the
current noise ``current_noise_a`` through dI/ds, and the model's traction uncertainty). A rigid
rover's wheels slip alike (one body speed, equal wheel rates), so the partial-slip part pools the
CI wheels with an observable estimate (inverse-variance mean s_hat, sigma_hat) and its confidence
is P(slip > s_thr) = Phi((s_hat - s_thr) / sigma_hat) (0.5 at the crisp boundary s_hat = s_thr),
capped where one wheel's own estimate says it grips (more than GRIP_VETO_SIGMAS below the
threshold: AWS needs every wheel to slip); it says nothing (NaN) when fewer than half of the CI
wheels are observable, leaves out wheels drawing more than Eq. 4's band above I_max (a current
the soil model cannot explain), and runs only on terrains with a measured traction entry. The CI
flags when Eq. 3-4 hold OR the pooled slip exceeds the threshold with no wheel gripping; its
confidence is the max of the two parts (fuzzy OR), both published in the status values.
"""

from __future__ import annotations

import functools
import math
from typing import Any

import numpy as np
import numpy.typing as npt

from monitor.config import RoverConfig, SoilConfig
from monitor.indicators import equations as eq
from monitor.status import IndicatorStatus, Level

__all__ = ["CurrentIndicator", "DEFAULT_SLIP_THRESHOLD", "MODEL_TRACTION_REL_SIGMA", "MIN_OBSERVABLE_FRACTION",
           "GRIP_VETO_SIGMAS"]

FloatArray = npt.NDArray[np.float64]


SLIP_OBSERVABLE_SIGMAS = 5.0   # current span (no thrust -> full slip) needed for a slip estimate, in noise sigmas
# the slip above which a wheel counts as slipping in the partial-slip test: the AWS definition's
# 25 % (Reina et al. 2006 define AWS by "all wheels slip"; 25 % is this project's reading of it).
# A rover config sets it as ``[indicators.current] slip_threshold`` (the config's default is this value).
DEFAULT_SLIP_THRESHOLD = 0.25
# relative 1-sigma uncertainty of the model's traction capacity kappa F_max along a path: the
# traction factors measured per motor (``slipmon calibrate-current``) on stalls at different places of
# the sand spread 0.91-1.12 (sd ~0.05; the sand's shear strength varies between the wheel tracks),
# while one calibration patch gives 0.975-1.001 (docs/indicators.md, "Calibration")
MODEL_TRACTION_REL_SIGMA = 0.05
MIN_OBSERVABLE_FRACTION = 0.5  # the partial-slip test needs at least this share of the CI wheels observable
# a wheel whose own estimate is this many sigmas below the threshold grips: it vetoes the pooled
# "the rover slips" (the AWS definition needs every wheel to slip)
GRIP_VETO_SIGMAS = 2.0

# the arc-shear tables: entry angles theta_1 on [_TH_MIN, pi/2]; the forward table on slips in [-1, 1],
# the inverse one on shares q in [_Q_MIN, 1] (q = M(s) / M(1): a locked wheel is -1 / G, -1.3 to -2.5 for
# Fluffy and the Husky; below _Q_MIN the slip is -1)
_TH_MIN, _N_TH = 0.01, 97
_N_S = 321
_N_Q = 1025
_Q_MIN = -3.0
_S_STEP = 2.0 / (_N_S - 1)
_Q_STEP = (1.0 - _Q_MIN) / (_N_Q - 1)
_TH_STEP = (math.pi / 2 - _TH_MIN) / (_N_TH - 1)


def _mobilised(x: FloatArray) -> FloatArray:
    """G(x) = 1 - (1 - e^-x) / x: the share of F_max a wheel mobilises at shear displacement ratio
    x = s l / K (Janosi-Hanamoto integrated over the contact length); G(0) = 0, increasing to 1."""
    safe = np.where(x > 1e-12, x, 1.0)
    return np.asarray(np.where(x > 1e-12, 1.0 - (1.0 - np.exp(-x)) / safe, 0.5 * x), dtype=np.float64)


@functools.lru_cache(maxsize=16)
def _arc_tables(radius_over_k: float, rear_ratio: float) -> tuple[FloatArray, FloatArray]:
    """For one wheel geometry (R / K, rear ratio lambda): the arc-shear share normalised to 1 at full
    slip, M(s, theta_1) / M(1, theta_1), on the (theta_1, slip) grid, shape (_N_TH, _N_S), and its
    inverse, the slip at share q, on the (theta_1, q) grid, shape (_N_TH, _N_Q)."""
    th = np.linspace(_TH_MIN, math.pi / 2, _N_TH)
    fine = np.linspace(-1.0, 1.0, 2 * (_N_S - 1) + 1)
    # one entry angle at a time: the whole grid at once needs ~100 MB of temporaries (a resident
    # set the allocator keeps for the process's lifetime); row by row the same values
    m = np.stack([np.asarray(eq.arc_shear_mobilization(fine, t, radius_over_k, 1.0, rear_ratio, n_points=65))
                  for t in th])
    m = m / m[:, -1:]
    q = np.linspace(_Q_MIN, 1.0, _N_Q)
    inv = np.stack([np.interp(q, np.maximum.accumulate(row), fine) for row in m])   # below a row's range: -1
    fwd = np.ascontiguousarray(m[:, ::2])
    fwd.setflags(write=False)
    inv.setflags(write=False)
    return fwd, inv


class _ArcShearTable:
    """Wong's arc shear share (:func:`~monitor.indicators.equations.arc_shear_mobilization`),
    normalised to 1 at full slip, tabulated for each distinct wheel geometry (rows of all
    geometries laid one after the other): a forward bilinear lookup (share from slip) and an
    inverse one (slip from share, with d slip / d share), both on uniform grids."""

    def __init__(self, geometries: list[tuple[float, float]]) -> None:
        tabs = [_arc_tables(rk, lam) for rk, lam in geometries]
        self.fwd = np.concatenate([t[0] for t in tabs]).ravel()        # (G * _N_TH * _N_S,)
        self.inv = np.concatenate([t[1] for t in tabs]).ravel()        # (G * _N_TH * _N_Q,)

    @staticmethod
    def _rows(base: npt.NDArray[np.intp], theta1: FloatArray) -> tuple[npt.NDArray[np.intp], FloatArray]:
        pos = np.minimum(np.maximum((theta1 - _TH_MIN) * (1.0 / _TH_STEP), 0.0), _N_TH - 1.0)
        k = np.minimum(pos.astype(np.intp), _N_TH - 2)
        return base + k, pos - k

    def forward(self, slip: FloatArray, base: npt.NDArray[np.intp], theta1: FloatArray) -> FloatArray:
        """Normalised share at ``slip`` (clipped to [-1, 1]) and ``theta1`` (bilinear)."""
        row, w = self._rows(base, theta1)
        ps = (np.minimum(np.maximum(slip, -1.0), 1.0) + 1.0) * (1.0 / _S_STEP)
        m = np.minimum(ps.astype(np.intp), _N_S - 2)
        f = ps - m
        i0 = row * _N_S + m
        t = self.fwd
        a = t[i0] + f * (t[i0 + 1] - t[i0])
        b = t[i0 + _N_S] + f * (t[i0 + _N_S + 1] - t[i0 + _N_S])
        return np.asarray(a + w * (b - a), dtype=np.float64)

    def invert(self, q: FloatArray, base: npt.NDArray[np.intp], theta1: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Slip at normalised share ``q`` (clipped to [_Q_MIN, 1]) and ``theta1`` (bilinear), and
        d slip / d share there (the slope of the grid cell, blended between the two rows)."""
        row, w = self._rows(base, theta1)
        pq = (np.minimum(np.maximum(q, _Q_MIN), 1.0) - _Q_MIN) * (1.0 / _Q_STEP)
        m = np.minimum(pq.astype(np.intp), _N_Q - 2)
        f = pq - m
        i0 = row * _N_Q + m
        t = self.inv
        a0, a1, b0, b1 = t[i0], t[i0 + 1], t[i0 + _N_Q], t[i0 + _N_Q + 1]
        da, db = a1 - a0, b1 - b0
        a = a0 + f * da
        s = a + w * (b0 + f * db - a)
        return np.asarray(s, dtype=np.float64), np.asarray((da + w * (db - da)) * (1.0 / _Q_STEP), dtype=np.float64)


class CurrentIndicator:
    """The CI for one rover on one soil. Stateless (its caches hold only the last batch's results)."""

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
        self._estimate_cache: tuple[Any, Any, Any, Any] | None = None
        self._last_attitude: tuple[Any, Any] | None = None
        self._single_wheel_motors = bool(np.all(self._wheel_to_motor.sum(axis=0) <= 1.0))
        membership = self.settings.membership
        self._u = np.array([membership[0], 1.0, membership[1]])
        self._mu = np.array([1.0, 0.5, 0.0])
        # Wong's arc shear share per wheel geometry (R / K, lambda), rows laid end to end
        lam = self.traction.rear_contact_ratio
        geoms: list[tuple[float, float]] = []
        base = []
        for w in rover.wheels:
            g = (w.radius_m / soil.shear_modulus_m, lam)
            if g not in geoms:
                geoms.append(g)
            base.append(geoms.index(g) * _N_TH)
        self._arc = _ArcShearTable(geoms)
        self._arc_base = np.array(base, dtype=np.intp)
        self._theta1_per_m = 1.0 / (self._radius * (1.0 + lam))        # theta_1 = l / (R (1 + lambda))
        self._wheel_motor = np.array([rover.motor_ids.index(w.motor) for w in rover.wheels], dtype=np.intp)
        self._nm_per_a = 1.0 / self._amps_per_nm
        self._apn_w = self._amps_per_nm[self._wheel_motor]
        # partial-slip test: the wheels of the included motors, the threshold, the observability quorum
        self._ci_wheel = np.array([w.motor in self.motor_ids for w in rover.wheels], dtype=bool)
        self._ci_wheel_idx = np.nonzero(self._ci_wheel)[0]
        self._ci_wheel_col = np.array([self.motor_ids.index(rover.wheels[k].motor) for k in self._ci_wheel_idx],
                                      dtype=np.intp)   # each CI wheel's column among the included motors
        thr = float(self.settings.slip_threshold)
        if not (math.isfinite(thr) and 0.0 < thr < 1.0):
            raise ValueError(f"indicators.current.slip_threshold: must be in (0, 1), got {thr}")
        self.slip_threshold = thr
        # the partial-slip part reads the whole thrust-slip curve, whose scale kappa F_max is only
        # known on a terrain with a measured traction entry ([indicators.current.terrain.<soil>],
        # ``slipmon calibrate-current``); on an uncalibrated terrain it says nothing (Eq. 3-4 only)
        self.partial_applicable = bool(self.applicable and soil.name in dict(self.settings.terrain))
        self._partial_cache: tuple[Any, Any, Any] | None = None
        from scipy.special import ndtr  # the standard normal CDF as one ufunc (imported here: a heavy module)

        self._ndtr = ndtr
        self._total_cache: tuple[Any, Any] | None = None
        self._min_observed = max(1, math.ceil(MIN_OBSERVABLE_FRACTION * int(self._ci_wheel.sum())))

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
            return self._contact_cache[1]  # type: ignore[no-any-return]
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
        Janosi-Hanamoto shear over its contact arc, F(s) = kappa F_max M(s, theta_1), with the
        shear displacement of a rigid wheel on its arc, j = R [(theta_1 - theta) - (1 - s)
        (sin theta_1 - sin theta)] (Wong & Reece 1967; Wong, *Theory of Ground Vehicles*, Eq. 2.55;
        :func:`~monitor.indicators.equations.arc_shear_mobilization`), and the motor's current
        gives the torque, F r = (I - I_0) N eta k_t summed over the motor's wheels. At full slip
        M equals the Janosi-Hanamoto share G(l / K) of I_max exactly; below it the arc term is the
        shear a deep-sunk wheel puts into the soil even at zero slip, which carries the torque of
        the compaction resistance (without it the estimate read ~0.07 high on flat sand). Solving
        for s gives the slip (negative for a torque below the free-rolling one: a skidding
        wheel); a current at or above the full-slip value gives s = 1 (the wheel spins; the CI's
        Eq. 3 case). This is the "shear stress-shear displacement relationship" route to
        quantitative slippage that Reina et al. cite ([17]); it inherits the model's assumptions
        (static Bekker sinkage, rigid wheel, shear strength uniform along the arc) and the current
        noise, and is scored against ground truth by ``slipmon evaluate``. Motors with a measured
        ``max_traction_current_a`` scale the model's F_max to that current. Sinkage: the static
        Bekker sinkage z under the wheel's load, at most R (no slip-sinkage: a lower bound on a
        slipping wheel).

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
        slip, sinkage, _ = self.wheel_estimates_with_sigma(current_a, pitch_rad, roll_rad)
        return slip, sinkage

    def wheel_estimates_with_sigma(self, current_a: FloatArray, pitch_rad: FloatArray,
                                   roll_rad: FloatArray | None = None) -> tuple[FloatArray, FloatArray, FloatArray]:
        """:meth:`wheel_estimates` and each slip estimate's standard deviation, (B, n_wheels) each.

        sigma^2 = (sigma_I / (dI/ds))^2 + (delta T / (dT/ds))^2: the current reading's noise
        (``current_noise_a``) through the slope of the motor's current over slip at the estimate,
        and the model's relative traction uncertainty delta = ``MODEL_TRACTION_REL_SIGMA`` on the
        torque T the estimate stands for (a wrong capacity kappa F_max moves the share T / capacity
        by delta). NaN where the slip is NaN.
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
        full_w = capacity * mobilised                                   # torque at full slip per wheel [N m]
        theta1 = length * self._theta1_per_m
        torque = (cur - self._no_load_a) * self._nm_per_a               # motor torque at the wheels [N m]
        noise = self.settings.current_noise_a
        if self._single_wheel_motors:
            # one wheel per motor: M(s, theta_1) / M(1, theta_1) = T / (kappa F_max r G), on the inverse table
            t_w = torque[:, self._wheel_motor]
            span_w = full_w * self._apn_w                               # current from no thrust to full slip [A]
            loaded = full_w > 0                                         # (an unloaded wheel: NaN below)
            q = np.where(loaded, t_w / np.where(loaded, full_w, 1.0), 0.0)
            slip, ds_dq = self._arc.invert(q, self._arc_base, theta1)
            slip = np.where(q >= 1.0, 1.0, slip)
            # the share's uncertainty: the reading's noise over the current span, and the capacity's
            # relative uncertainty on the share itself
            sigma = np.maximum(ds_dq, 1e-9) * np.hypot(noise / np.where(loaded, span_w, 1.0),
                                     MODEL_TRACTION_REL_SIGMA * np.minimum(np.abs(q), 1.0))
        else:
            # several wheels per motor (skid-steer): sum_i full_i M(s, theta_1,i) = T, s by bisection
            lo = np.full(torque.shape, -1.0)
            hi = np.ones_like(torque)
            full_m = full_w @ self._wheel_to_motor
            for _ in range(42):
                mid = 0.5 * (lo + hi)
                got = (full_w * self._arc.forward(mid[:, self._wheel_motor], self._arc_base, theta1)
                       ) @ self._wheel_to_motor
                below = got < torque
                lo = np.where(below, mid, lo)
                hi = np.where(below, hi, mid)
            s_m = np.where(torque >= full_m, 1.0, 0.5 * (lo + hi))
            slip = s_m[:, self._wheel_motor]
            h = 1e-3
            s_up, s_dn = np.minimum(slip + h, 1.0), np.maximum(slip - h, -1.0)
            d_w = (self._arc.forward(s_up, self._arc_base, theta1)
                   - self._arc.forward(s_dn, self._arc_base, theta1)) / (s_up - s_dn)
            dt_ds = ((full_w * d_w) @ self._wheel_to_motor)[:, self._wheel_motor]         # dT/ds per motor
            t_model = ((full_w * self._arc.forward(slip, self._arc_base, theta1)) @ self._wheel_to_motor
                       )[:, self._wheel_motor]
            with np.errstate(divide="ignore", invalid="ignore"):
                sigma = np.hypot(noise / (self._apn_w * dt_ds), MODEL_TRACTION_REL_SIGMA * np.abs(t_model) / dt_ds)
            span_w = full_m[:, self._wheel_motor] * self._apn_w
        # observable only where the current between no thrust and full slip spans at least
        # SLIP_OBSERVABLE_SIGMAS current-noise sigmas (a lightly loaded wheel: NaN, not a guess)
        observable = span_w >= SLIP_OBSERVABLE_SIGMAS * noise
        slip = np.where(observable, np.minimum(np.maximum(slip, -1.0), 1.0), np.nan)
        sigma = np.where(observable, sigma, np.nan)
        # the rigid-wheel model cannot sink a wheel deeper than its radius (deep snow under a Husky)
        return (np.asarray(slip, dtype=np.float64), np.asarray(np.minimum(z, self._radius), dtype=np.float64),
                np.asarray(sigma, dtype=np.float64))

    def partial_slip_confidence(self, slip: FloatArray, sigma: FloatArray,
                                excluded: npt.NDArray[np.bool_] | None = None
                                ) -> tuple[FloatArray, npt.NDArray[np.bool_], npt.NDArray[np.intp]]:
        """The partial-slip part of the CI from per-wheel slip estimates (beyond the paper).

        On a rigid rover the wheels' slips are coupled: one body speed, equal commanded wheel
        rates, so in all-wheel slip every wheel slips by about the same ratio and their estimates
        differ mainly by their errors (the sand under each wheel, the current noise). The part
        therefore pools the observable CI wheels (the wheels of included motors): the
        inverse-variance mean s_hat = sum(s_k / sigma_k^2) / sum(1 / sigma_k^2), with the
        sigma of a fully correlated error, sigma_hat = sum(sigma_k / sigma_k^2) / sum(1 / sigma_k^2)
        (conservative: wheels of a side share a track). Its confidence is
        Phi((s_hat - s_thr) / sigma_hat) (0.5 at s_hat = s_thr, a step where sigma_hat = 0),
        capped at Phi(z_min + GRIP_VETO_SIGMAS) with z_min the lowest (s_k - s_thr) / sigma_k:
        a wheel whose own estimate is more than ``GRIP_VETO_SIGMAS`` below the threshold grips,
        and the AWS definition (every wheel slips) then does not hold. It flags when the
        confidence exceeds 0.5, i.e. s_hat > s_thr and no wheel grips. With fewer than
        ``MIN_OBSERVABLE_FRACTION`` of the CI wheels observable it says nothing: confidence NaN,
        no flag (never a "gripping" made of unobservable wheels).

        Parameters
        ----------
        slip, sigma : (B, n_wheels) slip estimates and their standard deviations (NaN: unobservable).
        excluded : (B, n_wheels) bool, wheels to treat as unobservable (optional): :meth:`confidences`
            passes the wheels whose motor draws more than Eq. 4's band above I_max, a current the
            soil model cannot explain (a wheel against an obstacle, not a slipping one).

        Returns
        -------
        confidence (B,) in [0, 1] or NaN, flag (B,) bool, number of observable CI wheels (B,).
        """
        s = np.atleast_2d(np.asarray(slip, dtype=np.float64))[:, self._ci_wheel_idx]
        sd = np.atleast_2d(np.asarray(sigma, dtype=np.float64))[:, self._ci_wheel_idx]
        if np.any(sd < 0):
            raise ValueError("sigma: must be >= 0 (or NaN)")
        excl = None if excluded is None else np.atleast_2d(np.asarray(excluded, dtype=bool))[:, self._ci_wheel_idx]
        excess = s - self.slip_threshold
        with np.errstate(divide="ignore", invalid="ignore"):
            z = np.where(excess == 0.0, 0.0, excess / sd)           # sigma = 0: +-inf, a step
        return self._partial_from(s, sd, z, excl)

    def _partial_from(self, s: FloatArray, sd: FloatArray, z: FloatArray | None, excl: npt.NDArray[np.bool_] | None
                      ) -> tuple[FloatArray, npt.NDArray[np.bool_], npt.NDArray[np.intp]]:
        """:meth:`partial_slip_confidence` on the CI wheels' columns (B, n_ci_wheels); ``z``:
        (s - s_thr) / sigma, computed here when None (sigma > 0 or NaN, as the estimates give)."""
        thr = self.slip_threshold
        if z is None:
            z = (s - thr) / sd                                       # NaN where s or sigma is NaN
        if excl is not None:
            z = np.where(excl, np.nan, z)
        obs = z == z
        n_obs = np.add.reduce(obs, axis=-1)
        enough = n_obs >= self._min_observed
        # inverse-variance pooling; sigma = 0 wheels (no noise) share one large equal weight
        with np.errstate(divide="ignore", invalid="ignore"):
            w = np.where(obs, 1.0 / np.maximum(sd, 1e-12) ** 2, 0.0)
            sw = np.add.reduce(w, axis=-1)
            s_hat = np.add.reduce(np.where(obs, s, 0.0) * w, axis=-1) / sw
            sd_hat = np.add.reduce(np.where(obs, sd, 0.0) * w, axis=-1) / sw
            excess = s_hat - thr
            z_pool = np.where(excess == 0.0, 0.0, excess / sd_hat)   # sigma_hat = 0: +-inf, a step
        # Phi is increasing: the cap by the most gripping wheel is Phi(min z_k + veto)
        z_min = np.fmin.reduce(z, axis=-1)
        z_all = np.minimum(z_pool, z_min + GRIP_VETO_SIGMAS)
        conf = self._ndtr(np.where(enough, z_all, np.nan))
        flag = enough & (z_all > 0.0)
        return np.asarray(conf, dtype=np.float64), np.asarray(flag, dtype=np.bool_), np.asarray(n_obs, dtype=np.intp)

    def margins(self, current_a: FloatArray, pitch_rad: FloatArray, i_max_a: FloatArray) -> FloatArray:
        """u per motor: currents (B, n_all_motors) in rover motor order, pitch (B,), I_max (B, n_incl)."""
        i = current_a[..., self._motor_index]
        dI = self.settings.delta_fraction * i_max_a
        return np.abs(i_max_a - i) / (dI + self.settings.c_theta_a_rad * np.abs(pitch_rad)[..., None])

    def membership(self, u: FloatArray) -> FloatArray:
        return np.asarray(np.interp(u, self._u, self._mu), dtype=np.float64)

    def confidences(self, current_a: FloatArray, pitch_rad: FloatArray, i_max_a: FloatArray,
                    roll_rad: FloatArray | None = None) -> tuple[FloatArray, npt.NDArray[np.bool_], FloatArray]:
        """Batch: returns confidence (B,), flag (B,) bool, margins u (B, n_incl).

        Flag: Eq. 3-4 hold for every included motor (total slip) OR the partial-slip test
        (:meth:`partial_slip_confidence`, on a calibrated terrain); confidence: the max of the two
        parts' confidences (the partial one where it says something). ``roll_rad``: the roll of
        the rows (default: the roll of the last :meth:`max_traction_current_a` call for this pitch
        array, else 0).
        """
        u = self.margins(current_a, pitch_rad, i_max_a)
        total = np.minimum.reduce(self.membership(u), axis=-1)
        total_flag = np.logical_and.reduce(u <= 1.0, axis=-1)
        self._total_cache = (u, total)
        if not self.partial_applicable:
            return total, total_flag, u
        p_conf, p_flag, _ = self._partial(current_a, pitch_rad, u, i_max_a, roll_rad)
        conf = np.where(np.isnan(p_conf), total, np.maximum(total, p_conf))
        return np.asarray(conf, dtype=np.float64), total_flag | p_flag, u

    def _partial(self, current_a: FloatArray, pitch: FloatArray, u: FloatArray, i_max_a: FloatArray,
                 roll_rad: FloatArray | None = None
                 ) -> tuple[FloatArray, npt.NDArray[np.bool_], npt.NDArray[np.intp]]:
        """The partial-slip part of a batch (cached for the same current and pitch arrays)."""
        c = self._partial_cache
        if c is not None and c[0] is current_a and c[1] is pitch:
            return c[2]  # type: ignore[no-any-return]
        if not self.partial_applicable:
            n = np.atleast_2d(current_a).shape[0]
            out = (np.full(n, np.nan), np.zeros(n, dtype=bool), np.zeros(n, dtype=np.intp))
        else:
            slip, _, sigma = self._batch_estimates(current_a, pitch, roll_rad)
            above = (u > 1.0) & (current_a[..., self._motor_index] > i_max_a)       # (B, n_incl) motors
            out = self._partial_from(slip[:, self._ci_wheel_idx], sigma[:, self._ci_wheel_idx], None,
                                     above[:, self._ci_wheel_col])
        self._partial_cache = (current_a, pitch, out)
        return out

    def _batch_estimates(self, current_a: FloatArray, pitch: FloatArray, roll_rad: FloatArray | None = None
                         ) -> tuple[FloatArray, FloatArray, FloatArray]:
        """:meth:`wheel_estimates_with_sigma` of a whole batch, computed once for the batch's rows
        (the arrays the caller passes to :meth:`confidences` and :meth:`status_from` row by row;
        without ``roll_rad`` the roll is the one given to the last :meth:`max_traction_current_a`
        call for the same pitch array)."""
        c = self._estimate_cache
        if c is not None and c[0] is current_a and c[1] is pitch and (roll_rad is None or c[2] is roll_rad):
            return c[3]  # type: ignore[no-any-return]
        roll = roll_rad
        if roll is None:
            last = self._last_attitude
            if last is not None and last[0] is pitch and np.shape(last[1]) == np.shape(pitch):
                roll = np.asarray(last[1], dtype=np.float64)
        est = self.wheel_estimates_with_sigma(current_a, pitch, roll)
        self._estimate_cache = (current_a, pitch, roll_rad, est)
        return est

    def status_from(self, i: int, conf: FloatArray, flag: npt.NDArray[np.bool_], u: FloatArray,
                    current_a: FloatArray, i_max_a: FloatArray, pitch: FloatArray, stamp_s: float | None,
                    level: Level = Level.OK, reason: str = "") -> IndicatorStatus:
        values: dict[str, float] = {"pitch_rad": float(pitch[i])}
        for j, m in enumerate(self.motor_ids):
            values[f"current_{m}_a"] = float(current_a[i, self._motor_index[j]])
            values[f"i_max_{m}_a"] = float(i_max_a[i, j])
            values[f"margin_{m}"] = float(u[i, j])
        # the two parts of the flag: Eq. 3-4 (total slip) and the per-wheel estimates (partial slip)
        p_conf, _, n_obs = self._partial(current_a, pitch, u, i_max_a)
        tc = self._total_cache
        total = tc[1] if tc is not None and tc[0] is u else np.minimum.reduce(self.membership(u), axis=-1)
        values["total_slip_confidence"] = float(total[i])
        values["partial_slip_confidence"] = float(p_conf[i])
        values["partial_slip_wheels"] = float(n_obs[i])
        slip, sinkage, _ = self._batch_estimates(current_a, pitch)
        # per-wheel slip and sinkage from the same contact model (scored by slipmon evaluate)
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
        rows = cur[None, :]
        conf, flag, u = self.confidences(rows, pitch, imax)
        return self.status_from(0, conf, flag, u, rows, imax, pitch, stamp_s)
