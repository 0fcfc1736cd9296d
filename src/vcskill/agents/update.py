"""Our DDPG/TD3 gradient update: SB3's ``TD3.train`` written out once, the actor loss a function.

:class:`OwnUpdate` replaces SB3's ``train`` of :class:`~stable_baselines3.TD3` (and of DDPG, which
SB3 builds as TD3 with one critic, no target smoothing and no policy delay). Per gradient step, as
SB3 2.x does it:

1. a minibatch from the replay buffer (numpy's global RNG, as SB3's ``sample``);
2. the critic target y = r + (1 − d) γ min_i Q'_i(s', clip(μ'(s') + clip(ε, ±c), ±1)),
   ε ~ N(0, σ²) from torch's RNG (drawn also when σ = 0, as SB3 does);
3. critic loss Σ_i mse(Q_i(s, a), y), one Adam step on the critic;
4. every ``policy_delay`` steps: the actor loss — :func:`sb3_actor_loss` (−mean Q₁(s, μ(s))) or
   whatever :meth:`OwnUpdate.actor_loss` returns (the cloning term of ``vcskill.agents.cloning``)
   — one Adam step on the actor, then the Polyak averages of both targets.

The results are bitwise those of SB3's ``train`` (``tests/test_update.py`` checks it against
SB3's own with ``bc_weight`` = 0): the same RNG draws, the same float32 operations in the same
order, Adam's single-tensor arithmetic. What is saved is overhead and work whose result is
dropped: the networks run as ``F.linear``/activation calls on their own parameters
(:class:`Networks`) instead of through ``nn.Module`` calls and SB3's feature extraction (a no-op
for flat Box observations); the Adam step and the Polyak average use ``torch._foreach_*`` over the
parameter lists (on CPU these loop over the same per-tensor kernels); the actor's backward pass
stops at the actor (SB3's also fills the critic's gradients, which the next ``zero_grad`` drops);
one critic skips the ``min`` over critics; the symmetric target actor makes its two passes as one;
the replay minibatch is indexed without SB3's copies (:class:`~vcskill.agents.replay.MixedReplayBuffer`).
Not bitwise, so not done: one pass for the symmetric actor's two (and the cloning rows) with grad,
where the weight gradient is then one sum over all rows instead of a sum of per-pass sums.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.torch_layers import FlattenExtractor
from stable_baselines3.common.utils import polyak_update
from stable_baselines3.td3.policies import Actor
from torch import nn
from torch.nn import functional as F
from torch.optim import optimizer as optimizer_module

from vcskill.agents.symmetry import ACT_SIGN, OBS_SIGN, SymmetricActor

ActorLoss = Callable[["Networks", th.Tensor], tuple[th.Tensor, dict[str, th.Tensor]]]
"""(networks, replay observations) -> (actor loss, extra scalars to log)."""


def sb3_actor_loss(nets: Networks, obs: th.Tensor) -> tuple[th.Tensor, dict[str, th.Tensor]]:
    """SB3's DDPG/TD3 actor loss: −mean Q₁(s, μ(s))."""
    return -nets.q1(obs, nets.actor(obs)).mean(), {}


def _layers(sequential: nn.Sequential) -> list | None:
    """The modules of an MLP as (weight, bias) pairs and activation functions; None if not a plain MLP."""
    ops = []
    for module in sequential:
        if type(module) is nn.Linear:
            ops.append((module.weight, module.bias))
        elif type(module) is nn.ReLU and not module.inplace:
            ops.append(th.relu)
        elif type(module) is nn.Tanh:
            ops.append(th.tanh)
        else:
            return None
    return ops


def _run(ops: list, x: th.Tensor) -> th.Tensor:
    for op in ops:
        x = F.linear(x, op[0], op[1]) if type(op) is tuple else op(x)
    return x


def _flat(module) -> bool:
    """Whether SB3's feature extraction of ``module`` is the identity (a flat float32 Box observation)."""
    space = module.observation_space
    return (type(module.features_extractor) is FlattenExtractor and isinstance(space, spaces.Box)
            and len(space.shape) == 1 and space.dtype == np.float32)


def _actor_function(actor, no_grad: bool = False) -> Callable[[th.Tensor], th.Tensor]:
    """μ(s) of an SB3 TD3 ``Actor`` (or our :class:`SymmetricActor`), the same operations as its forward.

    ``no_grad`` (a target network): the symmetric actor's two passes, μ(s) and μ(M s), run as one
    pass over both batches — row for row the same floats (a matrix product's rows do not depend
    on the other rows), which is not so for the gradients of the weights, hence not with grad.
    """
    ops = _layers(actor.mu) if _flat(actor) else None
    if ops is None or type(actor) not in (Actor, SymmetricActor):
        return actor
    if type(actor) is not SymmetricActor:
        return lambda obs: _run(ops, obs)
    obs_sign = th.as_tensor(OBS_SIGN[: actor.observation_space.shape[0]])
    act_sign = th.as_tensor(ACT_SIGN)
    if not no_grad:
        return lambda obs: 0.5 * (_run(ops, obs) + _run(ops, obs * obs_sign) * act_sign)

    def both(obs: th.Tensor) -> th.Tensor:
        direct, mirrored = _run(ops, th.cat([obs, obs * obs_sign])).split(len(obs))
        return 0.5 * (direct + mirrored * act_sign)

    return both


def _critic_function(critic) -> Callable[[th.Tensor, th.Tensor], tuple[th.Tensor, ...]]:
    """(Q_1(s, a), …) of an SB3 ``ContinuousCritic``, the same operations as its forward."""
    nets = [_layers(q_net) for q_net in critic.q_networks]
    if not _flat(critic) or any(ops is None for ops in nets):
        return critic

    def q_values(obs: th.Tensor, actions: th.Tensor) -> tuple[th.Tensor, ...]:
        x = th.cat([obs, actions], dim=1)
        return tuple(_run(ops, x) for ops in nets)

    return q_values


class Networks:
    """A TD3/DDPG policy's actor, critic and their targets as functions, and their parameter lists.

    The functions use the modules' own parameters (a ``load_state_dict`` copies into them, so they
    stay valid); a new policy object needs new Networks (:meth:`OwnUpdate.networks` rebuilds).
    """

    def __init__(self, policy):
        self.policy = policy
        self.actor = _actor_function(policy.actor)
        self.actor_target = _actor_function(policy.actor_target, no_grad=True)
        self.critic = _critic_function(policy.critic)
        self.critic_target = _critic_function(policy.critic_target)
        self.n_critics = len(policy.critic.q_networks)
        q1_ops = _layers(policy.critic.q_networks[0]) if _flat(policy.critic) else None
        self.q1 = (policy.critic.q1_forward if q1_ops is None
                   else lambda obs, actions: _run(q1_ops, th.cat([obs, actions], dim=1)))
        self.actor_params = list(policy.actor.parameters())
        self.critic_params = list(policy.critic.parameters())
        self.actor_target_params = list(policy.actor_target.parameters())
        self.critic_target_params = list(policy.critic_target.parameters())


def adam_step(optimizer: th.optim.Optimizer) -> None:
    """``optimizer.step()`` for a plain Adam with one parameter group, its single-tensor arithmetic
    in ``torch._foreach_*`` form; any other optimizer or setting (or a first step) goes to ``step()``."""
    if type(optimizer) is not th.optim.Adam or len(optimizer.param_groups) != 1 or _hooked(optimizer):
        return optimizer.step()
    group = optimizer.param_groups[0]
    params = group["params"]
    if (group["amsgrad"] or group["maximize"] or group["weight_decay"] or group["capturable"]
            or group["differentiable"] or group["fused"] or not isinstance(group["lr"], float)):
        return optimizer.step()
    states = [optimizer.state.get(p) for p in params]
    if any(not state or p.grad is None or p.grad.is_sparse for p, state in zip(params, states, strict=True)):
        return optimizer.step()  # Adam initializes its state on the first step
    grads = [p.grad for p in params]
    exp_avgs = [state["exp_avg"] for state in states]
    exp_avg_sqs = [state["exp_avg_sq"] for state in states]
    steps = [state["step"] for state in states]
    (beta1, beta2), lr, eps = group["betas"], group["lr"], group["eps"]
    with th.no_grad():
        th._foreach_add_(steps, 1)
        th._foreach_lerp_(exp_avgs, grads, 1 - beta1)
        th._foreach_mul_(exp_avg_sqs, beta2)
        th._foreach_addcmul_(exp_avg_sqs, grads, grads, 1 - beta2)
        counts = [step.item() for step in steps]
        denom = th._foreach_sqrt(exp_avg_sqs)
        th._foreach_div_(denom, [(1 - beta2 ** n) ** 0.5 for n in counts])
        th._foreach_add_(denom, eps)
        th._foreach_addcdiv_(params, exp_avgs, denom, [-(lr / (1 - beta1 ** n)) for n in counts])
    return None


def _hooked(optimizer) -> bool:
    """Whether step hooks are registered (``step()`` runs them; we would not)."""
    hooks = [getattr(optimizer, "_optimizer_step_pre_hooks", None),
             getattr(optimizer, "_optimizer_step_post_hooks", None),
             getattr(optimizer_module, "_global_optimizer_pre_hooks", None),
             getattr(optimizer_module, "_global_optimizer_post_hooks", None)]
    return any(hook is None or len(hook) > 0 for hook in hooks)  # unknown (another torch): assume hooks


def polyak(params: list[th.Tensor], targets: list[th.Tensor], tau: float) -> None:
    """SB3's ``polyak_update``: target ← (1 − τ) target + τ param, as one foreach call each."""
    with th.no_grad():
        th._foreach_mul_(targets, 1 - tau)
        th._foreach_add_(targets, params, alpha=tau)


class OwnUpdate:
    """Mixin for SB3's TD3/DDPG: ``train`` is the update of this module; ``actor_loss`` its actor loss."""

    _networks: Networks | None = None

    def _excluded_save_params(self) -> list[str]:
        return super()._excluded_save_params() + ["_networks"]

    def networks(self) -> Networks:
        """The policy's :class:`Networks` (rebuilt when the policy object changes, e.g. on load)."""
        if self._networks is None or self._networks.policy is not self.policy:
            self._networks = Networks(self.policy)
        return self._networks

    def actor_loss(self, nets: Networks, obs: th.Tensor) -> tuple[th.Tensor, dict[str, th.Tensor]]:
        """The actor loss on the replay observations ``obs`` (an :data:`ActorLoss`); SB3's here."""
        return sb3_actor_loss(nets, obs)

    def train(self, gradient_steps: int, batch_size: int = 100) -> None:
        nets = self.networks()
        if not (self.policy.training and self.actor.training and self.critic.training):
            self.policy.set_training_mode(True)
        self._update_learning_rate([self.actor.optimizer, self.critic.optimizer])
        critic_losses, actor_losses, extras = [], [], {}
        for _ in range(gradient_steps):
            self._n_updates += 1
            batch = self.replay_buffer.sample(batch_size, env=self._vec_normalize_env)
            critic_losses.append(self._critic_step(nets, batch))
            if self._n_updates % self.policy_delay == 0:
                loss, extra = self.actor_loss(nets, batch.observations)
                actor_losses.append(loss.item())
                for key, value in extra.items():
                    extras.setdefault(key, []).append(value.item())
                for param in nets.actor_params:
                    param.grad = None
                loss.backward(inputs=nets.actor_params)  # SB3 also fills the critic's grads, then drops them
                adam_step(self.actor.optimizer)
                self._update_targets(nets)
        self.logger.record("train/n_updates", self._n_updates, exclude="tensorboard")
        if actor_losses:
            self.logger.record("train/actor_loss", _mean(actor_losses))
        for key, values in extras.items():
            self.logger.record(f"train/{key}", _mean(values))
        self.logger.record("train/critic_loss", _mean(critic_losses))

    def _critic_step(self, nets: Networks, batch) -> float:
        """One Adam step on the critic loss Σ_i mse(Q_i(s, a), y); returns the loss."""
        with th.no_grad():
            noise = th.empty_like(batch.actions).normal_(0, self.target_policy_noise)  # SB3: clone().normal_
            noise = noise.clamp(-self.target_noise_clip, self.target_noise_clip)
            next_actions = (nets.actor_target(batch.next_observations) + noise).clamp(-1, 1)
            next_q = nets.critic_target(batch.next_observations, next_actions)
            next_q = next_q[0] if nets.n_critics == 1 else th.min(th.cat(next_q, dim=1), dim=1, keepdim=True)[0]
            target_q = batch.rewards + (1 - batch.dones) * self.gamma * next_q
        current_q = nets.critic(batch.observations, batch.actions)
        loss = F.mse_loss(current_q[0], target_q)
        for q in current_q[1:]:
            loss = loss + F.mse_loss(q, target_q)
        for param in nets.critic_params:
            param.grad = None
        loss.backward()
        adam_step(self.critic.optimizer)
        return loss.item()

    def _update_targets(self, nets: Networks) -> None:
        polyak(nets.critic_params, nets.critic_target_params, self.tau)
        polyak(nets.actor_params, nets.actor_target_params, self.tau)
        if self.critic_batch_norm_stats or self.actor_batch_norm_stats:  # copied, as SB3 does (GH #996)
            polyak_update(self.critic_batch_norm_stats, self.critic_batch_norm_stats_target, 1.0)
            polyak_update(self.actor_batch_norm_stats, self.actor_batch_norm_stats_target, 1.0)


def _mean(values: list[float]) -> float:
    return values[0] if len(values) == 1 else sum(values) / len(values)
