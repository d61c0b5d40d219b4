"""Kalman filters (filterpy): wheel rates from encoder angles, and the smoothed AWS confidence.

* :class:`WheelRateFilter`: a constant-velocity model per wheel (state: angle, rate;
  white-acceleration process noise), all wheels in one block-diagonal
  ``filterpy.kalman.KalmanFilter`` so that one predict/update serves the rover.
  It takes raw cumulative encoder counts, tolerates irregular sample times, and
  re-initialises a wheel whose count jumps implausibly (encoder reset, publisher
  restart), reporting that it is settling until it has seen enough samples.
* :class:`ConfidenceSmoother`: a 1-D random-walk Kalman filter on the fused
  confidence (the paper's bold line in Fig. 4), reset whenever the fused status
  is UNKNOWN so that it never carries a stale value across a data gap.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt
from filterpy.common import Q_discrete_white_noise
from filterpy.kalman import KalmanFilter

__all__ = ["WheelRateFilter", "ConfidenceSmoother"]

FloatArray = npt.NDArray[np.float64]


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
        if n_wheels < 1:
            raise ValueError("n_wheels: must be >= 1")
        for name, v in (("angle_var_rad2", angle_var_rad2), ("accel_var", accel_var)):
            if not math.isfinite(v) or v <= 0:
                raise ValueError(f"{name}: must be > 0, got {v}")
        self.n = n_wheels
        self.accel_var = accel_var
        self.settle_samples = settle_samples
        self.max_rate_rad_s = max_rate_rad_s
        self.kf = KalmanFilter(dim_x=2 * n_wheels, dim_z=n_wheels)
        self.kf.H = np.kron(np.eye(n_wheels), np.array([[1.0, 0.0]]))
        self.kf.R = np.eye(n_wheels) * angle_var_rad2
        self._initial_rate_var = 10.0 ** 2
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
            self.kf.P[2 * i + 1, 2 * i + 1] = self._initial_rate_var
            self._updates[i] = 0

    def update(self, stamp_s: float, angle_rad: FloatArray) -> None:
        """Fold in one sample of all wheel angles (stamps must increase)."""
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
        f1 = np.array([[1.0, dt], [0.0, 1.0]])
        self.kf.F = np.kron(np.eye(self.n), f1)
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
    def ready(self) -> bool:
        """True once every wheel has had ``settle_samples`` updates since (re)initialisation."""
        return self._last_stamp is not None and bool(np.all(self._updates >= self.settle_samples))


class ConfidenceSmoother:
    """Random-walk Kalman smoothing of a confidence in [0, 1].

    Parameters
    ----------
    process_var_per_s : q: variance added per second of the random walk.
    measurement_var : r: variance of one raw confidence.
    """

    def __init__(self, process_var_per_s: float, measurement_var: float) -> None:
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
