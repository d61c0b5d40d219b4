"""The three fuzzy all-wheel-slippage (AWS) indicators of Reina et al. 2006 and their fusion.

* :class:`EncoderIndicator` (EI, Table I), :class:`GyroIndicator` (GI, Eq. 1 and
  Table II), :class:`CurrentIndicator` (CI, Eq. 2-4): stateless, one sample or a batch;
* :class:`AwsMonitor`: latest inputs, staleness, encoder filtering, OR fusion and
  smoothing; the object the daemon, replay and evaluator share.
"""

from monitor.indicators import equations
from monitor.indicators.current import CurrentIndicator
from monitor.indicators.encoder import EncoderIndicator
from monitor.indicators.filters import ConfidenceSmoother, WheelRateFilter
from monitor.indicators.gyro import GyroIndicator
from monitor.indicators.monitor import STALE_FACTOR, STATES, AwsMonitor, AwsStatus

__all__ = [
    "AwsMonitor",
    "AwsStatus",
    "ConfidenceSmoother",
    "CurrentIndicator",
    "EncoderIndicator",
    "GyroIndicator",
    "STALE_FACTOR",
    "STATES",
    "WheelRateFilter",
    "equations",
]
