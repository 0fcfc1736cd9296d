"""Local dynamics models (DESIGN.md "Models"; docs/models.md): one-step p(s' | s, a).

All work in normalized coordinates, s (13,) in the order of eq. (8), a (6,) in [-1, 1]:

- :class:`SpringPrior` — the clamped-spring prior, eqs. (13, 15, 16);
- :class:`LinearGaussianFit` — the empirical Gaussian fit over the last n transitions, eq. (12);
- :class:`KalmanLocalModel` — KLMF, the Kalman fusion of the two, eqs. (14, 17, 18);
- :class:`NIWLocalModel` — the "Average" baseline, normal-inverse-Wishart fusion (GPS);
- :class:`WeightedAverageModel` — a fixed weighted average of prior and fit;
- :class:`ClampingEstimator`, :class:`OnlineEtaPrior` — η of (13) estimated from R_fitting.
"""

from vcskill.models.base import LocalModel
from vcskill.models.eta import ClampingEstimator, OnlineEtaPrior
from vcskill.models.kalman import KalmanLocalModel
from vcskill.models.linear import LinearGaussianFit
from vcskill.models.niw import NIWLocalModel, WeightedAverageModel
from vcskill.models.prior import SpringPrior

__all__ = [
    "ClampingEstimator",
    "OnlineEtaPrior",
    "KalmanLocalModel",
    "LinearGaussianFit",
    "LocalModel",
    "NIWLocalModel",
    "SpringPrior",
    "WeightedAverageModel",
]
