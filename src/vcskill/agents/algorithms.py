"""The SB3 learners: DDPG (TD3 with the tricks off), TD3 and SAC, with separate actor/critic rates.

SB3 gives every optimizer of an algorithm the one ``learning_rate``; the paper trains the actor
at 3e−4 and the critic at 1e−4 (§IV.A). :class:`SplitLearningRate` keeps two rates, sets them on
the optimizers when the model is built (and loaded) and in ``_update_learning_rate``, which
``train`` (ours for DDPG/TD3, :mod:`vcskill.agents.update`; SB3's for SAC) calls before each batch
of gradient steps. The replay buffer is always a
:class:`~vcskill.agents.replay.MixedReplayBuffer` (with ``synthetic_ratio`` 0 unless ImR).
"""

from __future__ import annotations

import numpy as np
import torch as th
from stable_baselines3 import DDPG, SAC, TD3
from stable_baselines3.common.logger import Logger
from stable_baselines3.common.utils import update_learning_rate

from vcskill.agents.cloning import BehaviourCloningMixin
from vcskill.agents.config import TrainConfig
from vcskill.agents.replay import MixedReplayBuffer


class SplitLearningRate:
    """Mixin for SB3 off-policy algorithms: ``actor_learning_rate`` and ``critic_learning_rate``.

    Any other optimizer (SAC's entropy coefficient) keeps the actor's rate as configured, as in SB3
    where it follows the single ``learning_rate``: the actor freeze (``actor_learning_rate`` → 0)
    does not stop it.
    """

    entropy_learning_rate: float | None = None  # the class default serves models saved before it

    def __init__(self, *args, actor_learning_rate: float | None = None,
                 critic_learning_rate: float | None = None, **kwargs):
        self.actor_learning_rate = actor_learning_rate
        self.critic_learning_rate = critic_learning_rate
        self.entropy_learning_rate = actor_learning_rate
        super().__init__(*args, **kwargs)

    def _rate_for(self, optimizer) -> float:
        if optimizer is self.critic.optimizer and self.critic_learning_rate is not None:
            return float(self.critic_learning_rate)
        if optimizer is not self.actor.optimizer and self.entropy_learning_rate is not None:
            return float(self.entropy_learning_rate)
        if self.actor_learning_rate is not None:
            return float(self.actor_learning_rate)
        return float(self.lr_schedule(self._current_progress_remaining))

    def _setup_model(self) -> None:
        super()._setup_model()
        for optimizer in self._all_optimizers():
            update_learning_rate(optimizer, self._rate_for(optimizer))

    def _all_optimizers(self) -> list:
        optimizers = [self.actor.optimizer, self.critic.optimizer]
        extra = getattr(self, "ent_coef_optimizer", None)
        return optimizers + ([extra] if extra is not None else [])

    def _update_learning_rate(self, optimizers) -> None:
        if not isinstance(optimizers, list):
            optimizers = [optimizers]
        self.logger.record("train/actor_learning_rate", self._rate_for(self.actor.optimizer))
        self.logger.record("train/critic_learning_rate", self._rate_for(self.critic.optimizer))
        for optimizer in optimizers:
            update_learning_rate(optimizer, self._rate_for(optimizer))


class PaperDDPG(SplitLearningRate, BehaviourCloningMixin, DDPG):
    """DDPG (Lillicrap et al.) as SB3 builds it: TD3 with one critic, no target smoothing, no delay;
    our update with the cloning term (:class:`~vcskill.agents.cloning.BehaviourCloningMixin`)."""


class SplitTD3(SplitLearningRate, BehaviourCloningMixin, TD3):
    """SB3 TD3 (twin critics, delayed actor, target smoothing) with split learning rates; our update
    with the cloning term (:class:`~vcskill.agents.cloning.BehaviourCloningMixin`)."""


class SplitSAC(SplitLearningRate, SAC):
    """SB3 SAC (automatic entropy) with split learning rates."""


ALGORITHMS = {"ddpg": PaperDDPG, "td3": SplitTD3, "sac": SplitSAC}


def make_algorithm(config: TrainConfig, observation_space, action_space, logger: Logger | None = None):
    """A fresh, seeded SB3 learner for ``config`` on these spaces (SB3 seeds torch, numpy, random).

    The learner does not own the env (our loop steps it, not ``learn``), so SB3 never wraps or
    resets it.
    """
    cls = ALGORITHMS[config.algorithm]
    learner = config.learner
    kwargs = dict(
        learning_rate=learner.actor_learning_rate,
        actor_learning_rate=learner.actor_learning_rate,
        critic_learning_rate=learner.critic_learning_rate,
        buffer_size=learner.buffer_size,
        learning_starts=0,
        batch_size=learner.batch_size,
        tau=learner.tau,
        gamma=learner.gamma,
        train_freq=1,
        gradient_steps=1,
        replay_buffer_class=MixedReplayBuffer,
        replay_buffer_kwargs=dict(synthetic_ratio=config.imr.ratio if config.mechanism == "imr" else 0.0),
        policy_kwargs=dict(net_arch=list(learner.net_arch)),
        seed=config.seed,
        device="cpu",
        verbose=0,
    )
    if config.algorithm == "sac":
        kwargs["target_entropy"] = -float(np.prod(action_space.shape))  # SB3's "auto", which reads self.env
    policy = "MlpPolicy"
    if learner.symmetric_actor and config.algorithm != "sac":
        from vcskill.agents.symmetry import SymmetricTD3Policy

        policy = SymmetricTD3Policy
        if config.task.dofs != "planar":  # the spatial task's group, D4 (the planar policy is built as before)
            kwargs["policy_kwargs"]["dofs"] = config.task.dofs
            if config.task.observe_tilt:  # the group maps the appended tilt too
                kwargs["policy_kwargs"]["observe_tilt"] = True
    model = cls(policy, None, _init_setup_model=False, **kwargs)
    if config.algorithm != "sac":
        model.bc_weight = float(config.cloning.weight)  # the demo buffer is attached by the training loop
        model.bc_guide_share = float(config.cloning.guide_share)
    model.observation_space = observation_space
    model.action_space = action_space
    model.n_envs = 1
    model._setup_model()
    model.set_logger(logger if logger is not None else Logger(folder=None, output_formats=[]))
    return model


def load_algorithm(path, algorithm: str, logger: Logger | None = None):
    """Load an SB3 zip saved by the training loop (no env needed; CPU). Reseeds torch (SB3)."""
    model = ALGORITHMS[algorithm].load(path, device="cpu")
    model.set_logger(logger if logger is not None else Logger(folder=None, output_formats=[]))
    return model


def policy_actions(model, obs: np.ndarray, *, deterministic: bool) -> np.ndarray:
    """The policy's normalized actions for a batch of normalized observations (B, 13) -> (B, 6).

    TD3/DDPG: the actor μ(s) (``deterministic`` is irrelevant). SAC: the mean action if
    ``deterministic``, else a sample (torch RNG). Bypasses ``model.predict``'s checks, ~4× faster.
    """
    with th.no_grad():
        tensor = th.as_tensor(np.asarray(obs, dtype=np.float32))
        actions = model.policy._predict(tensor, deterministic=deterministic)
    return actions.numpy().astype(np.float64)
