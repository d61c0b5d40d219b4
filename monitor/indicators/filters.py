"""Kalman filters: wheel rates from encoder angles, and the smoothed AWS confidence.

* :class:`WheelRateFilter`: a constant-velocity model per wheel (state: angle, rate;
  white-acceleration process noise, filterpy's ``Q_discrete_white_noise``), all wheels
  stepped together. It takes raw cumulative encoder angles, tolerates irregular
  sample times, and re-initialises a wheel whose angle jumps implausibly (encoder
  reset, publisher restart), reporting that it is settling until it has seen enough
  samples.
* :class:`ConfidenceSmoother`: a 1-D random-walk Kalman filter on the fused
  confidence (the paper's bold line in Fig. 4), reset whenever the fused status
  is UNKNOWN so that it never carries a stale value across a data gap.

Both are written out in closed form (2x2 and 1x1 covariances, the same predict and
Joseph-form update as filterpy's ``KalmanFilter``), because the monitor steps them on
every wheel-state message and filterpy's general matrices cost ~0.3 ms a step. The
filterpy forms are kept as :class:`ReferenceWheelRateFilter` and
:class:`ReferenceConfidenceSmoother`; tests hold the two forms equal to ~1e-12 on
random sequences (irregular times, resets).

The wheels' covariances depend only on the sample times, not on the angles, so wheels
(re)initialised at the same step share one covariance: it is computed once per group
of wheels (normally one group, the whole rover) and the states are updated as arrays.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

__all__ = ["WheelRateFilter", "ConfidenceSmoother", "ReferenceWheelRateFilter", "ReferenceConfidenceSmoother"]

FloatArray = npt.NDArray[np.float64]
INITIAL_RATE_VAR = 10.0 ** 2  # [rad^2/s^2] rate variance of a (re)initialised wheel


def _check_settings(n_wheels: int, angle_var_rad2: float, accel_var: float) -> None:
    if n_wheels < 1:
        raise ValueError("n_wheels: must be >= 1")
    for name, v in (("angle_var_rad2", angle_var_rad2), ("accel_var", accel_var)):
        if not math.isfinite(v) or v <= 0:
            raise ValueError(f"{name}: must be > 0, got {v}")


class WheelRateFilter:
    """Constant-velocity Kalman filter for n wheels, fed with encoder angles [rad].

    Parameters
    ----------
    n_wheels : number of wheels.
    angle_var_rad2 : variance of one angle measurement (quantisation: (2 pi / cpr)^2 / 12).
    accel_var : white-noise acceleration spectral density [rad^2/s^3] of the CV model.
    settle_samples : updates after (re)initialisation before the rate is trusted.
    max_rate_rad_s : a count step implying a faster wheel than this is treated as a reset.
    """

    def __init__(self, n_wheels: int, angle_var_rad2: float, accel_var: float, settle_samples: int = 5,
                 max_rate_rad_s: float = 200.0) -> None:
        _check_settings(n_wheels, angle_var_rad2, accel_var)
        self.n = n_wheels
        self.angle_var_rad2 = float(angle_var_rad2)
        self.accel_var = float(accel_var)
        self.settle_samples = settle_samples
        self.max_rate_rad_s = max_rate_rad_s
        self._angle = np.zeros(n_wheels)   # state: angle [rad] per wheel
        self._rate = np.zeros(n_wheels)    # state: rate [rad/s] per wheel
        # covariance groups: [p_aa, p_ar, p_rr, wheel indices]; the indices of a single group are None (all)
        self._groups: list[tuple[float, float, float, npt.NDArray[np.intp] | None]] = []
        self._last_stamp: float | None = None
        self._updates = np.zeros(n_wheels, dtype=np.int64)
        self._ready = False
        self.resets = 0

    def _init_wheels(self, idx: npt.NDArray[np.intp], angle_rad: FloatArray) -> None:
        """(Re)initialise wheels ``idx``: angle measured, rate 0 +- 10 rad/s, cross terms 0."""
        self._angle[idx] = angle_rad[idx]
        self._rate[idx] = 0.0
        self._updates[idx] = 0
        self._ready = False
        fresh = (self.angle_var_rad2, 0.0, INITIAL_RATE_VAR)
        if idx.size == self.n:
            self._groups = [(*fresh, None)]
            return
        groups: list[tuple[float, float, float, npt.NDArray[np.intp] | None]] = []
        for p_aa, p_ar, p_rr, gidx in self._groups:
            members = np.arange(self.n) if gidx is None else gidx
            keep = members[~np.isin(members, idx)]
            if keep.size:
                groups.append((p_aa, p_ar, p_rr, keep))
        groups.append((*fresh, np.sort(idx).astype(np.intp)))
        self._groups = groups

    def update(self, stamp_s: float, angle_rad: FloatArray) -> None:
        """Fold in one sample of all wheel angles (stamps must increase)."""
        angle = np.asarray(angle_rad, dtype=np.float64)
        if angle.shape != (self.n,) or not np.isfinite(angle).all():
            raise ValueError(f"angle_rad: expected {self.n} finite values")
        if self._last_stamp is None:
            self._init_wheels(np.arange(self.n), angle)
            self._last_stamp = stamp_s
            self._ready = bool(self._updates.min() >= self.settle_samples)
            return
        dt = stamp_s - self._last_stamp
        if not dt > 0:
            raise ValueError(f"stamp_s: must increase (dt = {dt} s)")
        self._last_stamp = stamp_s
        # process noise, as filterpy's Q_discrete_white_noise(dim=2, dt, var)
        q = self.accel_var
        q_aa, q_ar, q_rr = 0.25 * dt ** 4 * q, 0.5 * dt ** 3 * q, dt ** 2 * q
        r = self.angle_var_rad2
        gains: list[tuple[float, float, npt.NDArray[np.intp] | None]] = []
        groups = []
        for p_aa, p_ar, p_rr, gidx in self._groups:
            # predict: P = F P F' + Q, F = [[1, dt], [0, 1]]
            a = p_aa + dt * p_ar
            b = p_ar + dt * p_rr
            p_aa = a + b * dt + q_aa
            p_ar = b + q_ar
            p_rr = p_rr + q_rr
            # gain: K = P H' / (H P H' + R), H = [1, 0]
            si = 1.0 / (p_aa + r)
            k_a, k_r = p_aa * si, p_ar * si
            # Joseph form: P = (I - K H) P (I - K H)' + K R K'
            m_aa, m_ar = (1.0 - k_a) * p_aa, (1.0 - k_a) * p_ar
            m_ra, m_rr = -k_r * p_aa + p_ar, -k_r * p_ar + p_rr
            groups.append((m_aa * (1.0 - k_a) + k_a * r * k_a,
                           m_aa * -k_r + m_ar + k_a * r * k_r,
                           m_ra * -k_r + m_rr + k_r * r * k_r, gidx))
            gains.append((k_a, k_r, gidx))
        self._groups = groups
        if len(gains) == 1:
            k_a_w: float | FloatArray = gains[0][0]
            k_r_w: float | FloatArray = gains[0][1]
        else:
            k_a_w, k_r_w = np.empty(self.n), np.empty(self.n)
            for k_a, k_r, gidx in gains:
                k_a_w[gidx] = k_a
                k_r_w[gidx] = k_r
        prior = self._angle + dt * self._rate
        innovation = angle - prior
        self._angle = prior + k_a_w * innovation
        self._rate = self._rate + k_r_w * innovation
        jumped = np.abs(innovation) > self.max_rate_rad_s * dt + 1.0
        if jumped.any():
            idx = np.nonzero(jumped)[0]
            self.resets += int(idx.size)
            self._init_wheels(idx, angle)
        self._updates += 1
        if not self._ready:
            self._ready = bool(self._updates.min() >= self.settle_samples)

    @property
    def rate_rad_s(self) -> FloatArray:
        """ndarray, shape (n_wheels,): filtered wheel rates [rad/s] (a copy)."""
        return self._rate.copy()

    @property
    def angle_rad(self) -> FloatArray:
        """ndarray, shape (n_wheels,): filtered wheel angles [rad] (a copy)."""
        return self._angle.copy()

    @property
    def covariances(self) -> FloatArray:
        """ndarray, shape (n_wheels, 2, 2): each wheel's (angle, rate) covariance."""
        out = np.zeros((self.n, 2, 2))
        for p_aa, p_ar, p_rr, gidx in self._groups:
            sel = slice(None) if gidx is None else gidx
            out[sel] = np.array([[p_aa, p_ar], [p_ar, p_rr]])
        return out

    @property
    def ready(self) -> bool:
        """True once every wheel has had ``settle_samples`` updates since (re)initialisation."""
        return self._last_stamp is not None and self._ready


class ConfidenceSmoother:
    """Random-walk Kalman smoothing of a confidence in [0, 1].

    Parameters
    ----------
    process_var_per_s : q: variance added per second of the random walk.
    measurement_var : r: variance of one raw confidence.
    """

    def __init__(self, process_var_per_s: float, measurement_var: float) -> None:
        self.q = float(process_var_per_s)
        self.r = float(measurement_var)
        self._x = 0.0
        self._p = self.r
        self._last_stamp: float | None = None

    def reset(self) -> None:
        self._last_stamp = None

    def update(self, stamp_s: float, confidence: float) -> float:
        if not (0.0 <= confidence <= 1.0):
            raise ValueError(f"confidence: must be in [0, 1], got {confidence}")
        last = self._last_stamp
        if last is None or stamp_s <= last:
            self._x = float(confidence)
            self._p = self.r
        else:
            p = self._p + self.q * (stamp_s - last)      # predict (F = 1)
            k = p * (1.0 / (p + self.r))                 # gain
            self._x = self._x + k * (confidence - self._x)
            self._p = (1.0 - k) * p * (1.0 - k) + k * self.r * k  # Joseph form
        self._last_stamp = stamp_s
        return float(min(max(self._x, 0.0), 1.0))


# ---------------------------------------------------------------------- filterpy reference forms


class ReferenceWheelRateFilter:
    """:class:`WheelRateFilter` written with filterpy (one block-diagonal ``KalmanFilter``): the reference.

    Same parameters and behaviour; about 30x slower. Used by the tests and the benchmark.
    """

    def __init__(self, n_wheels: int, angle_var_rad2: float, accel_var: float, settle_samples: int = 5,
                 max_rate_rad_s: float = 200.0) -> None:
        from filterpy.kalman import KalmanFilter

        _check_settings(n_wheels, angle_var_rad2, accel_var)
        self.n = n_wheels
        self.accel_var = accel_var
        self.settle_samples = settle_samples
        self.max_rate_rad_s = max_rate_rad_s
        self.kf = KalmanFilter(dim_x=2 * n_wheels, dim_z=n_wheels)
        self.kf.H = np.kron(np.eye(n_wheels), np.array([[1.0, 0.0]]))
        self.kf.R = np.eye(n_wheels) * angle_var_rad2
        self._last_stamp: float | None = None
        self._updates = np.zeros(n_wheels, dtype=np.int64)
        self.resets = 0

    def _init_wheels(self, idx: npt.NDArray[np.intp], angle_rad: FloatArray) -> None:
        for i in idx:
            self.kf.x[2 * i, 0] = angle_rad[i]
            self.kf.x[2 * i + 1, 0] = 0.0
            self.kf.P[2 * i:2 * i + 2, :] = 0.0
            self.kf.P[:, 2 * i:2 * i + 2] = 0.0
            self.kf.P[2 * i, 2 * i] = self.kf.R[i, i]
            self.kf.P[2 * i + 1, 2 * i + 1] = INITIAL_RATE_VAR
            self._updates[i] = 0

    def update(self, stamp_s: float, angle_rad: FloatArray) -> None:
        from filterpy.common import Q_discrete_white_noise

        angle = np.asarray(angle_rad, dtype=np.float64)
        if angle.shape != (self.n,) or not np.all(np.isfinite(angle)):
            raise ValueError(f"angle_rad: expected {self.n} finite values")
        if self._last_stamp is None:
            self._init_wheels(np.arange(self.n), angle)
            self._last_stamp = stamp_s
            return
        dt = stamp_s - self._last_stamp
        if not dt > 0:
            raise ValueError(f"stamp_s: must increase (dt = {dt} s)")
        self._last_stamp = stamp_s
        self.kf.F = np.kron(np.eye(self.n), np.array([[1.0, dt], [0.0, 1.0]]))
        self.kf.Q = np.kron(np.eye(self.n), Q_discrete_white_noise(dim=2, dt=dt, var=self.accel_var))
        self.kf.predict()
        innovation = angle - self.kf.x[0::2, 0]
        jumped = np.nonzero(np.abs(innovation) > self.max_rate_rad_s * dt + 1.0)[0]
        self.kf.update(angle.reshape(-1, 1))
        if jumped.size:
            self.resets += int(jumped.size)
            self._init_wheels(jumped, angle)
        self._updates += 1

    @property
    def rate_rad_s(self) -> FloatArray:
        return np.asarray(self.kf.x[1::2, 0], dtype=np.float64).copy()

    @property
    def angle_rad(self) -> FloatArray:
        return np.asarray(self.kf.x[0::2, 0], dtype=np.float64).copy()

    @property
    def covariances(self) -> FloatArray:
        return np.stack([self.kf.P[2 * i:2 * i + 2, 2 * i:2 * i + 2] for i in range(self.n)])

    @property
    def ready(self) -> bool:
        return self._last_stamp is not None and bool(np.all(self._updates >= self.settle_samples))


class ReferenceConfidenceSmoother:
    """:class:`ConfidenceSmoother` written with filterpy's ``KalmanFilter``: the reference."""

    def __init__(self, process_var_per_s: float, measurement_var: float) -> None:
        from filterpy.kalman import KalmanFilter

        self.q = process_var_per_s
        self.kf = KalmanFilter(dim_x=1, dim_z=1)
        self.kf.H = np.array([[1.0]])
        self.kf.R = np.array([[measurement_var]])
        self.kf.F = np.array([[1.0]])
        self._last_stamp: float | None = None

    def reset(self) -> None:
        self._last_stamp = None

    def update(self, stamp_s: float, confidence: float) -> float:
        if not (0.0 <= confidence <= 1.0):
            raise ValueError(f"confidence: must be in [0, 1], got {confidence}")
        if self._last_stamp is None or stamp_s <= self._last_stamp:
            self.kf.x = np.array([[confidence]])
            self.kf.P = np.array([[float(self.kf.R[0, 0])]])
        else:
            self.kf.Q = np.array([[self.q * (stamp_s - self._last_stamp)]])
            self.kf.predict()
            self.kf.update(np.array([[confidence]]))
        self._last_stamp = stamp_s
        return float(min(max(self.kf.x[0, 0], 0.0), 1.0))
