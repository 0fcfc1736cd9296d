"""Prior data for the actor: a behaviour-cloning term on demonstrations (TD3+BC style).

The MPC episodes of MGE (Algorithm 1, episodes ≤ I) are demonstrations the actor can clone. The
actor loss of DDPG/TD3 becomes (Fujimoto & Gu 2021, TD3+BC, with λ = 1/mean|Q| and
``bc_weight`` = 1/α):

    L_actor = −mean Q(s, μ(s)) / mean|Q(s, μ(s))|  +  bc_weight · mean ‖μ(s_d) − a_d‖²

on an ordinary replay minibatch s and a separate minibatch (s_d, a_d) of the
:class:`DemoBuffer`. The Q normalization makes the weight scale-free, so the cloning neither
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

    def sample(self, n: int, mpc_share: float = 0.0, guide_share: float = 0.0) -> tuple[th.Tensor, th.Tensor]:
        """n rows, uniform over the buffer; with ``mpc_share`` > 0 (and both sources present)
        exactly round(mpc_share · n) of them from the MPC's demonstrations, the rest from own
        successes; with ``guide_share`` > 0 (and guide labels present) round(guide_share · n) rows
        are guide labels and the rest are drawn uniformly from the other rows (mpc_share then unused)."""
        source = self.source[:self.size()]
        guide = np.flatnonzero(source == SOURCES["guide"]) if guide_share > 0 else np.empty(0, dtype=int)
        if len(guide) and len(guide) < len(source):
            k = int(round(guide_share * n))
            others = np.flatnonzero(source != SOURCES["guide"])
            index = np.concatenate([guide[self.rng.integers(0, len(guide), size=k)],
                                    others[self.rng.integers(0, len(others), size=n - k)]])
        elif mpc_share <= 0:
            index = self.rng.integers(0, self.size(), size=n)
        else:
            mpc, own = np.flatnonzero(source == 0), np.flatnonzero(source == 1)
            if len(mpc) == 0 or len(own) == 0:
                index = self.rng.integers(0, self.size(), size=n)
            else:
                k = int(round(mpc_share * n))
                index = np.concatenate([mpc[self.rng.integers(0, len(mpc), size=k)],
                                        own[self.rng.integers(0, len(own), size=n - k)]])
        return th.as_tensor(self.obs[index]), th.as_tensor(self.actions[index])


class BehaviourCloningMixin:
    """DDPG/TD3 ``train`` with the normalized-Q + BC actor loss while ``bc_weight`` > 0 and
    ``demo_buffer`` holds data; otherwise SB3's own ``train``, call for call."""

    bc_weight: float = 0.0
    bc_mpc_share: float = 0.0
    bc_guide_share: float = 0.0
    demo_buffer: DemoBuffer | None = None

    def _excluded_save_params(self) -> list[str]:
        return super()._excluded_save_params() + ["demo_buffer"]

    def _bc_active(self) -> bool:
        return self.bc_weight > 0 and self.demo_buffer is not None and self.demo_buffer.size() > 0

    def train(self, gradient_steps: int, batch_size: int = 100) -> None:
        if not self._bc_active():
            return super().train(gradient_steps, batch_size)
        # SB3 TD3.train (stable-baselines3 2.x), the actor loss replaced; everything else as SB3.
        from stable_baselines3.common.utils import polyak_update

        self.policy.set_training_mode(True)
        self._update_learning_rate([self.actor.optimizer, self.critic.optimizer])
        actor_losses, critic_losses, bc_losses = [], [], []
        for _ in range(gradient_steps):
            self._n_updates += 1
            replay_data = self.replay_buffer.sample(batch_size, env=self._vec_normalize_env)
            discounts = replay_data.discounts if getattr(replay_data, "discounts", None) is not None else self.gamma
            with th.no_grad():
                noise = replay_data.actions.clone().data.normal_(0, self.target_policy_noise)
                noise = noise.clamp(-self.target_noise_clip, self.target_noise_clip)
                next_actions = (self.actor_target(replay_data.next_observations) + noise).clamp(-1, 1)
                next_q_values = th.cat(self.critic_target(replay_data.next_observations, next_actions), dim=1)
                next_q_values, _ = th.min(next_q_values, dim=1, keepdim=True)
                target_q_values = replay_data.rewards + (1 - replay_data.dones) * discounts * next_q_values
            current_q_values = self.critic(replay_data.observations, replay_data.actions)
            critic_loss = sum(F.mse_loss(current_q, target_q_values) for current_q in current_q_values)
            critic_losses.append(critic_loss.item())
            self.critic.optimizer.zero_grad()
            critic_loss.backward()
            self.critic.optimizer.step()

            if self._n_updates % self.policy_delay == 0:
                q = self.critic.q1_forward(replay_data.observations, self.actor(replay_data.observations))
                q_term = -q.mean() / q.abs().mean().detach().clamp_min(1e-6)
                demo_obs, demo_actions = self.demo_buffer.sample(batch_size, self.bc_mpc_share, self.bc_guide_share)
                bc_loss = F.mse_loss(self.actor(demo_obs), demo_actions)
                actor_loss = q_term + self.bc_weight * bc_loss
                actor_losses.append(actor_loss.item())
                bc_losses.append(bc_loss.item())
                self.actor.optimizer.zero_grad()
                actor_loss.backward()
                self.actor.optimizer.step()
                polyak_update(self.critic.parameters(), self.critic_target.parameters(), self.tau)
                polyak_update(self.actor.parameters(), self.actor_target.parameters(), self.tau)
                polyak_update(self.critic_batch_norm_stats, self.critic_batch_norm_stats_target, 1.0)
                polyak_update(self.actor_batch_norm_stats, self.actor_batch_norm_stats_target, 1.0)

        self.logger.record("train/n_updates", self._n_updates, exclude="tensorboard")
        if actor_losses:
            self.logger.record("train/actor_loss", np.mean(actor_losses))
            self.logger.record("train/bc_loss", np.mean(bc_losses))
        self.logger.record("train/critic_loss", np.mean(critic_losses))
        self.logger.record("train/demo_size", self.demo_buffer.size())
