"""The cell as configuration (issue 20): sensor bias, stiffness error, hole misalignment, chamfer,
per-episode randomization and the measured position — each checked against the physics it claims."""

import math
import pickle

import mujoco
import numpy as np
import pytest
from tests.conftest import physical_step

from vcskill.env import MAX_CACHED_CELLS, PegInHoleEnv
from vcskill.sim.model import _Dims, chamfer_points
from vcskill.task import RANDOMIZABLE, ConfigError, TaskConfig, extra_obs_index, normalize_obs

PUSH = dict(k=(1000.0, 2000.0, 50.0))


def _env(**fields) -> PegInHoleEnv:
    return PegInHoleEnv(TaskConfig(**fields), normalized=False, dtype=np.float64)


def _geom(env, name: str) -> int:
    return mujoco.mj_name2id(env.robot.model, mujoco.mjtObj.mjOBJ_GEOM, name)


def _rotation(angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, -s], [s, c]])


# --- sensor bias -------------------------------------------------------------------------------
def test_the_sensor_bias_is_in_the_observed_wrench_and_not_in_the_physics():
    """Same seed, same start, same actions: with a bias the peg moves and touches exactly as without
    (pose, contact wrench bit for bit), and the observed f is the true one plus the episode's bias."""
    plain, biased = _env(), _env(sensor_bias_N=2.0)
    start = {"angle_deg": 1.0, "offset_mm": 0.3}
    a, _ = plain.reset(seed=3, options=start)
    b, info = biased.reset(seed=3, options=start)
    bias = np.array(info["cell"]["sensor_bias"])
    assert np.all(np.abs(bias[:2]) <= 2.0) and abs(bias[2]) <= 2.0 * 5.0 / 40.0 and np.all(bias != 0)
    rng = np.random.default_rng(0)
    for _ in range(12):  # down into contact at the mouth
        action = np.array([rng.uniform(-2e-4, 2e-4), -0.6e-3, 0.0, 1000.0, 2000.0, 5.0])
        a, *_ = plain.step(action)
        b, *_ , info = biased.step(action)
        assert np.array_equal(plain.robot.pose, biased.robot.pose)
        assert np.array_equal(plain.robot.contact_wrench(), biased.robot.contact_wrench())
        np.testing.assert_allclose(b[3:6] - a[3:6], bias, rtol=0, atol=1e-12)  # f: true + bias
        np.testing.assert_allclose(b[6:9], a[6:9], rtol=0, atol=1e-12)  # Δf: a constant bias cancels
        np.testing.assert_array_equal(b[:3], a[:3])  # e from kinematics
    assert np.abs(plain.robot.contact_wrench()).max() > 1.0  # the steps did touch


@pytest.mark.parametrize("noise", [0.0, 1.0])
def test_the_sensor_tare_takes_the_bias_off_at_the_fresh_start(noise):
    """With the tare a biased sensor reads the true wrench: without noise the observations equal the
    unbiased env's exactly; with noise what is left is the tare's own error, the mean of 100 noisy
    readings (σ/10), constant over the episode."""
    plain, tared = _env(force_noise_N=noise), _env(sensor_bias_N=3.0, tare_sensor=True, force_noise_N=noise)
    start = {"angle_deg": 1.0, "offset_mm": 0.3}
    plain.reset(seed=3, options=start)
    _, info = tared.reset(seed=3, options=start)
    assert np.all(np.array(info["cell"]["sensor_bias"]) != 0)
    left = tared.sensor_bias - tared._tare
    if noise == 0:
        assert np.array_equal(left, np.zeros(3))
    else:
        sigma = noise * np.array([1.0, 1.0, 5.0 / 40.0]) / 10.0
        assert np.all(np.abs(left) < 4 * sigma) and np.all(left != 0)
    rng = np.random.default_rng(0)
    for _ in range(8):
        action = np.array([rng.uniform(-2e-4, 2e-4), -0.6e-3, 0.0, 1000.0, 2000.0, 5.0])
        a, *_ = plain.step(action)
        b, *_ = tared.step(action)
        assert np.array_equal(plain.robot.pose, tared.robot.pose)
        if noise == 0:
            np.testing.assert_allclose(b, a, rtol=0, atol=1e-12)


def test_overload_acts_on_the_sensed_wrench():
    """A spring pressing the peg on the table with a true 38 N is within the 40 N limit; a sensor that
    reads 3 N more overloads — what a robot has is its sensor."""
    results = {}
    for bias_y in (0.0, -3.0):
        env = _env(sensor_bias_N=3.0)
        env.reset(seed=0, options={"angle_deg": 0.0, "offset_mm": 5.0})  # the peg lands on the table
        env._bias = np.array([0.0, bias_y, 0.0])  # a known bias for the test
        for _ in range(10):
            obs, _, terminated, _, info = physical_step(env, dy=-0.98e-3, k=(1000.0, 4000.0, 50.0))
            if terminated:
                break
        results[bias_y] = (info["overload"], env.robot.contact_wrench()[1], obs[4])  # the table pushes up
    (ok, true_ok, _), (over, true_over, sensed) = results[0.0], results[-3.0]
    assert not ok and over
    assert 36.0 < true_ok < 40.0 and 36.0 < true_over < 40.0 and sensed < -40.0


# --- stiffness error ---------------------------------------------------------------------------
def test_the_robot_realizes_the_stiffness_with_its_error():
    """Free space: a reference displaced by δ pulls with K(1 + ε)δ (MuJoCo's actuator force), the
    controller reports the commanded K, and the sensed wrench is the realized one."""
    env = _env(stiffness_error=0.2)
    _, info = env.reset(seed=5, options={"angle_deg": 0.0, "offset_mm": 0.0})
    eps = np.array(info["cell"]["stiffness_error"])
    assert np.all(np.abs(eps) <= 0.2) and np.all(eps != 0)
    physical_step(env, dy=1e-3, k=(1500.0, 2500.0, 20.0))  # into free space, commanded K
    np.testing.assert_array_equal(env.robot.stiffness, [1500.0, 2500.0, 20.0])
    delta = np.array([0.3e-3, -0.2e-3, 0.01])
    env.robot.set_reference(env.robot.pose + delta)
    expected = np.array([1500.0, 2500.0, 20.0]) * (1 + eps) * delta
    np.testing.assert_allclose(env.robot.data.qfrc_actuator[:3], expected, rtol=1e-9, atol=0)
    np.testing.assert_allclose(env.robot.sensed_wrench(), expected, rtol=1e-12, atol=0)


def test_the_observed_force_is_the_true_contact_force_not_k_times_e():
    """Pressed on the table, the contact pushes back with the realized spring force: the observed f_y
    equals it, and f_y / (k_y e_y) = 1 + ε_y (f = K e no longer holds with the commanded K)."""
    env = _env(stiffness_error=0.2)
    _, info = env.reset(seed=1, options={"angle_deg": 0.0, "offset_mm": 5.0})
    eps = np.array(info["cell"]["stiffness_error"])
    for _ in range(6):
        obs, *_ = physical_step(env, dy=-1e-3, k=(1000.0, 2000.0, 50.0))
    contact = env.robot.contact_wrench()
    assert obs[4] < -5.0
    assert obs[4] == pytest.approx(-contact[1], abs=0.03)  # settled: the spring balances the contact
    assert obs[4] / (2000.0 * obs[1]) == pytest.approx(1 + eps[1], rel=1e-9)


# --- hole-axis misalignment --------------------------------------------------------------------
@pytest.mark.parametrize("seed", [0, 1])
def test_the_misaligned_hole_is_rotated_about_its_mouth(seed):
    """The walls' inner faces and the floor sit where R(α) puts them about the mouth's centre."""
    env = _env(hole_axis_deg=2.0)
    _, info = env.reset(seed=seed, options={"angle_deg": 0.0, "offset_mm": 0.2})
    alpha = math.radians(info["cell"]["hole_axis_deg"])
    assert 0 < abs(alpha) <= math.radians(2.0) and env.robot.hole_angle == pytest.approx(alpha, abs=1e-12)
    g, data, model = _Dims.of(env.task), env.robot.data, env.robot.model
    origin = np.array([0.2e-3, 0.0])
    for name, sign in (("wall_left", -1.0), ("wall_right", 1.0)):
        i = _geom(env, name)
        face = data.geom_xpos[i] + data.geom_xmat[i].reshape(3, 3) @ [-sign * model.geom_size[i, 0], 0.0, 0.0]
        nominal = np.array([sign * g.D / 2, -(g.H + g.rho) / 2])  # the unrotated face centre
        np.testing.assert_allclose(face[:2], origin + _rotation(alpha) @ nominal, atol=1e-12)
        normal = data.geom_xmat[i].reshape(3, 3)[:2, 0] * -sign
        np.testing.assert_allclose(normal, _rotation(alpha) @ [-sign, 0.0], atol=1e-12)
    i = _geom(env, "hole_floor")
    np.testing.assert_allclose(data.geom_xpos[i, :2], origin + _rotation(alpha) @ [0.0, -g.H - g.floor_thick / 2],
                               atol=1e-12)


def test_a_peg_aligned_with_the_tilted_axis_slides_to_the_floor_and_xi_is_depth_along_the_axis():
    """α = 4°: a peg tilted by α and pushed along the hole's axis slides to the floor, where ξ (depth
    along the true axis) is 1 to the contact's penetration; the robot frame's vertical depth would be
    short by H (1 − cos α) ≈ 0.09 mm (ξ 0.9976)."""
    env = _env(hole_axis_deg=4.0, success_depth_fraction=1.0, max_steps=60)
    _, info = env.reset(seed=4, options={"angle_deg": 0.0, "offset_mm": 0.0})
    alpha = math.radians(info["cell"]["hole_axis_deg"])
    # the same cell, the peg tilted by α (the hole's angle is drawn after the fixed start's options)
    env.reset(seed=4, options={"angle_deg": math.degrees(alpha), "offset_mm": 0.0})
    assert env.robot.hole_angle == pytest.approx(alpha, abs=1e-15) and abs(alpha) > math.radians(3.0)
    down = 0.8e-3 * np.array([math.sin(alpha), -math.cos(alpha)])  # along the hole's axis, inward
    for _ in range(60):
        obs, _, terminated, truncated, info = physical_step(env, dx=down[0], dy=down[1], k=(1000.0, 2000.0, 50.0))
        assert not info["overload"] and not info["out_of_workspace"]
        if terminated or truncated:
            break
    tip = env.robot.tip_position
    along_axis = -(_rotation(-alpha) @ tip)[1]
    assert along_axis == pytest.approx(env.task.hole_depth, abs=10e-6)  # on the floor (µm penetration)
    assert obs[12] == pytest.approx(min(1.0, along_axis / env.task.hole_depth), abs=1e-12)
    assert obs[12] > 0.9995 and -tip[1] / env.task.hole_depth < 0.999  # vertical depth: short by ≈ 0.07 mm


# --- chamfer -----------------------------------------------------------------------------------
@pytest.mark.parametrize("edge_radius_mm", [0.0, 0.1])
def test_the_chamfer_is_a_45_degree_plane_inside_the_wall(edge_radius_mm):
    """mj_geomDistance from the peg's fillet to the chamfer box is the fillet centre's distance to the
    plane through (±D/2, −c) and (±(D/2 + c), 0), minus its radius; the box lies in the wall's material."""
    env = _env(chamfer_mm=1.0, edge_radius_mm=edge_radius_mm)
    env.reset(seed=0, options={"angle_deg": 0.0, "offset_mm": 0.0})
    robot, g = env.robot, _Dims.of(env.task)
    for side, sign in (("left", -1.0), ("right", 1.0)):
        p = chamfer_points(g, sign)
        n = np.array(p["n"])
        np.testing.assert_allclose(n, np.array([-sign, 1.0]) / math.sqrt(2))
        box, fillet = _geom(env, f"chamfer_{side}"), _geom(env, f"peg_fillet_{side}")
        # the box's corners in the plane: none above the table's top or inside the hole
        R = robot.data.geom_xmat[box].reshape(3, 3)[:2, :2]
        half = robot.model.geom_size[box, :2]
        corners = [robot.data.geom_xpos[box, :2] + R @ (half * [sx, sy]) for sx in (-1, 1) for sy in (-1, 1)]
        assert all(c[1] <= 1e-12 and sign * c[0] >= g.D / 2 - 1e-12 for c in corners)
        for lift in (0.3e-3, 0.6e-3, 1.0e-3):
            for along in (0.35e-3, 0.7e-3):  # the fillet's centre over the middle of the face
                target = np.array([sign * g.D / 2, -g.c]) + along * np.array(p["t"]) + (g.r + lift) * n
                centre_in_peg = np.array([sign * (g.d / 2 - g.r), g.r])
                robot.place(np.array([*(target - centre_in_peg), 0.0]), np.zeros(3))
                distance = mujoco.mj_geomDistance(robot.model, robot.data, fillet, box, 1.0, None)
                assert distance == pytest.approx(lift, abs=1e-9)


def _push(task: TaskConfig, offset_mm: float, steps: int = 100) -> dict:
    env = PegInHoleEnv(task, normalized=False)
    env.reset(seed=0, options={"angle_deg": 0.0, "offset_mm": offset_mm})
    for _ in range(steps):
        *_, terminated, truncated, info = physical_step(env, dy=-0.5e-3, **PUSH)
        if terminated or truncated:
            break
    return info


@pytest.mark.parametrize("offset_mm", [0.5, -0.5])
def test_a_chamfer_funnels_where_the_rounded_edge_stalls(offset_mm):
    """μ 0.6, an upright peg 0.48 mm past the wall, a constant push: on the 0.1 mm edge radius the
    contact normal is 11.5° from vertical, inside the friction cone (31°), and the peg stalls until
    the spring overloads (DESIGN.md, "Dry friction and the fillet"); on a 1 mm 45° chamfer the normal
    is 45° off, outside the cone for μ < tan 45° = 1, and the peg slides in; at μ 1.2 it sticks there."""
    rounded = _push(TaskConfig(friction=0.6), offset_mm)
    assert rounded["overload"] and rounded["depth_mm"] < 0.2
    funnel = _push(TaskConfig(friction=0.6, chamfer_mm=1.0), offset_mm)
    assert funnel["success"]
    sticky = _push(TaskConfig(friction=1.2, chamfer_mm=1.0), offset_mm)
    assert sticky["overload"] and sticky["depth_mm"] < 1.0 + 0.05


# --- randomization -----------------------------------------------------------------------------
def _draws(seed: int, episodes: int, **fields) -> list[dict]:
    env = _env(**fields)
    out = [env.reset(seed=seed)[1]["cell"]]
    out += [env.reset()[1]["cell"] for _ in range(episodes - 1)]
    return out


def test_randomized_fields_are_drawn_per_fresh_start_reproducibly_and_applied():
    ranges = {"friction": [0.1, 0.6], "hole_width_mm": [23.02, 23.5]}
    fields = dict(randomize=ranges, sensor_bias_N=1.0, stiffness_error=0.1, hole_axis_deg=0.5)
    np.random.seed(1)
    a = _draws(7, 4, **fields)
    np.random.seed(2)  # the global RNG plays no part
    assert _draws(7, 4, **fields) == a
    assert _draws(8, 4, **fields) != a
    for cell in a:
        for name, (low, high) in ranges.items():
            assert low <= cell[name] <= high
        assert set(cell) == {"offset_mm", "hole_axis_deg", "sensor_bias", "stiffness_error", *ranges}
    assert len({cell["friction"] for cell in a}) == len(a)  # every episode its own draw
    env = _env(**fields)
    _, info = env.reset(seed=7)
    assert info["cell"] == a[0]
    robot, cell = env.robot, info["cell"]
    np.testing.assert_array_equal(robot.model.geom_friction[:, 0], cell["friction"])
    walls = [robot.data.geom_xpos[_geom(env, f"wall_{s}")] @ [math.cos(robot.hole_angle), math.sin(robot.hole_angle), 0]
             for s in ("left", "right")]
    g = _Dims.of(env.cell)
    assert walls[1] - walls[0] == pytest.approx(g.D + g.rho, abs=1e-10)  # the drawn width was built (MJCF: 9 digits)
    assert env.cell.hole_width_mm == cell["hole_width_mm"] and env.cell.friction == cell["friction"]


@pytest.mark.parametrize("dofs", ["planar", "spatial"])
def test_a_drawn_compliance_centre_is_where_the_hinges_sit_and_the_start_is_the_same(dofs):
    """Each fresh start's compliance centre is drawn and built: the rotational joints sit at the drawn height
    above the tip; the peg starts with its tip where it starts at a centre of 0 (the start gap above the
    mouth), and an upright peg's pose is its tip's whatever the centre."""
    fields = dict(randomize={"compliance_center_mm": [0.0, 30.0]}, dofs=dofs)
    env, plain = _env(**fields), _env(dofs=dofs)
    heights = set()
    keys = ("angle_deg", "offset_mm", *PegInHoleEnv.SPATIAL_OPTIONS)
    for episode in range(4):
        _, info = env.reset(seed=11 if episode == 0 else None)
        plain.reset(options={key: info[key] for key in keys if key in info})  # the same start, centre 0
        c = info["cell"]["compliance_center_mm"] * 1e-3
        heights.add(c)
        hinges = [j for j in range(env.robot.model.njnt) if env.robot.model.jnt_type[j] == mujoco.mjtJoint.mjJNT_HINGE]
        np.testing.assert_allclose(env.robot.model.jnt_pos[hinges, 1], c, atol=1e-12)
        np.testing.assert_allclose(env.robot.tip_position, plain.robot.tip_position, atol=1e-12)
        pose = env.robot.pose
        linear = [i for i in range(len(pose)) if i not in env.task.rotational]
        pose[env.task.rotational] = 0.0
        env.robot.place(pose, env.robot.stiffness)
        np.testing.assert_allclose(env.robot.tip_position, pose[linear], atol=1e-12)
    assert len(heights) == 4 and all(0.0 <= c <= 30e-3 for c in heights)


def test_a_recovered_start_keeps_its_cell_and_the_cache_stays_small():
    env = _env(randomize={"hole_width_mm": [23.02, 23.5]}, force_limit_xy_N=5.0)
    _, info = env.reset(seed=0, options={"angle_deg": 0.0, "offset_mm": 5.0})
    first = info["cell"]
    for _ in range(20):
        *_, terminated, _, info = physical_step(env, dy=-1e-3)
        if terminated:
            break
    assert info["overload"]
    _, info = env.reset()
    assert info["start"] == "recovered" and info["cell"] == first
    widths = {env.reset()[1]["cell"]["hole_width_mm"] for _ in range(MAX_CACHED_CELLS + 3)}
    assert len(widths) == MAX_CACHED_CELLS + 3 and len(env._robots) == MAX_CACHED_CELLS


def test_the_draws_continue_exactly_after_pickling_the_env():
    """A training checkpoint pickles the env: the resumed env draws the same next cells."""
    env = _env(randomize={"friction": [0.1, 0.6], "peg_width_mm": [22.9, 23.0]}, sensor_bias_N=0.5)
    env.reset(seed=4)
    physical_step(env, dy=-0.5e-3)
    copy = pickle.loads(pickle.dumps(env))
    for _ in range(3):
        (a, ia), (b, ib) = env.reset(), copy.reset()
        assert ia["cell"] == ib["cell"] and np.array_equal(a, b)
        assert np.array_equal(physical_step(env, dy=-0.5e-3)[0], physical_step(copy, dy=-0.5e-3)[0])


@pytest.mark.parametrize("ranges, key", [
    ({"frictoin": [0.1, 0.6]}, "randomize.frictoin"),
    ({"hole_depth_mm": [30.0, 40.0]}, "randomize.hole_depth_mm"),
    ({"friction": [0.6, 0.1]}, "randomize.friction"),
    ({"friction": [0.1]}, "randomize.friction"),
    ({"hole_width_mm": [22.9, 23.1]}, "randomize.hole_width_mm"),  # a corner where the peg does not fit
])
def test_bad_randomization_names_the_key(ranges, key):
    with pytest.raises(ConfigError) as err:
        TaskConfig(randomize=ranges)
    assert err.value.field_name == key
    if "frictoin" in key:
        assert all(name in str(err.value) for name in RANDOMIZABLE)


def test_randomize_round_trips_through_dict_and_toml():
    from vcskill.agents import TrainConfig

    task = TaskConfig.from_dict({"randomize": {"friction": [0.1, 0.6], "hole_width_mm": [23.02, 23.5]},
                                 "sensor_bias_N": 1.0, "chamfer_mm": 0.5, "observe_position": True})
    assert task.randomize == {"friction": (0.1, 0.6), "hole_width_mm": (23.02, 23.5)}
    assert TaskConfig.from_dict(task.to_dict()) == task and hash(TaskConfig.from_dict(task.to_dict())) == hash(task)
    config = TrainConfig.from_toml("[task]\nsensor_bias_N = 1.0\n[task.randomize]\nfriction = [0.1, 0.6]\n")
    assert config.task.randomize == {"friction": (0.1, 0.6)}
    assert TrainConfig.from_toml(config.to_toml()) == config


# --- the measured position ---------------------------------------------------------------------
def test_observe_position_appends_the_tip_x_against_the_nominal_axis():
    task = TaskConfig(observe_tilt=True, observe_position=True)
    assert task.obs_dim == 15 and extra_obs_index(task, "tilt") == 13 and extra_obs_index(task, "position") == 14
    assert extra_obs_index(TaskConfig(observe_position=True), "position") == 13
    with pytest.raises(ValueError, match="observe_tilt"):
        extra_obs_index(TaskConfig(observe_position=True), "tilt")
    raw, normalized = (PegInHoleEnv(task, normalized=n, dtype=np.float64) for n in (False, True))
    start = {"angle_deg": 2.0, "offset_mm": 0.4}
    a, _ = raw.reset(seed=0, options=start)
    b, _ = normalized.reset(seed=0, options=start)
    rng = np.random.default_rng(1)
    for _ in range(10):
        assert a[14] == pytest.approx(raw.robot.tip_position[0], abs=1e-9)  # not against the hole's 0.4 mm
        assert a[13] == raw.robot.pose[2]
        np.testing.assert_allclose(b[:13], normalize_obs(a[:13], task), atol=1e-12)
        assert b[14] == pytest.approx(a[14] / 10e-3, abs=1e-12)
        step = rng.uniform(-1, 1, 6)
        a, *_ = raw.step(raw.encode_action(normalized.decode_action(step)[0]))
        b, *_ = normalized.step(step)
    assert abs(a[14]) > 1e-5


def test_the_mirror_map_flips_the_position_and_the_symmetric_actor_is_equivariant(monkeypatch):
    import torch as th

    from vcskill.agents import TrainConfig
    from vcskill.agents.algorithms import make_algorithm
    from vcskill.agents.symmetry import OBS_SIGN, mirror_action, mirror_error, mirror_obs

    for task in (TaskConfig(observe_position=True), TaskConfig(observe_tilt=True, observe_position=True)):
        assert mirror_error(task=task, angle_deg=2.0, offset_mm=0.3) < 1e-9
    sign = OBS_SIGN.copy()
    sign[14] = 1.0  # a mirror that forgot the position
    monkeypatch.setattr("vcskill.agents.symmetry.OBS_SIGN", sign)
    assert mirror_error(task=TaskConfig(observe_tilt=True, observe_position=True), angle_deg=2.0, offset_mm=0.3) > 1e-3
    monkeypatch.undo()

    env = PegInHoleEnv(TaskConfig(observe_tilt=True, observe_position=True))
    model = make_algorithm(TrainConfig(seed=3), env.observation_space, env.action_space)
    obs = th.as_tensor(np.random.default_rng(0).normal(size=(64, 15)).astype(np.float32))
    with th.no_grad():
        direct, mirrored = model.actor(obs), model.actor(mirror_obs(obs))
    assert th.allclose(mirrored, mirror_action(direct), atol=1e-6)
    assert list(np.flatnonzero(mirror_obs(np.ones(15)) < 0)) == [0, 2, 3, 5, 6, 8, 9, 11, 13, 14]


# --- the real robot's side ---------------------------------------------------------------------
@pytest.mark.parametrize("field, value", [("sensor_bias_N", 1.0), ("stiffness_error", 0.1), ("hole_axis_deg", 0.5),
                                          ("randomize", {"friction": [0.1, 0.3]})])
def test_a_real_robot_backend_refuses_the_simulated_cell(field, value):
    from vcskill.bridge.impedance import ImpedanceBackend

    with pytest.raises(ConfigError) as err:
        ImpedanceBackend(object(), TaskConfig(**{field: value}))
    assert err.value.field_name == field
    ImpedanceBackend(object(), TaskConfig(chamfer_mm=0.5))  # a real cell's geometry is fine
    ImpedanceBackend(object(), TaskConfig(observe_tilt=True, observe_position=True))  # so are the learner's inputs


# --- the robustness suite (vcskill.experiments.cells) ---------------------------------------------
def test_a_cell_replaces_the_cell_fields_and_keeps_the_policys_observation():
    from vcskill.experiments.cells import CELLS, NOMINAL_CELL, cell_task

    trained = TaskConfig(observe_tilt=True, observe_position=True, train_angle_range_deg=9.0,
                         hole_offset_range_mm=2.0, sensor_bias_N=3.0, randomize={"friction": (0.1, 0.8)})
    task = cell_task(trained, CELLS["friction 0.6"])
    assert task.friction == 0.6 and task.observe_tilt and task.observe_position and task.train_angle_range_deg == 9
    assert task.hole_offset_range_mm == 0.5 and task.sensor_bias_N == 0.0 and task.randomize == {}
    assert cell_task(TaskConfig(), CELLS["nominal"]) == TaskConfig()
    assert set(NOMINAL_CELL) <= {f for f in TaskConfig().to_dict()}
    assert all(set(changes) <= set(NOMINAL_CELL) for changes in CELLS.values())


def test_robustness_summary_counts_each_sign_of_tilt():
    from vcskill.experiments.cells import markdown, summarize

    trials = [{"angle_deg": a, "success": s, "outcome": "success" if s else "overload"}
              for a, s in ((0.0, True), (2.0, True), (-2.0, False), (3.0, True), (-3.0, True))]
    [row] = summarize([{"method": "m", "cells": {"friction 0.6": trials}}], ["friction 0.6"])
    assert row["trials"] == 5 and row["success"] == 0.8 and row["overload_rate"] == 0.2
    assert row["success_plus"] == 1.0 and row["success_minus"] == 0.5
    assert "0.80 (worse sign 0.50)" in markdown([row], ["friction 0.6"], ["m"], {})


def test_a_sweep_job_on_a_cell_trains_on_exactly_that_cell():
    """A preset's own ranges and draws (the robust preset randomizes clearance and noise) do not leak
    into a run on a named cell (benchmarks/on_cell_learning.py); its observation and recipe stay."""
    from vcskill.experiments.cells import CELLS, NOMINAL_CELL
    from vcskill.experiments.learning import job_config

    config = job_config({"method": "mge-robust", "seed": 0, "episodes": 5, "cell": CELLS["clearance 0.02 mm"]})
    task = config.task
    assert task.randomize == {} and task.hole_width_mm == 23.02 and task.force_noise_N == 0.0
    assert all(getattr(task, k) == v for k, v in NOMINAL_CELL.items() if k not in ("hole_width_mm", "randomize"))
    assert task.observe_position and task.tare_sensor and config.guide.search
