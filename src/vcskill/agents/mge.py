"""Model-guided exploration (MGE, paper §III.B and Algorithm 1): a guide acts for the first I episodes.

For the first I episodes the executed action is the guide's plus the learner's Gaussian noise;
afterwards the learner's own policy acts. The guide of Algorithm 1 is π^MPC — a one-step
box-constrained iLQG on the KLMF local model (:class:`MPCGuide`). R_fitting, KLMF's fitting buffer,
is fed with every transition that is stored for the learner while the guide acts (never one taken
while LPPR acted), KLMF is refitted once R_fitting is full, and R_fitting is emptied at the start of
each episode.

Beyond the paper, a guide can be a sequence (:class:`GuideSequence`): the first guide that handles
a state acts in it. The full-range preset puts the :class:`UprightGuide` — rotate a peg tilted
beyond what passive compliance can enter upright — before the MPC; it also labels the states the
actor visits beyond its threshold with its rotation step (DAgger, Ross et al. 2011). The search
guide (``vcskill.agents.search``) can stand between them: it slides the peg along the edge towards a hole
that is not where the robot thinks it is, and labels the actor's states it would handle.
"""

from __future__ import annotations

import math
from typing import Protocol

import numpy as np

from vcskill.agents.exploration import Learner
from vcskill.agents.search import SearchGuide
from vcskill.planning.settings import EXPLORATION, PLANNERS, PlannerSettings, guide_model, guide_planner
from vcskill.task import TaskConfig, extra_obs_slice, normalize_action

UPRIGHT_STIFFNESS = (1000.0, 2000.0, 100.0)
"""(k_x, k_y, k_w) [N/m, N/m, N·m/rad] while a tilted peg is rotated upright, stiff in w: MGE's
upright guide and the lift-and-rotate baseline's rotate phase. A spatial task takes each DOF's kind's
value (``TaskConfig.per_dof``): 1000 N/m in x and z, 100 N·m/rad about all three axes."""


def measured_tilt(obs: np.ndarray, task: TaskConfig) -> np.ndarray:
    """The peg's tilt [rad] from a normalized observation with ``TaskConfig.observe_tilt``, one number per
    ``task.tilt_dofs``: planar [w] (entry 13); spatial [θ_x, θ_z] (entries 25, 26; ``sim.robot3d.tilt_vector``)."""
    return np.asarray(obs[extra_obs_slice(task, "tilt")], dtype=float) * task.tilt_scale


def tilt_magnitude(obs: np.ndarray, task: TaskConfig) -> float:
    """|tilt| [rad] of a normalized observation with ``TaskConfig.observe_tilt``: planar |w|, spatial the angle
    θ between the peg's axis and the vertical (the norm of the tilt vector)."""
    return math.hypot(*measured_tilt(obs, task))


def upright_action(obs: np.ndarray, task: TaskConfig) -> np.ndarray:
    """The upright guide's rotation step for a peg tilted beyond what passive compliance can enter.

    Turns the reference towards the hole's axis — each tilt DOF's reference (planar w; spatial r_x and r_z)
    towards 0, at most its Δ^Lmt of eq. (3) per step; the yaw r_y is left alone — with a stiff rotational
    stiffness, lifting the reference while the peg presses on something (|f_y| > 1 N), never moving it
    sideways. Reads the measured tilt appended to a normalized observation with ``TaskConfig.observe_tilt``,
    and e of eq. (8): the reference's tilt is the measured tilt plus e on the tilt DOFs (w_d = w + e_w; in 3D
    to first order, exactly at upright, where the loop settles). Normalized action (2n,).
    """
    tilt_dofs = task.tilt_dofs
    reference_tilt = measured_tilt(obs, task) + obs[tilt_dofs] * task.deviation_scale[tilt_dofs]  # x_d = x + e
    f_y = obs[task.obs_slices["f"].start + 1] * task.force_limit[1]
    pressed = abs(f_y) > 1.0
    step = task.step_limit
    delta = np.zeros(task.n_dof)
    delta[1] = step[1] if pressed else 0.0
    delta[tilt_dofs] = np.clip(-reference_tilt, -step[tilt_dofs], step[tilt_dofs])
    return normalize_action(np.concatenate([delta, task.per_dof(UPRIGHT_STIFFNESS)]), task)


class Guide(Protocol):
    """What acts in MGE's guided episodes. Actions are normalized (2n,), before exploration noise."""

    def reset(self) -> None:
        """A training episode begins."""

    def handles(self, obs: np.ndarray) -> bool:
        """Whether this guide acts in state ``obs`` (in a sequence, the first that handles it acts)."""

    def act(self, obs: np.ndarray) -> np.ndarray:
        """The guide's action in ``obs``."""

    def observe(self, s: np.ndarray, a: np.ndarray, s_next: np.ndarray) -> None:
        """A transition the guide acted in was stored for the learner."""

    def label(self, obs: np.ndarray) -> np.ndarray | None:
        """The guide's answer in a state the actor visited (a DAgger label), or None."""

    def explores(self, obs: np.ndarray) -> bool:
        """Whether the learner's exploration noise is added to the guide's action in ``obs`` (Algorithm 1:
        the MPC's; a scripted demonstration can be kept noise-free)."""


class MPCGuide:
    """π^MPC on KLMF (Algorithm 1), built from one settings object (``vcskill.planning.settings``).

    ``eta_mode``: 'constant', 'online' or 'optimistic'; ``model_name``: the local model planned on, one
    of GUIDE_MODELS (KLMF, the paper's, by default; :func:`~vcskill.planning.settings.guide_model`).
    ``model`` is that LocalModel, ``mpc`` the MPCPolicy on it, both sized by the task's DOFs; both see
    the state (8), the first ``task.state_dim`` entries of the observation (13 planar, 25 spatial).
    """

    def __init__(self, task: TaskConfig, settings: PlannerSettings = EXPLORATION, eta_mode: str = "constant",
                 model_name: str = "klmf"):
        self.task, self.settings = task, settings
        self.model = guide_model(task, settings, eta_mode, model_name)
        self.mpc = guide_planner(task, settings, self.model)
        self.calls = 0
        """Actions planned so far."""

    def reset(self) -> None:
        self.mpc.reset()  # R_fitting ← ∅, the warm start forgotten

    def handles(self, obs: np.ndarray) -> bool:
        return True

    def act(self, obs: np.ndarray) -> np.ndarray:
        self.calls += 1
        return self.mpc.act(np.asarray(obs, dtype=float)[: self.task.state_dim])

    def observe(self, s, a, s_next) -> None:
        """R_fitting ← R_fitting ∪ {(s, a, s')}; refit KLMF once R_fitting is full (Algorithm 1)."""
        n = self.task.state_dim
        self.mpc.observe(s[:n], a, s_next[:n])
        if self.model.ready:
            self.model.refit()

    def label(self, obs: np.ndarray) -> None:
        return None

    def explores(self, obs: np.ndarray) -> bool:
        return True

    # --- checkpointing: the MPC holds closures, the model is plain data ---
    def __getstate__(self) -> dict:
        state = self.__dict__.copy()
        del state["mpc"]
        return state

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        self.mpc = guide_planner(self.task, self.settings, self.model)


class UprightGuide:
    """Rotate the peg upright (:func:`upright_action`) while its measured tilt exceeds ``above_deg`` (its
    magnitude, :func:`tilt_magnitude`: in 3D the angle from the vertical in any direction; needs
    ``TaskConfig.observe_tilt``); with ``until_depth_mm`` > 0, only until the tip is deeper than
    that in the hole (ξ · H): inside, the walls set the axis, and a hole whose axis is off the robot's
    (``TaskConfig.hole_axis_deg``) jams a peg held upright in the robot's frame. Its steps are kept out
    of R_fitting: a rotation would mislead the fit."""

    def __init__(self, task: TaskConfig, above_deg: float, until_depth_mm: float = 0.0):
        if not task.observe_tilt:
            raise ValueError("the upright guide reads the measured tilt (TaskConfig.observe_tilt)")
        if not above_deg > 0:
            raise ValueError(f"above_deg: must be > 0, got {above_deg!r}")
        if not until_depth_mm >= 0:
            raise ValueError(f"until_depth_mm: must be ≥ 0, got {until_depth_mm!r}")
        self.task = task
        self.above = np.radians(above_deg)
        self.until_depth = until_depth_mm / task.hole_depth_mm if until_depth_mm > 0 else math.inf
        """The depth fraction ξ beyond which the guide stands down (inf: never)."""

    def reset(self) -> None:
        pass

    def handles(self, obs: np.ndarray) -> bool:
        xi = obs[self.task.xi_index]  # ξ is not scaled by the normalization
        return tilt_magnitude(obs, self.task) > self.above and xi <= self.until_depth

    def act(self, obs: np.ndarray) -> np.ndarray:
        return upright_action(obs, self.task)

    def observe(self, s, a, s_next) -> None:
        pass

    def label(self, obs: np.ndarray) -> np.ndarray | None:
        return upright_action(obs, self.task) if self.handles(obs) else None

    def explores(self, obs: np.ndarray) -> bool:
        return True


class GuideSequence:
    """Guides in order: in each state the first that handles it acts (the last should handle every state)."""

    def __init__(self, guides: list):
        if not guides:
            raise ValueError("guides: at least one")
        self.guides = list(guides)

    def _acting(self, obs: np.ndarray):
        return next((g for g in self.guides if g.handles(obs)), self.guides[-1])

    def reset(self) -> None:
        for guide in self.guides:
            guide.reset()

    def handles(self, obs: np.ndarray) -> bool:
        return any(g.handles(obs) for g in self.guides)

    def act(self, obs: np.ndarray) -> np.ndarray:
        return self._acting(obs).act(obs)

    def observe(self, s, a, s_next) -> None:
        self._acting(s).observe(s, a, s_next)

    def label(self, obs: np.ndarray) -> np.ndarray | None:
        return next((label for g in self.guides if (label := g.label(obs)) is not None), None)

    def explores(self, obs: np.ndarray) -> bool:
        return self._acting(obs).explores(obs)


def make_guide(task: TaskConfig, planner: str = "exploration", eta: str = "online",
               upright_above_deg: float = 0.0, search: bool = False, model: str = "klmf",
               upright_until_depth_mm: float = 0.0) -> Guide:
    """The guide of a ``GuideConfig``: the MPC of ``planner`` (PLANNERS) on ``model`` (GUIDE_MODELS),
    after the upright guide if ``upright_above_deg`` > 0, and after the search guide
    (:class:`~vcskill.agents.search.SearchGuide`: find a hole that is off, before the MPC inserts) if
    ``search``; in that order."""
    if planner not in PLANNERS:
        raise ValueError(f"planner: must be one of {', '.join(PLANNERS)}, got {planner!r}")
    mpc = MPCGuide(task, PLANNERS[planner], eta, model)
    before = [UprightGuide(task, upright_above_deg, upright_until_depth_mm)] if upright_above_deg > 0 else []
    if search:
        before.append(SearchGuide(task))
    return GuideSequence([*before, mpc]) if before else mpc


class ModelGuidedExploration:
    """The guide acts for the first ``episodes`` episodes (I of Algorithm 1), then the learner's actor."""

    name = "mge"

    def __init__(self, guide: Guide, episodes: int = 10):
        self.guide = guide
        self.episodes = int(episodes)
        self.guiding = False
        """Whether the guide acts in the current episode."""

    # --- the ExplorationMechanism interface ---------------------------------------------------
    def on_episode_start(self, episode: int) -> None:
        """R_fitting ← ∅; the guide acts while episode < I."""
        self.guide.reset()
        self.guiding = episode < self.episodes

    def act(self, obs: np.ndarray, learner: Learner) -> tuple[np.ndarray, str]:
        """a_t = guide(s_t) + noise while guiding (Algorithm 1; a guide that does not explore in s_t acts
        noise-free), else the learner's exploration."""
        if self.guiding:
            explores = self.guide.explores(obs)
            action = self.guide.act(obs)
            return (learner.noisy(action) if explores else action), "mpc"
        return learner.explore(obs), "actor"

    def on_stored(self, s, a, s_next, learner: Learner) -> int:
        """While guiding, the guide learns from the stored transition (MPC: R_fitting, refit)."""
        if self.guiding:
            self.guide.observe(s, a, s_next)
        return 0

    def expert_label(self, obs: np.ndarray) -> np.ndarray | None:
        """The guide's DAgger label for a state the actor visited (the upright guide's), or None."""
        return self.guide.label(obs)
