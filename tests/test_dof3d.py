"""Issue 21: the DOF-generic core on the spatial task (x, y, z, r_x, r_y, r_z), the 3D envs and their symmetry.

Oracles: the limits of eq. (3, 4) per DOF kind, LPPR's reduction (5, 7) against a rigid contact, the
prior's exact Jacobian (13–16) against finite differences, the Kalman gain (18) at P = R, the group axioms
of D4 and the exact equivariance of the group-averaged actor, the mirror symmetries of the 3D cells.
"""

import math

import gymnasium as gym
import numpy as np
import pytest
import torch as th

import vcskill  # noqa: F401  (registers the envs)
from vcskill.agents.symmetry import (
    D4_MATRICES,
    EXACT_ELEMENTS,
    GroupSymmetricActor,
    symmetry_error,
    symmetry_group,
)
from vcskill.env import PegInHoleEnv
from vcskill.models import KalmanLocalModel, SpringPrior
from vcskill.reward import is_overload
from vcskill.rollout import Start, direction_starts, transform_start
from vcskill.safety import lppr
from vcskill.sim.robot3d import angles_from_matrix, rotation_matrix
from vcskill.task import ConfigError, TaskConfig, extra_obs_slice

SQUARE = TaskConfig(dofs="spatial", shape="square")
ROUND = TaskConfig(dofs="spatial", shape="round")


def test_the_task_sizes_every_array_by_its_dofs_with_the_limits_of_eq_3_and_4():
    planar = TaskConfig()
    assert (planar.n_dof, planar.state_dim, planar.act_dim, planar.obs_dim) == (3, 13, 6, 13)
    assert (SQUARE.n_dof, SQUARE.state_dim, SQUARE.act_dim, SQUARE.obs_dim) == (6, 25, 12, 25)
    # translations take the planar x/y limits, rotations the w limits (eq. 3, 4)
    np.testing.assert_array_equal(SQUARE.force_limit, [40, 40, 40, 5, 5, 5])
    np.testing.assert_array_equal(SQUARE.stiffness_limit, [4000, 4000, 4000, 200, 200, 200])
    np.testing.assert_allclose(SQUARE.step_limit, [1e-3] * 3 + [math.radians(2)] * 3)
    assert SQUARE.obs_slices["xi"] == slice(24, 25) and SQUARE.dy_index == 19 and planar.dy_index == 10
    np.testing.assert_array_equal(SQUARE.per_dof([1.0, 2.0, 3.0]), [1, 2, 1, 3, 3, 3])
    np.testing.assert_array_equal(planar.per_dof([1.0, 2.0, 3.0]), [1, 2, 3])
    with pytest.raises(ConfigError, match="shape"):
        TaskConfig(shape="round")
    tilted = TaskConfig(dofs="spatial", observe_tilt=True)  # the tilt about x and about z after the 25
    assert tilted.obs_dim == 27 and extra_obs_slice(tilted, "tilt") == slice(25, 27)
    assert extra_obs_slice(TaskConfig(observe_tilt=True), "tilt") == slice(13, 14)
    with pytest.raises(ConfigError, match="observe_position"):
        TaskConfig(dofs="spatial", observe_position=True)
    with pytest.raises(ConfigError, match="dofs"):
        TaskConfig(dofs="3d")


@pytest.mark.parametrize("env_id", ["vcskill/PegInHole3D-v0", "vcskill/RoundPegInHole3D-v0"])
@pytest.mark.parametrize("normalized", [True, False])
@pytest.mark.filterwarnings("ignore:.*symmetric and normalized space:UserWarning")
def test_3d_envs_pass_gymnasiums_and_sb3s_checkers(env_id, normalized):
    from gymnasium.utils.env_checker import check_env
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    env = gym.make(env_id, normalized=normalized)
    assert env.observation_space.shape == (25,) and env.action_space.shape == (12,)
    check_env(env.unwrapped, skip_render_check=True)
    sb3_check_env(env.unwrapped, warn=False)


def test_lppr_brings_a_six_dof_overload_inside_its_limits():
    """The peg at the bottom of the square hole is blocked in all six DOFs (floor, walls 20 µm away); a
    reference beyond every limit overloads every DOF, and one LPPR step (eq. 5, 7) with the same stiffness
    brings every DOF inside its limit: against a rigid contact f' = ε f = (f^Lmt)²/f."""
    env = PegInHoleEnv(SQUARE, normalized=False)
    env.reset(seed=0, options={"angle_deg": 0.0, "offset_mm": 0.0, "offset_z_mm": 0.0, "yaw_deg": 0.0,
                               "direction_deg": 0.0})
    robot = env.robot
    t = SQUARE
    robot.place(robot.pose_for_tip([0.0, -t.hole_depth + 1e-6, 0.0], [0.0, 0.0, 0.0]), t.stiffness_limit)
    overshoot = np.array([12e-3, -12e-3, -12e-3, *np.radians([1.8, 1.8, -1.8])])  # 48 N, 6.3 N·m
    result = robot.step(robot.pose + overshoot, t.stiffness_limit)
    assert is_overload(result.wrench, t).all(), result.wrench
    reference, epsilon, active = lppr(robot.reference, robot.pose, result.wrench, t.force_limit)
    assert active and np.all(epsilon < 1)
    after = robot.step(reference, t.stiffness_limit)
    assert not is_overload(after.wrench, t).any(), after.wrench
    np.testing.assert_allclose(np.abs(after.wrench), t.force_limit**2 / np.abs(result.wrench), rtol=0.05)


@pytest.mark.parametrize("task", [SQUARE, TaskConfig()], ids=["spatial", "planar"])
def test_prior_jacobian_matches_finite_differences(task):
    rng = np.random.default_rng(0)
    prior = SpringPrior(task, eta=(0.9, 0.5, 0.7))
    s, a = rng.normal(size=task.state_dim), rng.uniform(-1, 1, task.act_dim)
    A, B, c = prior.linearize(s, a)
    h = 1e-6
    fd_A = np.stack([(prior.mean(s + h * e, a) - prior.mean(s - h * e, a)) / (2 * h) for e in np.eye(len(s))], 1)
    fd_B = np.stack([(prior.mean(s, a + h * e) - prior.mean(s, a - h * e)) / (2 * h) for e in np.eye(len(a))], 1)
    np.testing.assert_allclose(A, fd_A, atol=1e-6)
    np.testing.assert_allclose(B, fd_B, atol=1e-6)
    np.testing.assert_allclose(A @ s + B @ a + c, prior.mean(s, a), atol=1e-12)
    assert A.shape == (task.state_dim, task.state_dim) and B.shape == (task.state_dim, task.act_dim)


def test_klmf_gain_at_equal_covariances_is_one_half_in_six_dof():
    """Eq. (18) with P = R: K = P (2P)⁻¹ = I/2, so the posterior (17) is the midpoint of prior and fit."""
    rng = np.random.default_rng(1)
    P = np.diag(rng.uniform(0.01, 0.1, 25))
    model = KalmanLocalModel(SQUARE, P_fixed=P, R_fixed=P)
    for _ in range(5):
        model.update(rng.normal(size=25) * 0.1, rng.uniform(-1, 1, 12), rng.normal(size=25) * 0.1)
    s, a = rng.normal(size=25) * 0.1, rng.uniform(-1, 1, 12)
    mean, _ = model.predict(s, a)
    np.testing.assert_allclose(model.gain, 0.5 * np.eye(25), atol=1e-12)
    z = model.linear.mean_x(np.concatenate([s, a]))
    np.testing.assert_allclose(mean, 0.5 * (model.prior.mean(s, a) + z), atol=1e-12)


@pytest.mark.parametrize("task", [SQUARE, ROUND], ids=["square", "round"])
def test_the_guide_sized_by_the_task_acts_inside_the_box(task):
    from vcskill.agents.mge import MPCGuide

    env = PegInHoleEnv(task)
    guide = MPCGuide(task)
    obs, _ = env.reset(seed=3)
    guide.reset()
    low = guide.mpc.lower
    for _ in range(8):
        action = guide.act(obs)
        assert action.shape == (12,) and np.all(action >= low - 1e-12) and np.all(action <= 1.0)
        next_obs, _, terminated, truncated, _ = env.step(action.astype(np.float32))
        guide.observe(obs, action, next_obs)
        obs = next_obs
        if terminated or truncated:
            break
    assert guide.model.linear.n_samples > 0


def test_d4_is_a_group_of_signed_permutations_acting_on_the_vectors():
    group = symmetry_group(SQUARE)
    assert [g.name for g in group] == list(D4_MATRICES) and len(group) == 8
    rng = np.random.default_rng(2)
    s, a = rng.normal(size=(3, 25)), rng.normal(size=(3, 12))
    images = {tuple(np.round(g.obs(s[0]), 12)) for g in group}
    assert len(images) == 8  # faithful
    for g in group:
        np.testing.assert_array_equal(g.inverse_action(g.action(a)), a)
        np.testing.assert_array_equal(np.abs(g.obs(s)).sum(), np.abs(s).sum())  # a signed permutation
        assert g.obs(s)[..., 24].tolist() == s[..., 24].tolist()  # ξ is invariant
        assert np.all(g.action(np.abs(a))[..., 6:] >= 0)  # a stiffness keeps its sign
        for h in group:  # closure: g h is in the group
            gh = g.obs(h.obs(s[0]))
            assert any(np.array_equal(gh, k.obs(s[0])) for k in group)
    quarter = group[1]
    # the quarter turn maps x → z: a force along +x becomes one along +z, a moment about x one about z
    e_fx, e_mx = np.zeros(25), np.zeros(25)
    e_fx[6], e_mx[9] = 1.0, 1.0
    assert np.flatnonzero(quarter.obs(e_fx)).tolist() == [8] and np.flatnonzero(quarter.obs(e_mx)).tolist() == [11]


@pytest.mark.parametrize("observe_tilt", [False, True], ids=["state", "with-tilt"])
def test_the_group_symmetric_actor_is_exactly_equivariant(observe_tilt):
    """π(g s) = g π(s) for all 8 elements and random weights, on the state (25) and with the measured tilt
    (27): the tilt entries must be mapped as the actor's group maps them, or the average breaks it."""
    from vcskill.agents import TrainConfig
    from vcskill.agents.algorithms import make_algorithm

    task = SQUARE.replace(observe_tilt=observe_tilt)
    env = PegInHoleEnv(task)
    model = make_algorithm(TrainConfig(seed=3, task=task), env.observation_space, env.action_space)
    assert isinstance(model.actor, GroupSymmetricActor) and isinstance(model.actor_target, GroupSymmetricActor)
    obs = th.as_tensor(np.random.default_rng(0).normal(size=(64, task.obs_dim)).astype(np.float32))
    with th.no_grad():
        direct = model.actor(obs)
        for g in model.actor.group:
            np.testing.assert_allclose(model.actor(g.obs(obs)).numpy(), g.action(direct).numpy(), atol=1e-6)
        if observe_tilt:  # the tilt changes the action: the actor reads it (the group is not just padded)
            moved = obs.clone()
            moved[:, 25:] += 0.5
            assert not np.allclose(model.actor(moved).numpy(), direct.numpy(), atol=1e-4)


TILTED = SQUARE.replace(observe_tilt=True)
"""The square cell with the measured tilt (θ_x, θ_z) appended: the full-range preset's input."""


@pytest.mark.parametrize("theta, phi", [(5.0, 0.0), (5.0, 30.0), (-5.0, 120.0), (8.0, 250.0)])
def test_the_tilt_entries_are_the_true_tilt_of_a_spatial_start(theta, phi):
    """A start tilted by θ about e × ŷ (e at φ from +x toward +z) turns the peg's axis to
    (−sin θ cos φ, cos θ, −sin θ sin φ), whatever its yaw: the two tilt entries are the rotation vector
    θ (−sin φ, cos φ) over the workspace angle to 1e-9, their norm is |θ|, and the 25 entries of (8) before
    them are those of the task without the option, bit for bit."""
    start = {"angle_deg": theta, "direction_deg": phi, "offset_mm": 0.3, "offset_z_mm": -0.2, "yaw_deg": 0.4}
    env = PegInHoleEnv(TILTED, dtype=np.float64)
    obs, _ = env.reset(seed=0, options=start)
    plain, _ = PegInHoleEnv(SQUARE, dtype=np.float64).reset(seed=0, options=start)
    t, p = math.radians(theta), math.radians(phi)
    np.testing.assert_allclose(env.robot.axis, [-math.sin(t) * math.cos(p), math.cos(t), -math.sin(t) * math.sin(p)],
                               rtol=0, atol=1e-12)  # MuJoCo's kinematics: the start is the one described
    expected = t * np.array([-math.sin(p), math.cos(p)])
    np.testing.assert_allclose(obs[25:] * TILTED.tilt_scale, expected, rtol=0, atol=1e-9)
    np.testing.assert_array_equal(obs[:25], plain)
    raw, _ = PegInHoleEnv(TILTED, normalized=False, dtype=np.float64).reset(seed=0, options=start)
    np.testing.assert_allclose(raw[25:], expected, rtol=0, atol=1e-9)  # unnormalized: radians
    assert math.hypot(*raw[25:]) == pytest.approx(abs(t), abs=1e-12)


def test_d4_maps_the_tilt_entries_exactly_as_it_turns_the_peg():
    """For every element G (the quarter turns too) and any orientation R, the tilt of the turned peg G R Gᵀ is
    g's image of the tilt of R, to rounding: the entries are a horizontal pseudovector (det(G) G), mapped as
    the (r_x, r_z) part of every rotational block — where the hinge angles themselves follow the quarter
    turns only to first order (test_quarter_turns_map_the_hinge_angles_only_to_first_order)."""
    from vcskill.sim.robot3d import tilt_vector

    rng = np.random.default_rng(4)
    group = symmetry_group(TILTED)
    assert all(len(g.obs_index) == 27 for g in group)
    for g, Q in zip(group, D4_MATRICES.values(), strict=True):
        G = np.eye(3)
        G[np.ix_([0, 2], [0, 2])] = Q
        for _ in range(5):
            angles = rng.uniform(-0.25, 0.25, 3)
            obs = np.zeros(27)
            obs[25:] = tilt_vector(angles)
            turned = tilt_vector(angles_from_matrix(G @ rotation_matrix(angles) @ G.T))
            np.testing.assert_allclose(g.obs(obs)[25:], turned, rtol=0, atol=1e-12)
            rotations = np.zeros(27)  # the same signed permutation as the (r_x, r_z) of e's rotational block
            rotations[[3, 5]] = obs[25:]
            np.testing.assert_array_equal(g.obs(rotations)[[3, 5]], g.obs(obs)[25:])


@pytest.mark.parametrize("phi", [0.0, 45.0, 200.0])
def test_the_3d_upright_guide_alone_turns_a_6_degree_tilt_below_its_threshold_without_moving_sideways(phi):
    """The upright guide alone, in free space above the mouth, from θ = 6°: each tilt DOF's reference (r_x,
    r_z) turns by at most Δ^Lmt = 2° a step, so the tilt falls by at most 2√2° a step and needs
    ⌈(6 − 3)/(2√2)⌉ = 2 steps to get below above_deg = 3° — which it takes, in every direction. The reference
    never moves in x, z (nor in y: nothing presses) and the yaw r_y is left alone; the rotation is stiff
    (100 N·m/rad about every axis). Kept on, the guide settles upright (the loop's fixed point)."""
    from vcskill.agents.mge import UprightGuide, tilt_magnitude, upright_action

    env = PegInHoleEnv(TILTED, dtype=np.float64)
    obs, _ = env.reset(seed=0, options={"angle_deg": 6.0, "direction_deg": phi, "offset_mm": 0.3,
                                        "offset_z_mm": -0.2, "yaw_deg": 0.4})
    guide = UprightGuide(TILTED, above_deg=3.0)
    fixed = env.robot.reference[[0, 1, 2, 4]].copy()  # x_d, y_d, z_d and the yaw r_y,d
    step_limit = math.degrees(np.linalg.norm(TILTED.step_limit[TILTED.tilt_dofs]))
    expected = math.ceil((6.0 - 3.0) / step_limit)
    tilts = [math.degrees(tilt_magnitude(obs, TILTED))]
    while guide.handles(obs):
        obs, _, terminated, truncated, info = env.step(guide.act(obs))
        tilts.append(math.degrees(tilt_magnitude(obs, TILTED)))
        assert not (terminated or truncated) and len(tilts) <= 4
        np.testing.assert_array_equal(env.robot.reference[[0, 1, 2, 4]], fixed)
        np.testing.assert_allclose(info["stiffness"], TILTED.per_dof([1000.0, 2000.0, 100.0]), rtol=1e-6)
        assert np.abs(info["wrench"]).max() < 1e-3  # free space: the spring barely stretched
    assert tilts[0] == pytest.approx(6.0, abs=1e-9) and np.all(np.diff(tilts) < 0)
    assert len(tilts) - 1 == expected == 2 and tilts[-1] < 3.0 < tilts[-2]
    for _ in range(2):
        obs, *_ = env.step(upright_action(obs, TILTED))
    assert math.degrees(tilt_magnitude(obs, TILTED)) < 0.01
    deep = obs.copy()
    deep[TILTED.xi_index] = 7.0 / TILTED.hole_depth_mm  # ξ, the last entry of (8): 7 mm in
    deep[25:] = [0.0, math.radians(6.0) / TILTED.tilt_scale]
    assert guide.handles(deep) and not UprightGuide(TILTED, 3.0, until_depth_mm=6.0).handles(deep)


def test_the_full_range_preset_validates_and_trains_on_a_spatial_task(tmp_path):
    """The full-range preset on the square 3D cell: the measured tilt is the actor's 26th and 27th input, the
    upright guide acts before the MPC, and a 2-episode run trains; the upright guide labels each stored actor
    state tilted beyond 3° with its step (DAgger), and the delivered policy, its D4 group on 27 entries, loads
    and acts."""
    from vcskill.agents import TrainConfig, load_policy
    from vcskill.agents.cloning import SOURCES
    from vcskill.agents.mge import MPCGuide, UprightGuide, upright_action
    from vcskill.agents.training import Trainer

    config = TrainConfig.from_preset("full-range", {"method": "mge", "task": {"dofs": "spatial", "shape": "square"}})
    assert config.task.observe_tilt and config.task.obs_dim == 27 and config.task.train_angle_range_deg == 9.0
    assert TrainConfig.from_toml(config.to_toml()) == config
    # seed 12 (not an evaluation seed): the guided episode starts at −4.5°, the actor's at −4.9° (beyond 3°)
    small = config.updated({"episodes": 2, "seed": 12, "task": {"max_steps": 12}, "guide": {"episodes": 1},
                            "run": {"tensorboard": False}})
    trainer = Trainer.fresh(small, tmp_path)
    assert [type(g) for g in trainer.exploration.guide.guides] == [UprightGuide, MPCGuide]
    trainer.run(plot=False)
    records = trainer.records
    assert [r.episode for r in records] == [1, 2] and records[0].action_source == "mpc"
    real = trainer.model.replay_buffer.real_transitions()
    actor_obs = real["obs"][records[0].stored:]
    tilted = np.hypot(actor_obs[:, 25], actor_obs[:, 26]) * config.task.tilt_scale > math.radians(3.0)
    demos = trainer.demos
    labels = demos.source[:demos.size()] == SOURCES["guide"]
    assert tilted.any() and labels.sum() == tilted.sum()
    expected = np.array([upright_action(o, small.task) for o in actor_obs[tilted]], dtype=np.float32)
    np.testing.assert_allclose(demos.actions[:demos.size()][labels], expected.reshape(-1, 12), atol=1e-6)
    policy = load_policy(tmp_path)
    assert isinstance(policy.model.actor, GroupSymmetricActor) and len(policy.model.actor.group[1].obs_index) == 27
    obs, _ = PegInHoleEnv(small.task).reset(seed=0)
    assert policy.act(obs).shape == (12,)


START = {"angle_deg": 2.0, "direction_deg": 30.0, "offset_mm": 0.3, "offset_z_mm": -0.2}


@pytest.mark.parametrize("task", [SQUARE, ROUND], ids=["square", "round"])
@pytest.mark.parametrize("element", EXACT_ELEMENTS[1:])
def test_the_axis_keeping_elements_are_exact_symmetries_of_the_3d_cells(task, element):
    g = next(g for g in symmetry_group(task) if g.name == element)
    start = START | ({"yaw_deg": 0.4} if task.shape == "square" else {})
    assert symmetry_error(task, g, start, steps=15, seed=1) < 1e-9


def test_quarter_turns_map_the_hinge_angles_only_to_first_order():
    """G R Gᵀ for a quarter turn swaps the x and z hinges of R = R_x R_y R_z: the angles of the turned
    orientation differ from the turned angles at second order (≤ θ²), not at first."""
    group = {g.name: g for g in symmetry_group(SQUARE)}
    for theta in (1.0, 3.0):
        angles = np.radians([theta, 0.3 * theta, -0.7 * theta])
        G = np.array([[0, 0, -1], [0, 1, 0], [1, 0, 0]], dtype=float)  # (x, z) → (−z, x)
        turned = angles_from_matrix(G @ rotation_matrix(angles) @ G.T)
        pose = np.zeros(25)
        pose[3:6] = angles  # the e block's rotational part transforms as the angles do
        mapped = group["quarter turn"].obs(pose)[3:6]
        error = np.max(np.abs(turned - mapped))
        assert 0 < error <= math.radians(theta) ** 2


def test_mirrored_start_is_the_x_mirror_of_the_start():
    start = Start(2.0, 0.3, 30.0, -0.2, 0.4)
    a, _ = PegInHoleEnv(SQUARE).reset(seed=0, options=start.mirrored().options())
    b, _ = PegInHoleEnv(SQUARE).reset(seed=0, options=transform_start(start.options(), "mirror x"))
    np.testing.assert_allclose(a, b, atol=1e-12)
    env = PegInHoleEnv(SQUARE)
    env.reset(seed=0, options=start.options())
    assert math.degrees(math.acos(env.robot.axis[1])) == pytest.approx(2.0, abs=1e-9)  # the tilt's magnitude
    with pytest.raises(ValueError, match="spatial"):
        PegInHoleEnv().reset(options={"angle_deg": 1.0, "direction_deg": 10.0})


def test_direction_starts_tilt_the_peg_evenly_around_the_axis_by_theta():
    starts = direction_starts(SQUARE, [2.0], 8, 2, seed=3)
    assert len(starts) == 16
    azimuths = []
    for start in starts[::2]:
        env = PegInHoleEnv(SQUARE)
        env.reset(seed=0, options=start.options())
        axis = env.robot.axis
        assert math.degrees(math.acos(axis[1])) == pytest.approx(2.0, abs=1e-9)
        azimuths.append(math.degrees(math.atan2(axis[2], axis[0])))
    steps = np.mod(np.diff(azimuths), 360.0)  # the peg leans 45° further round at every direction
    assert np.allclose(steps, steps[0], atol=1e-6) and steps[0] in (pytest.approx(45.0), pytest.approx(315.0))
    r = SQUARE.hole_offset_range_mm
    assert all(abs(s.offset_mm) <= r and abs(s.offset_z_mm) <= r for s in starts)
    with pytest.raises(ValueError, match="planar"):
        direction_starts(TaskConfig(), [2.0], 8, 1, seed=0)
    with pytest.raises(ValueError, match="0°"):
        direction_starts(SQUARE, [0.0, 1.0], 8, 1, seed=0)


def test_a_six_dof_robot_behind_the_bridge_announces_its_dofs_and_steps_like_the_local_env():
    """The hello's task object carries the DOFs: the remote env takes the spatial spaces from it, and the same
    seed and actions give the same floats in process and over the socket; a planar learner is refused."""
    from vcskill.bridge.server import SimServer
    from vcskill.registration import make_env

    task = SQUARE.replace(max_steps=12)
    with SimServer(port=0, task=task) as server:
        remote = make_env(robot=server.url)
        local = PegInHoleEnv(task)
        assert remote.task.dofs == "spatial" and remote.task.shape == "square"
        assert remote.action_space == local.action_space and remote.observation_space == local.observation_space
        start = Start(2.5, 0.2, 70.0, -0.3, 0.3).options()  # the spatial reset options cross the wire
        np.testing.assert_array_equal(remote.reset(seed=4, options=start)[0], local.reset(seed=4, options=start)[0])
        rng = np.random.default_rng(0)
        for _ in range(6):
            action = rng.uniform(-1, 1, 12).astype(np.float32)
            r, l_ = remote.step(action), local.step(action)
            np.testing.assert_array_equal(r[0], l_[0])
            assert r[1] == l_[1] and r[2] == l_[2] and r[3] == l_[3]
            if r[2] or r[3]:
                break
        remote.close()
        with pytest.raises(ValueError, match="dofs"):
            make_env(robot=server.url, task=TaskConfig(max_steps=12))


def test_train_env_flag_sets_the_tasks_dofs_and_shape_under_task_changes(tmp_path):
    from vcskill.cli import build_parser
    from vcskill.cli.train import _config_from
    from vcskill.errors import UsageError
    from vcskill.registration import ENV_IDS, env_task

    parser, _ = build_parser()
    args = parser.parse_args(["train", "--method", "mge", "--env", "vcskill/RoundPegInHole3D-v0", "--task",
                              "friction=0.3", "--out", "unused"])
    task = _config_from(args).task
    assert (task.dofs, task.shape, task.friction) == ("spatial", "round", 0.3)
    assert set(ENV_IDS) <= set(gym.registry)
    # the square cell runs the stall escape by default; a task of yours keeps its own, as --task and --config do
    assert env_task("vcskill/PegInHole3D-v0") == TaskConfig(dofs="spatial", stall_escape_after=3)
    assert env_task("vcskill/PegInHole3D-v0", TaskConfig(friction=0.3)) == TaskConfig(dofs="spatial", friction=0.3)
    assert gym.make("vcskill/PegInHole3D-v0").unwrapped.task.stall_escape_after == 3
    assert env_task("vcskill/RoundPegInHole3D-v0").stall_escape_after == 0
    train = ["train", "--method", "mge", "--env", "vcskill/PegInHole3D-v0", "--out", "unused"]
    assert _config_from(parser.parse_args(train)).task.stall_escape_after == 3
    assert _config_from(parser.parse_args([*train, "--task", "stall_escape_after=0"])).task.stall_escape_after == 0
    config = tmp_path / "off.toml"
    config.write_text("method = 'mge'\n[task]\nstall_escape_after = 0\nfriction = 0.4\n")
    from_file = _config_from(parser.parse_args([*train, "--config", str(config)])).task
    assert (from_file.dofs, from_file.stall_escape_after, from_file.friction) == ("spatial", 0, 0.4)
    with pytest.raises(UsageError, match="unknown env"):
        _config_from(parser.parse_args(["train", "--method", "mge", "--env", "vcskill/Nope-v0", "--out", "x"]))


def test_spatial_axis_reference_and_per_dof_cell_draws():
    """start_reference='axis' puts the reference upright: the first e's rotational block is minus the hinge
    angles; the per-episode stiffness error and sensor bias are drawn per DOF, the torques' bias scaled by
    torque_limit/force_limit (TaskConfig.wrench_scale)."""
    task = SQUARE.replace(start_reference="axis", stiffness_error=0.1, sensor_bias_N=0.5)
    env = PegInHoleEnv(task, normalized=False)
    obs, info = env.reset(seed=2)
    np.testing.assert_allclose(obs[3:6], -env.robot.pose[3:], atol=1e-7)  # float32 observation
    np.testing.assert_allclose(env.robot.realized_stiffness, env.robot.stiffness * (1 + env.robot.stiffness_error))
    bias = np.array(info["cell"]["sensor_bias"])
    assert bias.shape == (6,) and np.all(np.abs(bias) <= 0.5 * task.wrench_scale) and np.any(bias[3:] != 0)


class SpringRobot6:
    """A scripted 6-DOF impedance controller (an ImpedanceRobot): the peg tip on the robot's spring, f = K (x_d − x),
    following the reference except where the table top y = 0 (outside the square hole's clearance) or the
    hole's floor y = −H stops it."""

    def __init__(self, task: TaskConfig):
        self.task = task
        self.pose, self.reference = np.zeros(6), np.zeros(6)
        self.stiffness = 0.5 * task.stiffness_limit

    def read_state(self):
        from vcskill.bridge.backend import RobotState

        return RobotState(self.pose.copy(), self.reference.copy(), self.stiffness.copy(),
                          self.stiffness * (self.reference - self.pose))

    def command(self, reference, stiffness) -> None:
        self.reference, self.stiffness = np.array(reference, dtype=float), np.array(stiffness, dtype=float)
        half_clearance = 0.5 * (self.task.hole_width_mm - self.task.peg_width_mm) * 1e-3
        in_hole = abs(self.reference[0]) <= half_clearance and abs(self.reference[2]) <= half_clearance
        self.pose = self.reference.copy()
        self.pose[1] = max(self.reference[1], -self.task.hole_depth if in_hole else 0.0)

    def hold(self) -> None:
        self.reference = self.pose.copy()

    def move_to_start(self, pose, stiffness) -> None:
        self.pose, self.reference = np.array(pose, dtype=float), np.array(pose, dtype=float)
        self.stiffness = np.array(stiffness, dtype=float)

    def close(self) -> None:
        pass


def test_a_six_dof_controller_behind_the_impedance_backend_gets_lppr_over_the_socket():
    """A 6-DOF controller connects through the robot backend (ImpedanceBackend, BridgeServer): pushing down on
    the table beside the hole, 4 N more per step, overloads at −42.8 N; the recovering reset's LPPR (eq. 5, 7)
    leaves (f^Lmt)²/f."""
    from vcskill.bridge.client import RemotePegInHoleEnv
    from vcskill.bridge.impedance import ImpedanceBackend, ImpedanceRobot
    from vcskill.bridge.server import BridgeServer

    robot = SpringRobot6(SQUARE)
    assert isinstance(robot, ImpedanceRobot)
    with BridgeServer(ImpedanceBackend(robot, SQUARE), port=0) as server:
        env = RemotePegInHoleEnv(server.url, normalized=False, busy_timeout=0)
        assert env.task.dofs == "spatial" and env.observation_space.shape == (25,)
        obs, info = env.reset(options={"angle_deg": 0.0, "direction_deg": 0.0, "yaw_deg": 0.0})
        assert obs.shape == (25,) and info["start"] == "fresh"
        assert info["pose"][1] == pytest.approx(SQUARE.start_gap_mm * 1e-3)  # an upright peg's lowest point: its tip
        stiff = SQUARE.stiffness_limit
        env.step(np.concatenate([[1e-3, 0, 0, 0, 0, 0], stiff]))  # beside the hole, on the table
        infos = [env.step(np.concatenate([[0, -1e-3, 0, 0, 0, 0], stiff])) for _ in range(11)]
        assert [i[4]["overload"] for i in infos] == [False] * 10 + [True]
        force = infos[-1][4]["wrench"][1]
        assert math.isclose(force, -4000.0 * (11 - 0.3) * 1e-3, rel_tol=1e-9)
        _, start = env.reset()
        assert start["start"] == "recovered" and start["lppr_event"]["inside_after_one"]
        assert math.isclose(start["wrench"][1], 40.0**2 / force, rel_tol=1e-9)
        env.close()
