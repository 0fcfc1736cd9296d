"""MixedReplayBuffer: SB3's replay buffer R_DDPG plus a flagged buffer of synthetic transitions.

Real transitions go through SB3's ``add`` (FIFO, capacity b). Imagination rollouts (ImR,
Gu et al. 2016) go to a separate FIFO buffer through :meth:`add_synthetic`; every minibatch that
SB3's ``train`` draws with :meth:`sample` holds exactly ``round(synthetic_ratio · batch)``
synthetic transitions (once any exist) and real ones for the rest. ``last_synthetic_mask``
flags which rows of the latest minibatch were synthetic. With ``synthetic_ratio = 0`` this is
SB3's ``ReplayBuffer``, sample for sample (same calls to numpy's global RNG).
"""

from __future__ import annotations

import numpy as np
import torch as th
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.type_aliases import ReplayBufferSamples


class MixedReplayBuffer(ReplayBuffer):
    """SB3 ``ReplayBuffer`` of real transitions + a synthetic buffer mixed into each minibatch."""

    def __init__(self, buffer_size, observation_space, action_space, device="cpu", n_envs=1,
                 optimize_memory_usage=False, handle_timeout_termination=True, *,
                 synthetic_size: int = 1000, synthetic_ratio: float = 0.0):
        super().__init__(buffer_size, observation_space, action_space, device=device, n_envs=n_envs,
                         optimize_memory_usage=optimize_memory_usage,
                         handle_timeout_termination=handle_timeout_termination)
        if not 0.0 <= synthetic_ratio < 1.0:
            raise ValueError(f"synthetic_ratio: must lie in [0, 1), got {synthetic_ratio}")
        self.synthetic_ratio = float(synthetic_ratio)
        self.synthetic = ReplayBuffer(synthetic_size, observation_space, action_space, device=device,
                                      n_envs=1, handle_timeout_termination=False)
        self.synthetic_added = 0
        """Synthetic transitions added so far (the buffer keeps the last ``synthetic_size``)."""
        self.last_synthetic_mask: np.ndarray | None = None
        """(batch,) bool: which rows of the latest ``sample`` came from the synthetic buffer."""

    def add_synthetic(self, obs: np.ndarray, next_obs: np.ndarray, action: np.ndarray, reward: float,
                      done: bool) -> None:
        """Store one imagined transition (obs (13,), next_obs (13,), action (6,), reward, done)."""
        self.synthetic.add(
            np.asarray(obs, dtype=np.float32)[None], np.asarray(next_obs, dtype=np.float32)[None],
            np.asarray(action, dtype=np.float32)[None], np.array([reward], dtype=np.float32),
            np.array([done], dtype=np.float32), [{}],
        )
        self.synthetic_added += 1

    def synthetic_count(self, batch_size: int) -> int:
        """How many rows of a minibatch of ``batch_size`` are synthetic right now."""
        if self.synthetic_ratio <= 0 or self.synthetic.size() == 0:
            return 0
        return min(batch_size - 1, int(round(self.synthetic_ratio * batch_size)))

    def sample(self, batch_size: int, env=None) -> ReplayBufferSamples:
        n_synthetic = self.synthetic_count(batch_size)
        real = super().sample(batch_size - n_synthetic, env=env)
        mask = np.zeros(batch_size, dtype=bool)
        mask[batch_size - n_synthetic:] = True
        self.last_synthetic_mask = mask
        if n_synthetic == 0:
            return real
        imagined = self.synthetic.sample(n_synthetic, env=env)
        return ReplayBufferSamples(
            observations=th.cat([real.observations, imagined.observations]),
            actions=th.cat([real.actions, imagined.actions]),
            next_observations=th.cat([real.next_observations, imagined.next_observations]),
            dones=th.cat([real.dones, imagined.dones]),
            rewards=th.cat([real.rewards, imagined.rewards]),
        )

    def _get_samples(self, batch_inds: np.ndarray, env=None) -> ReplayBufferSamples:
        """SB3's ``_get_samples``, for one env without normalization as plain indexing (its
        ``randint(0, 1)`` env index draws nothing from numpy's RNG) and no second copy."""
        if self.n_envs != 1 or self.optimize_memory_usage or env is not None:
            return super()._get_samples(batch_inds, env=env)
        dones = self.dones[batch_inds, 0] * (1 - self.timeouts[batch_inds, 0])  # timeouts are not terminal
        return ReplayBufferSamples(
            observations=th.from_numpy(self.observations[batch_inds, 0]),
            actions=th.from_numpy(self.actions[batch_inds, 0]),
            next_observations=th.from_numpy(self.next_observations[batch_inds, 0]),
            dones=th.from_numpy(dones.reshape(-1, 1)),
            rewards=th.from_numpy(self.rewards[batch_inds, 0].reshape(-1, 1)),
        )

    def real_transitions(self) -> dict[str, np.ndarray]:
        """The stored real transitions, oldest first: obs (N, 13), next_obs, actions (N, 6), rewards, dones."""
        return _contents(self)

    def synthetic_transitions(self) -> dict[str, np.ndarray]:
        """The stored synthetic transitions, oldest first (same keys)."""
        return _contents(self.synthetic)


def _contents(buffer: ReplayBuffer) -> dict[str, np.ndarray]:
    n = buffer.size()
    order = np.arange(n) if not buffer.full else (buffer.pos + np.arange(n)) % buffer.buffer_size
    return {
        "obs": buffer.observations[order, 0].copy(),
        "next_obs": buffer.next_observations[order, 0].copy(),
        "actions": buffer.actions[order, 0].copy(),
        "rewards": buffer.rewards[order, 0].copy(),
        "dones": buffer.dones[order, 0].copy(),
    }
