"""Planning: box-constrained iLQG (Tassa et al. 2014), the task cost of eq. (10, 11) and the MPC
policy of the paper's model-guided exploration (§III.B, Algorithm 1). See docs/planning.md."""

from vcskill.planning.cost import QuadraticCost, TaskCost, smooth_max_sq, smooth_max_sq_derivatives
from vcskill.planning.ilqg import (
    CONVERGED_COST,
    CONVERGED_GRADIENT,
    DEFAULT_ALPHAS,
    MAX_ITER,
    REGULARIZATION_LIMIT,
    Cost,
    Dynamics,
    ILQGResult,
    ilqg,
    linear_dynamics,
)
from vcskill.planning.mpc import MPC_ILQG_DEFAULTS, MPCPolicy, model_dynamics

__all__ = [
    "CONVERGED_COST",
    "CONVERGED_GRADIENT",
    "DEFAULT_ALPHAS",
    "MAX_ITER",
    "MPC_ILQG_DEFAULTS",
    "REGULARIZATION_LIMIT",
    "Cost",
    "Dynamics",
    "ILQGResult",
    "MPCPolicy",
    "QuadraticCost",
    "TaskCost",
    "ilqg",
    "linear_dynamics",
    "model_dynamics",
    "smooth_max_sq",
    "smooth_max_sq_derivatives",
]
