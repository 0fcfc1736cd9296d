"""n-step returns on the replay buffer R_DDPG (SB3's ``NStepReplayBuffer`` sampling).

The critic's target becomes Σ_{k<n} γ^k r_{t+k} + γ^n Q'(s_{t+n}, μ'(s_{t+n})), cut at the first
termination or episode end. The training loop flags the last stored transition of an episode that
ends without termination (time-out, simulation error) as a time-out, so a sequence never runs into
the next episode; for one-step targets that flag changes nothing (done is 0 there anyway).
"""

from __future__ import annotations

from stable_baselines3.common.buffers import NStepReplayBuffer

from vcskill.agents.replay import MixedReplayBuffer


class NStepMixedReplayBuffer(MixedReplayBuffer):
    """:class:`MixedReplayBuffer` whose real minibatches carry n-step returns (and their discounts)."""

    def __init__(self, *args, n_steps: int = 3, gamma: float = 0.99, **kwargs):
        super().__init__(*args, **kwargs)
        if self.synthetic_ratio > 0:
            raise ValueError("n-step returns are not combined with ImR's synthetic transitions")
        self.n_steps = int(n_steps)
        self.gamma = float(gamma)

    _get_samples = NStepReplayBuffer._get_samples
