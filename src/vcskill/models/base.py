"""The LocalModel interface shared by every local dynamics model (DESIGN.md "Models").

All models work in normalized coordinates (see ``vcskill.task.normalize_obs`` and
``normalize_action``): s has shape (13,) in the order of eq. (8), a has shape (6,) in [-1, 1].
"""

from __future__ import annotations

from abc import ABC, abstractmethod

import numpy as np


class LocalModel(ABC):
    """A one-step model p(s' | s, a), refitted online from the last n transitions."""

    @abstractmethod
    def update(self, s: np.ndarray, a: np.ndarray, s_next: np.ndarray) -> None:
        """Feed one observed transition (s (13,), a (6,), s_next (13,)) into R_fitting."""

    @abstractmethod
    def reset(self) -> None:
        """Empty the fitting buffer (Algorithm 1 clears R_fitting at the end of each episode)."""

    @abstractmethod
    def predict(self, s: np.ndarray, a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Mean (13,) and covariance (13, 13) of s_{t+1}."""

    @abstractmethod
    def linearize(self, s: np.ndarray, a: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(A (13, 13), B (13, 6), c (13,)) with mean(s', a') ≈ A s' + B a' + c near (s, a)."""

    @property
    @abstractmethod
    def ready(self) -> bool:
        """True once the fitting buffer holds n transitions (the planner uses the prior before)."""

    def refit(self) -> None:  # noqa: B027 - a no-op for models that have nothing to fit
        """Fit to the current R_fitting now (Algorithm 1 refits once R_fitting is full). Models
        that fit lazily would otherwise do it at their next query, with the same result."""
