"""Symmetry of the peg-in-hole task and a symmetric (equivariant) actor: the planar mirror and, for the
spatial task, the square's group D4.

The task is symmetric under the reflection x → −x (lateral position) with w → −w (tilt): a
mirrored start (−angle, −offset) driven by mirrored actions gives the mirrored trajectory
(checked by :func:`mirror_error`). On the 13-vector of eq. (8) — e, f, Δf, Δx, each (x, y, w),
and ξ — the x and w entries of every block flip sign, and so do the appended entries (the measured
tilt w and the measured lateral position x, TaskConfig.extra_obs); on the action [Δx_d, Δy_d, Δw_d,
k_x, k_y, k_w] Δx_d and Δw_d flip. Normalization is a per-entry positive scale, so the same signs
apply to normalized vectors.

:class:`SymmetricActor` is SB3's TD3/DDPG ``Actor`` whose output is the mean of μ(s) and the
mirror of μ(mirror(s)): exactly equivariant, π(M s) = M π(s), for any weights.

**The spatial task (issue 21).** The 3D cells (sim/model3d.py: y vertical, x and z lateral) are invariant
under the 8 elements of D4 acting on the lateral plane (x, z) — the square hole's symmetry group, and a
subgroup of the round hole's (its ring of 32 walls has a wall's middle facing +x, so D32 ⊃ D4; the round
peg is axisymmetric). Each element is a signed 2 × 2 permutation Q of (x, z), embedded as G = diag-free
3 × 3 signed permutation with y fixed. It acts on the state (8) block by block (e, f, Δf, Δx): the
translational part (x, y, z) by G, the rotational part (r_x, r_y, r_z) as a pseudovector, det(G) G; ξ is
invariant; on the action [Δx_d, k], Δx_d like the pose and k by the permutation |G| (a stiffness has no
sign). The measured tilt (``TaskConfig.observe_tilt``: θ_x, θ_z after the 25, ``sim.robot3d.tilt_vector``) is
a horizontal rotation vector, mapped by det(G) G like the (r_x, r_z) part of every rotational block — and
exactly so on the simulator, for all 8 elements. :func:`symmetry_group` returns the elements as
index-and-sign maps on the vectors.

*What is exact.* The group acts exactly on the observation and action vectors as defined, and
:class:`GroupSymmetricActor` (the mean of g⁻¹ μ(g s) over the group) is exactly equivariant on them,
π(g s) = g π(s), for any weights (tests/test_symmetry3d.py). The simulator respects the action exactly
for the four elements that keep the axes (the mirrors x → −x, z → −z and the half turn): they map the
intrinsic X-Y-Z hinge angles to hinge angles, R_x(a)R_y(b)R_z(c) → R_x(±a)R_y(−b)R_z(∓c) (docs/cells3d.md).
The four that swap x and z (the quarter turns and the diagonal mirrors) swap the order of the x and z
hinges, so on the hinge angles (and the hinge torques) they hold to first order in the angles; we keep
them in the actor's group because the quarter turns are symmetries of the physical cell, and the
deviation is second order (measured in docs/cells3d.md, "Symmetry").
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch as th
from stable_baselines3.td3.policies import Actor, TD3Policy

from vcskill.task import D4_MATRICES, EXTRA_OBS, OBS_DIM, TaskConfig, extra_obs_slice

OBS_FLIP = (0, 2, 3, 5, 6, 8, 9, 11)
"""Observation entries that change sign under the mirror (x and w of e, f, Δf, Δx)."""
ACT_FLIP = (0, 2)
"""Action entries that change sign under the mirror (Δx_d, Δw_d)."""

OBS_SIGN = np.ones(OBS_DIM + len(EXTRA_OBS), dtype=np.float32)
OBS_SIGN[list(OBS_FLIP)] = -1.0
# the appended entries, whichever of them are present: the measured tilt w (observe_tilt) and the
# measured lateral tip position x (observe_position) both flip — so the sign of entry 13, 14 is −1
# for any subset of EXTRA_OBS
OBS_SIGN[OBS_DIM:] = -1.0
ACT_SIGN = np.ones(6, dtype=np.float32)
ACT_SIGN[list(ACT_FLIP)] = -1.0


def mirror_obs(obs):
    """Mirrored observation(s) (..., 13), or (..., 14/15) with the appended tilt/position; numpy or torch."""
    sign = OBS_SIGN[: obs.shape[-1]]
    if isinstance(obs, th.Tensor):
        return obs * th.as_tensor(sign, dtype=obs.dtype, device=obs.device)
    return np.asarray(obs) * sign


def mirror_action(action):
    """Mirrored (normalized or physical) action(s) (..., 6); numpy or torch."""
    if isinstance(action, th.Tensor):
        return action * th.as_tensor(ACT_SIGN, dtype=action.dtype, device=action.device)
    return np.asarray(action) * ACT_SIGN


class SymmetricActor(Actor):
    """TD3/DDPG actor made mirror-equivariant: ½ (μ(s) + M_a μ(M_s s))."""

    def forward(self, obs: th.Tensor) -> th.Tensor:
        direct = super().forward(obs)
        mirrored = super().forward(mirror_obs(obs))
        return 0.5 * (direct + mirror_action(mirrored))


@dataclass(frozen=True)
class GroupElement:
    """One symmetry g as index-and-sign maps: (g v)[i] = sign[i] · v[index[i]] on the observation and on the
    action; ``inv_*`` the maps of g⁻¹ on the action."""

    name: str
    obs_index: np.ndarray
    obs_sign: np.ndarray
    act_index: np.ndarray
    act_sign: np.ndarray
    inv_act_index: np.ndarray
    inv_act_sign: np.ndarray

    @staticmethod
    def _apply(v, index, sign):
        if isinstance(v, th.Tensor):
            return v[..., th.as_tensor(index)] * th.as_tensor(sign, dtype=v.dtype, device=v.device)
        return np.asarray(v)[..., index] * sign

    def obs(self, v):
        """g s for observation(s) (..., 4n + 1); numpy or torch."""
        return self._apply(v, self.obs_index, self.obs_sign)

    def action(self, v):
        """g a for action(s) (..., 2n); numpy or torch."""
        return self._apply(v, self.act_index, self.act_sign)

    def inverse_action(self, v):
        """g⁻¹ a for action(s) (..., 2n); numpy or torch."""
        return self._apply(v, self.inv_act_index, self.inv_act_sign)


def _signed_permutation(M: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(index, sign) with (M v)[i] = sign[i] v[index[i]] for a signed permutation matrix M."""
    index = np.abs(M).argmax(axis=1)
    return index, M[np.arange(len(M)), index].astype(np.float32)


def _element(name: str, Q: np.ndarray, task: TaskConfig) -> GroupElement:
    """The D4 element of the signed 2 × 2 permutation ``Q`` of (x, z) on the spatial task's observation (the
    state (25) and, with observe_tilt, the measured tilt) and action (12)."""
    G = np.eye(3)
    G[np.ix_([0, 2], [0, 2])] = Q
    det = round(np.linalg.det(G))
    pose = np.zeros((6, 6))
    pose[:3, :3], pose[3:, 3:] = G, det * G  # a position, and a rotation vector (pseudovector)
    obs = np.zeros((task.obs_dim, task.obs_dim))
    for block in range(4):  # e, f, Δf, Δx: the pose's map (forces as positions, moments as rotations)
        obs[6 * block: 6 * block + 6, 6 * block: 6 * block + 6] = pose
    obs[24, 24] = 1.0  # ξ
    if task.observe_tilt:  # (θ_x, θ_z): a horizontal pseudovector, mapped as the (r_x, r_z) of each block
        tilt, dofs = extra_obs_slice(task, "tilt"), task.tilt_dofs
        obs[tilt, tilt] = pose[np.ix_(dofs, dofs)]
    act = np.zeros((12, 12))
    act[:6, :6], act[6:, 6:] = pose, np.abs(pose)  # Δx_d like the pose; k permuted, never signed
    obs_index, obs_sign = _signed_permutation(obs)
    act_index, act_sign = _signed_permutation(act)
    inv_index, inv_sign = _signed_permutation(act.T)  # a signed permutation's inverse is its transpose
    return GroupElement(name, obs_index, obs_sign, act_index, act_sign, inv_index, inv_sign)


EXACT_ELEMENTS = ("identity", "half turn", "mirror x", "mirror z")
"""The elements the simulator respects exactly (they keep the hinge axes; the module docstring)."""


def symmetry_group(task: TaskConfig) -> list[GroupElement]:
    """The task's symmetry group, identity first: planar, the identity and the mirror x → −x, w → −w (on the
    13-vector and its appended entries); spatial, the 8 elements of D4 on the task's observation (the
    module docstring)."""
    if task.dofs == "planar":
        dim = task.obs_dim
        ident_obs, ident_act = np.arange(dim), np.arange(6)
        ones = np.ones(dim, dtype=np.float32)
        act_ones = np.ones(6, dtype=np.float32)
        return [GroupElement("identity", ident_obs, ones, ident_act, act_ones, ident_act, act_ones),
                GroupElement("mirror x", ident_obs, OBS_SIGN[:dim].copy(), ident_act, ACT_SIGN, ident_act, ACT_SIGN)]
    if task.observe_position:
        raise ValueError("the spatial task has no lateral-position entry (TaskConfig.observe_position is planar)")
    return [_element(name, np.array(Q, dtype=float), task) for name, Q in D4_MATRICES.items()]


class GroupSymmetricActor(Actor):
    """TD3/DDPG actor made equivariant under a finite group G (identity first): (1/|G|) Σ_g g⁻¹ μ(g s).
    ``group``: the elements (:func:`symmetry_group`); π(h s) = h π(s) for every h in G and any weights."""

    def __init__(self, *args, group: list[GroupElement], **kwargs):
        super().__init__(*args, **kwargs)
        self.group = group

    def forward(self, obs: th.Tensor) -> th.Tensor:
        out = super().forward(obs)
        for g in self.group[1:]:
            out = out + g.inverse_action(super().forward(g.obs(obs)))
        return out * (1.0 / len(self.group))


class SymmetricTD3Policy(TD3Policy):
    """SB3's TD3Policy (also DDPG's) with :class:`SymmetricActor` as actor and actor target; with
    ``dofs="spatial"`` (a policy kwarg, saved with the policy) :class:`GroupSymmetricActor` on D4, on the
    observation with the measured tilt when ``observe_tilt`` (a policy kwarg too: the group must know the
    observation's layout)."""

    def __init__(self, *args, dofs: str = "planar", observe_tilt: bool = False, **kwargs):
        self.dofs = dofs
        self.observe_tilt = observe_tilt
        super().__init__(*args, **kwargs)

    def _get_constructor_parameters(self) -> dict:
        # saved only off the planar default, so a planar policy loads where the kwargs are unknown
        extra = {"dofs": self.dofs} if self.dofs != "planar" else {}
        if self.dofs != "planar" and self.observe_tilt:
            extra["observe_tilt"] = True
        return super()._get_constructor_parameters() | extra

    def make_actor(self, features_extractor=None) -> Actor:
        actor_kwargs = self._update_features_extractor(self.actor_kwargs, features_extractor)
        if self.dofs == "planar":
            return SymmetricActor(**actor_kwargs).to(self.device)
        group = symmetry_group(TaskConfig(dofs=self.dofs, observe_tilt=self.observe_tilt))
        return GroupSymmetricActor(**actor_kwargs, group=group).to(self.device)


def symmetry_error(task: TaskConfig, element: GroupElement, start: dict, steps: int = 25, seed: int = 0) -> float:
    """Max |g obs − obs_g| over a random-action rollout from the spatial ``start`` (reset options) and the
    rollout from g·start driven by g·actions (0 if g is an exact symmetry of the env); inf if they end apart."""
    from vcskill.env import PegInHoleEnv
    from vcskill.rollout import transform_start

    rng = np.random.default_rng(seed)
    a_env, b_env = PegInHoleEnv(task), PegInHoleEnv(task)
    a, _ = a_env.reset(seed=seed, options=start)
    b, _ = b_env.reset(seed=seed, options=transform_start(start, element.name))
    worst = float(np.max(np.abs(element.obs(a) - b)))
    for _ in range(steps):
        action = rng.uniform(-1, 1, task.act_dim).astype(np.float32)
        a, ra, ta, tra, _ = a_env.step(action)
        b, rb, tb, trb, _ = b_env.step(element.action(action).astype(np.float32))
        worst = max(worst, float(np.max(np.abs(element.obs(a) - b))), abs(ra - rb))
        if ta or tb or tra or trb:
            if (ta, tra) != (tb, trb):
                return float("inf")
            break
    return worst


def mirror_error(task=None, angle_deg: float = 2.0, offset_mm: float = 0.3, steps: int = 25,
                 seed: int = 0) -> float:
    """Max |mirror(obs) − obs_mirrored| over a random-action rollout and its mirror (0 if exact)."""
    from vcskill.env import PegInHoleEnv
    from vcskill.task import TaskConfig

    task = task or TaskConfig()
    rng = np.random.default_rng(seed)
    a_env, b_env = PegInHoleEnv(task), PegInHoleEnv(task)
    a, _ = a_env.reset(seed=seed, options={"angle_deg": angle_deg, "offset_mm": offset_mm})
    b, _ = b_env.reset(seed=seed, options={"angle_deg": -angle_deg, "offset_mm": -offset_mm})
    worst = float(np.max(np.abs(mirror_obs(a) - b)))
    for _ in range(steps):
        action = rng.uniform(-1, 1, 6).astype(np.float32)
        a, ra, ta, tra, _ = a_env.step(action)
        b, rb, tb, trb, _ = b_env.step(mirror_action(action).astype(np.float32))
        worst = max(worst, float(np.max(np.abs(mirror_obs(a) - b))), abs(ra - rb))
        if ta or tb or tra or trb:
            if (ta, tra) != (tb, trb):
                return float("inf")
            break
    return worst
