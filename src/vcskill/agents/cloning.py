"""Prior data for the actor: a behaviour-cloning term on demonstrations (TD3+BC style).

The MPC episodes of MGE (Algorithm 1, episodes ≤ I) are demonstrations the actor can clone. The
actor loss of DDPG/TD3 becomes (Fujimoto & Gu 2021, TD3+BC, with λ = 1/mean|Q| and
``bc_weight`` = 1/α):

    L_actor = −mean Q(s, μ(s)) / mean|Q(s, μ(s))|  +  bc_weight · mean (μ(s_d) − a_d)²

on an ordinary replay minibatch s and a separate minibatch (s_d, a_d) of the :class:`DemoBuffer`
(Q the first critic; the scale mean|Q| held constant and floored at 1e-6; the second mean over
rows and action entries): :func:`bc_actor_loss`. The Q normalization makes the weight scale-free, so the cloning neither
drowns in nor dominates a critic whose values grow during training. No Q-filter: the early
critic rates its own corner action above the MPC's (issue 11), so a filter drops good samples.

The demo buffer holds only transitions the training loop *stored* while the MPC acted (never an
LPPR step, never a simulation error), plus — with self-imitation — the stored transitions of the
actor's own successful episodes and, with MGE's upright guide, the guide's labels for the states
the actor visited beyond its tilt threshold (DAgger). It has its own RNG, so the global RNG stream (SB3's replay
sampling) is that of a run without it.
"""

from __future__ import annotations

import numpy as np
import torch as th
from torch.nn import functional as F

from vcskill.agents.update import Networks, OwnUpdate

SOURCES = {"mpc": 0, "self": 1, "guide": 2}
"""Where a demonstration comes from: a stored step the MPC (or MGE's guide) executed, a stored step
of the actor's own successful episode, or the upright guide's label for a state the actor visited."""


class DemoBuffer:
    """FIFO set of (obs, action) demonstrations with its own sampling RNG."""

    def __init__(self, capacity: int, obs_dim: int, act_dim: int, rng: np.random.Generator):
        self.capacity = int(capacity)
        self.obs = np.zeros((self.capacity, obs_dim), dtype=np.float32)
        self.actions = np.zeros((self.capacity, act_dim), dtype=np.float32)
        self.source = np.zeros(self.capacity, dtype=np.int8)  # SOURCES: 0 = MPC, 1 = own success, 2 = guide label
        self.pos = 0
        self.full = False
        self.rng = rng
        self.added = {"mpc": 0, "self": 0}

    def size(self) -> int:
        return self.capacity if self.full else self.pos

    def count(self, source: str) -> int:
        """Demonstrations of ``source`` (SOURCES: 'mpc', 'self', 'guide') held now."""
        return int(np.sum(self.source[:self.size()] == SOURCES[source]))

    def add(self, obs, action, source: str = "mpc") -> None:
        self.obs[self.pos] = obs
        self.actions[self.pos] = action
        self.source[self.pos] = SOURCES[source]
        self.added[source] = self.added.get(source, 0) + 1
        self.pos = (self.pos + 1) % self.capacity
        self.full = self.full or self.pos == 0

    def sample(self, n: int, guide_share: float = 0.0) -> tuple[th.Tensor, th.Tensor]:
        """n rows, uniform over the buffer; with ``guide_share`` > 0 (and guide labels present, and
        other rows too) round(guide_share · n) rows are guide labels and the rest are drawn
        uniformly from the other rows."""
        source = self.source[:self.size()]
        guide = np.flatnonzero(source == SOURCES["guide"]) if guide_share > 0 else np.empty(0, dtype=int)
        if len(guide) and len(guide) < len(source):
            k = int(round(guide_share * n))
            others = np.flatnonzero(source != SOURCES["guide"])
            index = np.concatenate([guide[self.rng.integers(0, len(guide), size=k)],
                                    others[self.rng.integers(0, len(others), size=n - k)]])
        else:
            index = self.rng.integers(0, self.size(), size=n)
        return th.as_tensor(self.obs[index]), th.as_tensor(self.actions[index])


def bc_actor_loss(nets: Networks, obs: th.Tensor, demo_obs: th.Tensor, demo_actions: th.Tensor,
                  bc_weight: float) -> tuple[th.Tensor, dict[str, th.Tensor]]:
    """The actor loss with cloning (module docstring) on replay rows s and demonstrations (s_d, a_d):

        L = −mean Q₁(s, μ(s)) / max(mean |Q₁(s, μ(s))|, 1e-6) + bc_weight · mean (μ(s_d) − a_d)²

    the scale max(…) held constant (no gradient through it), the second mean over rows and action
    entries (``F.mse_loss``). Returns L and {"bc_loss": that mean square}."""
    q = nets.q1(obs, nets.actor(obs))
    with th.no_grad():
        scale = q.abs().mean().clamp_min(1e-6)
    q_term = -q.mean() / scale
    bc_loss = F.mse_loss(nets.actor(demo_obs), demo_actions)
    return q_term + bc_weight * bc_loss, {"bc_loss": bc_loss}


class BehaviourCloningMixin(OwnUpdate):
    """Our DDPG/TD3 update (:class:`~vcskill.agents.update.OwnUpdate`) with :func:`bc_actor_loss`
    while ``bc_weight`` > 0 and ``demo_buffer`` holds data; otherwise SB3's actor loss."""

    bc_weight: float = 0.0
    bc_guide_share: float = 0.0
    demo_buffer: DemoBuffer | None = None

    def _excluded_save_params(self) -> list[str]:
        return super()._excluded_save_params() + ["demo_buffer"]

    def _bc_active(self) -> bool:
        return self.bc_weight > 0 and self.demo_buffer is not None and self.demo_buffer.size() > 0

    def actor_loss(self, nets: Networks, obs: th.Tensor) -> tuple[th.Tensor, dict[str, th.Tensor]]:
        if not self._bc_active():
            return super().actor_loss(nets, obs)
        self.logger.record("train/demo_size", self.demo_buffer.size())
        demo_obs, demo_actions = self.demo_buffer.sample(len(obs), self.bc_guide_share)
        return bc_actor_loss(nets, obs, demo_obs, demo_actions, self.bc_weight)
