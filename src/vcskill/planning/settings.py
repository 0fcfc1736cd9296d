"""π^MPC built from one settings object: the local model it plans on and the iLQG cost it minimizes.

Two settings exist (:data:`PLANNERS`):

* :data:`PAPER` — Algorithm 1 as written: the paper's KLMF (η = 0.99 on every DOF, eq. 12 fitted
  to s') and the bare cost −r of eq. (10, 11) in the full box of eq. (3). On the clamped-spring
  prior (13) the predicted motion does not depend on k, so this planner drives k to 0 and barely
  moves the peg (docs/planning.md).
* :data:`EXPLORATION` — what MGE explores with by default: a stiffness floor, a trust region, the
  eq. (6) energy term, η_y = 0.5 (the peg slides along y in the hole), eq. (12) fitted to the
  prior's residual, and the constant-η prior planned on while R_fitting fills. Tuned on closed-loop
  trials with seeds 100-104, never on the evaluation seeds (docs/planning.md).

η is defined here, once per planner: the guide's KLMF starts from ``settings.eta`` (and with
``eta_mode`` 'online'/'optimistic' estimates it from R_fitting with that as η0), and the planner's
prior uses the same value.

The model a guide plans on is KLMF by default; :data:`GUIDE_MODELS` names the alternatives the
paper compares it with (Table I), so that its claim — the fused model is what makes the guide
efficient — can be measured as a learning result (issue 23, docs/results.md).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from vcskill.models import (
    KalmanLocalModel,
    LinearGaussianFit,
    NIWLocalModel,
    OnlineEtaPrior,
    SpringPrior,
    WeightedAverageModel,
)
from vcskill.models.prior import PAPER_ETA
from vcskill.planning.cost import TaskCost
from vcskill.planning.mpc import MPCPolicy
from vcskill.task import TaskConfig

ETA_MODES = ("constant", "online", "optimistic")
GUIDE_MODELS = ("klmf", "prior", "fit", "niw", "average")
"""The local models a guide can plan on: KLMF (14, 17, 18; the paper's and the default), the prior
(13) alone, the linear fit (12) alone, the NIW average of guided policy search, the fixed 50/50
average of the prior and the fit (the four baselines of Table I)."""


@dataclass(frozen=True)
class PlannerSettings:
    """Everything that defines a guide's π^MPC besides the task."""

    eta: tuple[float, float, float] = PAPER_ETA
    """Clamping probabilities η of the prior (13) (η0 when estimated online)."""
    residual_fit: bool = False
    """Fit eq. (12) to the prior's residual s' − ŝ'_prior (KalmanLocalModel); False: to s'."""
    stiffness_floor: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """Least k/k^Lmt per DOF the planner may choose (0: the box of eq. 3). Like ``eta``, per planar DOF
    (x, y, w), each DOF of a spatial task taking its kind's value (TaskConfig.per_dof), or one per DOF."""
    action_weights: tuple[float, ...] = (0.0,) * 6
    """Trust-region weights on (Δx_d, Δy_d, Δw_d) around 0 and on k around the last stiffness (per planar
    action entry, expanded by TaskConfig.per_action, or one per action entry)."""
    energy_weight: float = 0.0
    """Weight of the predicted largest possible potential energy (eq. 6) in the cost."""
    initial_action: tuple[float, ...] | None = None
    """First warm start and trust-region centre (None: zeros)."""
    prior_until_ready: bool = False
    """Plan on the constant-η prior (13) while R_fitting fills (False: on the model, whose fusion
    then predicts with its own prior)."""
    horizon: int = 1
    """H of the iLQG MPC (paper: one step)."""
    model_n: int = 5
    """n, FIFO length of R_fitting (paper §IV.A: 5)."""


PAPER = PlannerSettings()
EXPLORATION = PlannerSettings(
    eta=(0.99, 0.5, 0.99), residual_fit=True, stiffness_floor=(0.05, 0.25, 0.025),
    action_weights=(0.2, 0.0, 0.2, 0.5, 0.5, 0.5), energy_weight=0.1,
    initial_action=(0.0, 0.0, 0.0, -0.8, -0.5, -0.95),  # a soft lateral and rotational, moderate vertical spring
    prior_until_ready=True,
)
PLANNERS: dict[str, PlannerSettings] = {"exploration": EXPLORATION, "paper": PAPER}


def guide_model(task: TaskConfig, settings: PlannerSettings = EXPLORATION, eta_mode: str = "constant",
                model: str = "klmf"):
    """The local model a guide plans on (``model``, one of GUIDE_MODELS; KLMF by default), with the
    η of ``settings`` (η0 if ``eta_mode`` is 'online'; η̂ ≤ η0 if 'optimistic').

    Only KLMF fits eq. (12) to the prior's residual when ``settings.residual_fit``: the fit alone has
    no prior to subtract, and the NIW and 50/50 averages fuse a fit of s' by their definition."""
    if eta_mode not in ETA_MODES:
        raise ValueError(f"eta_mode: must be one of {ETA_MODES}, got {eta_mode!r}")
    if model not in GUIDE_MODELS:
        raise ValueError(f"model: must be one of {GUIDE_MODELS}, got {model!r}")
    n, eta = settings.model_n, np.asarray(settings.eta, dtype=float)
    online = {"eta_online": eta_mode != "constant", "eta_optimistic": eta_mode == "optimistic"}
    if model == "klmf":
        return KalmanLocalModel(task, n=n, eta=eta, residual_fit=settings.residual_fit, **online)
    if model == "prior":
        if eta_mode == "constant":
            return SpringPrior(task, eta=eta, n=n)
        return OnlineEtaPrior(task, eta=eta, n=n, optimistic=online["eta_optimistic"])
    if model == "fit":
        return LinearGaussianFit(n=n, task=task)
    if model == "niw":
        return NIWLocalModel(task, n=n, eta=eta, **online)
    return WeightedAverageModel(task, n=n, eta=eta, weight=0.5, **online)


def guide_planner(task: TaskConfig, settings: PlannerSettings = EXPLORATION, model=None,
                  eta_mode: str = "constant") -> MPCPolicy:
    """π^MPC of ``settings`` on ``model`` (a LocalModel; default: :func:`guide_model`'s KLMF)."""
    model = guide_model(task, settings, eta_mode) if model is None else model
    # the settings are per planar DOF (x, y, w) or per DOF of the task: expanded by DOF kind (TaskConfig.per_dof)
    floor = task.per_dof(settings.stiffness_floor)
    low = np.concatenate([-np.ones(task.n_dof), 2.0 * floor - 1.0])
    cost = TaskCost(task, action_weights=task.per_action(settings.action_weights), energy_weight=settings.energy_weight)
    initial = None if settings.initial_action is None else task.per_action(settings.initial_action)
    prior = SpringPrior(task, eta=np.asarray(settings.eta, dtype=float)) if settings.prior_until_ready else None
    return MPCPolicy(model, task, horizon=settings.horizon, prior=prior, cost=cost, initial_action=initial,
                     action_low=low)
