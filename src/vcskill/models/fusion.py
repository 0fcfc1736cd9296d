"""Plumbing shared by the models that fuse the spring prior (13) with the linear fit (12):
KLMF, the NIW "Average" and the fixed weighted average. Subclasses say how the two are fused."""

from __future__ import annotations

from vcskill.models.base import LocalModel
from vcskill.models.eta import OnlineEtaPrior
from vcskill.models.linear import DEFAULT_VAR, LinearGaussianFit, check_count
from vcskill.models.prior import SpringPrior
from vcskill.task import TaskConfig


class PriorAndFit(LocalModel):
    """Holds ``prior`` (SpringPrior) and ``linear`` (LinearGaussianFit over the same n transitions);
    both are fed every transition and emptied together. Fusion starts at ``min_samples``.
    ``eta_online``: the prior is :class:`~vcskill.models.eta.OnlineEtaPrior` (η estimated from
    R_fitting, η0 = ``eta``, κ = ``eta_strength``, capped at η0 if ``eta_optimistic``) instead of
    the constant-η eq. (13)."""

    def __init__(self, task: TaskConfig, n: int, eta, ridge: float, noise_floor: float, p_floor: float,
                 default_var: float = DEFAULT_VAR, min_samples: int | None = None,
                 eta_online: bool = False, eta_strength: float = 1.0, eta_optimistic: bool = False) -> None:
        if eta_online:
            self.prior = OnlineEtaPrior(task, eta=eta, n=n, default_var=default_var, p_floor=p_floor,
                                        strength=eta_strength, optimistic=eta_optimistic)
        else:
            self.prior = SpringPrior(task, eta=eta, n=n, default_var=default_var, p_floor=p_floor)
        self.eta_online = bool(eta_online)
        self.linear = LinearGaussianFit(n=n, ridge=ridge, noise_floor=noise_floor, fallback_var=default_var, task=task)
        self.state_dim, self.act_dim = task.state_dim, task.act_dim
        self.n = self.linear.n
        self.min_samples = self.n if min_samples is None else check_count(min_samples, "min_samples")
        if self.min_samples > self.n:
            raise ValueError(f"min_samples: must be ≤ n = {self.n}, got {self.min_samples}")

    def update(self, s, a, s_next) -> None:
        self.prior.update(s, a, s_next)  # feeds P (the prior's own error)
        self.linear.update(s, a, s_next)  # feeds R_fitting (12)

    def reset(self) -> None:
        self.prior.reset()
        self.linear.reset()

    def refit(self) -> None:
        if self.linear.n_samples:
            self.linear.fit()  # cached until the next update

    @property
    def ready(self) -> bool:
        return self.linear.ready

    @property
    def fusing(self) -> bool:
        """True when predictions fuse (buffer ≥ min_samples); otherwise the prior alone."""
        return self.linear.n_samples >= self.min_samples
