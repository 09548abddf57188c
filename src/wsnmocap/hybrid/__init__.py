"""Loss-tolerant orientation estimation: the paper's SLERP recovery and its alternatives.

Quaternions are Hamilton, scalar first, sensor→earth (ENU default).
"""

from .estimator import LossTolerantEstimator, RecoveryResult
from .strategy import ALL_STRATEGIES, STRATEGIES, RecoverySettings, mu_lambda, parse_strategy, strategy_name

__all__ = [
    "ALL_STRATEGIES",
    "STRATEGIES",
    "LossTolerantEstimator",
    "RecoverySettings",
    "RecoveryResult",
    "mu_lambda",
    "parse_strategy",
    "strategy_name",
]
