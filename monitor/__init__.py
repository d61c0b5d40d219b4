"""slipmon: rover wheel slip and sinkage monitor.

Pure estimators (fuzzy AWS indicators, visual sinkage, wheel-leg contact model) with
simulators, a log format, an evaluator and a Zenoh daemon around them.
"""

from __future__ import annotations

__version__ = "0.1.0"

__all__ = ["__version__"]
