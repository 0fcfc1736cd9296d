"""LPPR (eq. 5-7) as property tests, and in the env; the stall escape in the env."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from tests.conftest import physical_step

from vcskill.env import PegInHoleEnv
from vcskill.safety import apply_reduction, lppr, max_potential_energy, reduction_factor
from vcskill.task import TaskConfig, denormalize_action, normalize_action

TASK = TaskConfig()
vec3 = st.lists(st.floats(-1e3, 1e3, allow_nan=False), min_size=3, max_size=3).map(np.array)
pose3 = st.lists(st.floats(-1.0, 1.0), min_size=3, max_size=3).map(np.array)
stiff3 = st.lists(st.floats(1.0, 4000.0), min_size=3, max_size=3).map(np.array)


@given(vec3)
def test_reduction_factor_in_unit_interval(f):
    eps = reduction_factor(f, TASK.force_limit)
    assert np.all(eps >= 0) and np.all(eps <= 1)
    inside = np.abs(f) <= TASK.force_limit
    assert np.all(eps[inside] == 1.0)


@given(pose3, vec3, stiff3)
def test_overloaded_spring_force_after_reduction_is_at_the_squared_ratio(x, e, k):
    # unchanged stiffness: f' = k ε e = ε f = f_lmt² / f (eq. 5, 7) in every overloaded DOF
    x_d = x + e * 1e-3
    f = k * (x_d - x)
    x_d_new, eps, _ = lppr(x_d, x, f, TASK.force_limit)
    f_new = k * (x_d_new - x)
    over = np.abs(f) > TASK.force_limit
    np.testing.assert_allclose(f_new[over], TASK.force_limit[over] ** 2 / f[over], rtol=1e-6)
    assert np.all(np.abs(f_new[over]) <= TASK.force_limit[over] * (1 + 1e-12))
    np.testing.assert_array_equal(x_d_new[~over], x_d[~over])


@given(pose3, vec3, stiff3)
def test_potential_energy_bound(x, e, k):
    """eq. (6): after LPPR the spring's energy, at any stiffness within k^Lmt, is at most ε² max(p)."""
    k = np.minimum(k, TASK.stiffness_limit)
    x_d = x + e * 1e-3
    f = k * (x_d - x)
    x_d_new, eps, _ = lppr(x_d, x, f, TASK.force_limit)
    energy_after = 0.5 * k * (x_d_new - x) ** 2  # the spring as it is, k ≤ k^Lmt
    bound = eps**2 * max_potential_energy(x_d - x, TASK.stiffness_limit)
    assert np.all(energy_after <= bound * (1 + 1e-9) + 1e-18)
    # and the reduction itself: e' = ε e (eq. 5)
    np.testing.assert_allclose(apply_reduction(x_d, x, eps) - x, eps * (x_d - x), rtol=1e-6, atol=1e-15)


@settings(max_examples=10, deadline=None)
@given(st.floats(1.5, 3.0), st.integers(0, 1000))
def test_env_recovered_start_inside_limits(angle, seed):
    """Wedge a stiff peg until it overloads; the next reset must start inside the limits."""
    from vcskill.env import LPPREventLog, PegInHoleEnv

    env = LPPREventLog(PegInHoleEnv(normalized=False))
    env.reset(seed=seed, options={"angle_deg": angle})
    for _ in range(100):
        _, _, terminated, truncated, info = physical_step(env, dy=-1e-3, k=(4000.0, 4000.0, 200.0))
        if terminated or truncated:
            break
    assert info["overload"], "a stiff 200 N·m/rad push from a tilt must overload"
    assert env.unwrapped.recovery_pending
    obs, info = env.reset()
    assert info["start"] == "recovered" and not env.unwrapped.recovery_pending
    assert np.all(np.abs(info["wrench"]) <= TASK.force_limit)
    assert np.all(np.abs(obs[3:6]) <= TASK.force_limit)
    event = env.events[-1]
    assert np.all(np.abs(event["after"]) <= TASK.force_limit)


def test_restart_mode_ends_the_overloaded_episode_and_starts_fresh_without_lppr():
    """on_overload='restart' (learning without LPPR): the overload is terminal with r_end = −1, and the
    next reset is a fresh start at zero spring force with no LPPR event."""
    from vcskill.env import PegInHoleEnv

    env = PegInHoleEnv(normalized=False, on_overload="restart")
    env.reset(seed=5, options={"angle_deg": 2.5})
    for _ in range(100):
        _, _, terminated, truncated, info = physical_step(env, dy=-1e-3, k=(4000.0, 4000.0, 200.0))
        if terminated or truncated:
            break
    assert info["overload"] and terminated and info["reward_terms"]["end"] == -1.0
    assert not env.recovery_pending
    _, info = env.reset()
    assert info["start"] == "fresh" and "lppr_event" not in info
    np.testing.assert_allclose(info["wrench"], 0.0, atol=1e-12)


# --- the stall escape (TaskConfig.stall_escape_after) ---------------------------------------------
class _PushThenStop:
    """Pushes at the step limit with a soft k_w until the tip is 3 mm in, then commands nothing: the
    deterministic stall of a learned policy in a misaligned hole (docs/search.md)."""

    def __init__(self, task):
        self.task = task

    def reset(self):
        pass

    def act(self, obs, info):
        deep = info.get("depth_mm", 0.0) > 3.0
        delta = [0.0, 0.0 if deep else -1e-3, 0.0]
        return normalize_action(np.array([*delta, 1500.0, 2500.0, 50.0]), self.task)  # not the escape's k


def _stalling_episode(after: int):
    from vcskill.rollout import Start, rollout

    task = TaskConfig(stall_escape_after=after, max_steps=40)
    env = PegInHoleEnv(task)
    steps = []
    out = rollout(env, _PushThenStop(task), Start(0.0, 0.0), seed=0, on_step=steps.append)
    return task, out, steps


def test_without_the_escape_a_policy_that_stops_pushing_inside_the_hole_times_out():
    _, out, steps = _stalling_episode(after=0)
    assert out.ending.value == "time out" and 3.0 < out.depth_mm < 5.0
    assert not any(s.info["stall_escape"] for s in steps)


def test_the_stall_escape_pushes_after_the_stalled_steps_at_the_step_limit_with_its_stiffness():
    from vcskill.safety import ESCAPE_STEPS, ESCAPE_STIFFNESS, STALL_SINK_MM

    task, out, steps = _stalling_episode(after=3)
    escaped = [s.t for s in steps if s.info["stall_escape"]]
    assert escaped, "the escape never acted"
    first = escaped[0]
    # the three steps before it are stalled ones: inside, the pose sinking less than STALL_SINK_MM
    for s in steps[first - 3:first]:
        sank_mm = -s.next_obs[task.dy_index] * task.obs_scale[task.dy_index] * 1e3
        assert s.info["depth_mm"] > 1.0 and sank_mm < STALL_SINK_MM
    assert escaped[:ESCAPE_STEPS] == list(range(first, first + ESCAPE_STEPS))
    for s in steps[first:first + ESCAPE_STEPS]:  # the executed command is the push, not the policy's nothing
        before = steps[s.t - 1].info["reference"]
        assert s.info["reference"][1] == pytest.approx(before[1] - task.step_limit[1], abs=1e-12)
        assert np.allclose(s.info["reference"][[0, 2]], before[[0, 2]], atol=1e-12)
        assert np.allclose(s.info["stiffness"], ESCAPE_STIFFNESS)
    assert out.depth_mm > 5.0  # the push got the peg deeper than the policy left it


def test_a_peg_resting_on_the_surface_beside_the_hole_is_not_a_stall():
    from vcskill.rollout import Start, rollout

    task = TaskConfig(stall_escape_after=1, max_steps=15, hole_offset_range_mm=3.0)
    steps = []
    rollout(PegInHoleEnv(task), _PushThenStop(task), Start(0.0, 2.5), seed=0, on_step=steps.append)
    assert max(s.info["depth_mm"] for s in steps) < 1.0
    assert not any(s.info["stall_escape"] for s in steps)


class _PushThenTurnAndStop(_PushThenStop):
    """As _PushThenStop, and turns the rotation reference 1° once the tip is 3 mm in, beyond what the walls
    let the peg turn (0.84° there): the reference then stays off the pose (a commanded moment)."""

    def reset(self):
        self.turned = False

    def act(self, obs, info):
        physical = denormalize_action(super().act(obs, info), self.task)
        if info.get("depth_mm", 0.0) > 3.0 and not self.turned:
            physical[2], self.turned = np.radians(1.0), True
        return normalize_action(physical, self.task)


def test_the_freed_escape_puts_the_rotation_reference_on_the_pose_and_pushes_as_the_plain_one():
    from vcskill.rollout import Start, rollout
    from vcskill.safety import ESCAPE_STIFFNESS

    task = TaskConfig(stall_escape_after=3, stall_escape_frees_rotation=True, max_steps=40)
    steps = []
    rollout(PegInHoleEnv(task), _PushThenTurnAndStop(task), Start(0.0, 0.0), seed=0, on_step=steps.append)
    escaped = [s for s in steps if s.info["stall_escape"]]
    assert escaped, "the escape never acted"
    first = escaped[0]
    before = steps[first.t - 1].info
    assert abs(np.degrees(before["reference"][2] - before["pose"][2])) > 0.1  # the learner left a moment
    for s in escaped:
        previous = steps[s.t - 1].info
        assert s.info["reference"][2] == pytest.approx(previous["pose"][2], abs=1e-12)  # w_d onto w
        assert s.info["reference"][0] == pytest.approx(previous["reference"][0], abs=1e-12)  # x_d kept
        assert s.info["reference"][1] == pytest.approx(previous["reference"][1] - task.step_limit[1], abs=1e-12)
        assert np.allclose(s.info["stiffness"], ESCAPE_STIFFNESS)


def test_the_freed_escape_moves_the_rotation_reference_at_most_a_step_limit():
    from vcskill.safety import StallEscape

    task = TaskConfig(stall_escape_after=3, stall_escape_frees_rotation=True)
    escape = StallEscape.for_task(task)
    escape.left = 2
    limit = task.step_limit[2]
    far = escape.physical_action(np.array([0.0, 0.0, 0.0]), np.array([5e-3, -1e-3, 3 * limit]))
    near = escape.physical_action(np.array([0.0, 0.0, 0.0]), np.array([5e-3, -1e-3, -0.5 * limit]))
    assert far[2] == pytest.approx(limit) and near[2] == pytest.approx(-0.5 * limit)
    assert far[0] == near[0] == 0.0 and far[1] == near[1] == -task.step_limit[1]
    assert np.allclose(StallEscape.for_task(TaskConfig(stall_escape_after=3)).physical_action(
        np.zeros(3), np.array([5e-3, -1e-3, 3 * limit]))[:3], [0.0, -task.step_limit[1], 0.0])  # the plain one


class _PressTurningFurther(_PushThenStop):
    """Down at the step limit with soft k_x and k_w, turning the rotation reference 0.11° further each step:
    what the cell preset's learner does from 3° (docs/search.md, "Session 19"). It enters tilted and stalls
    ~1.3 mm in, in two-point contact with ℓ/d ≈ 0.06 < μ (Whitney's wedging condition)."""

    def act(self, obs, info):
        return normalize_action(np.array([0.0, -1e-3, 0.002, 50.0, 1500.0, 5.0]), self.task)


@pytest.mark.parametrize("seed", [25, 29])  # hole axes −0.41° and −0.54°: 3.4° and 3.5° off the start's tilt
def test_a_peg_wedged_at_the_mouth_is_freed_by_turning_it_upright_not_by_following_its_pose(seed):
    from vcskill.rollout import Start, rollout

    ended, turns = {}, []
    for upright in (0.0, 1.5):
        task = TaskConfig(stall_escape_after=3, stall_escape_frees_rotation=True, hole_axis_deg=0.6,
                          stall_escape_upright_above_deg=upright, max_steps=40)
        steps = []
        ended[upright] = rollout(PegInHoleEnv(task), _PressTurningFurther(task), Start(3.0, 0.3), seed=seed,
                                 on_step=steps.append)
        assert ended[upright].reset_info["cell"]["hole_axis_deg"] < -0.4
        turns += [s.info["reference"][2] - steps[s.t - 1].info["reference"][2]
                  for s in steps if upright and s.info["stall_escape"]]
    assert ended[0.0].ending.name == "OVERLOAD" and ended[0.0].depth_mm < 2.0  # the wedge held to the limit
    assert ended[1.5].ending.name == "SUCCESS"
    assert turns and min(turns) == pytest.approx(-TaskConfig().step_limit[2])  # a full step towards upright


def test_the_upright_escape_turns_only_a_peg_tilted_past_its_threshold_and_keeps_the_yaw():
    from vcskill.safety import StallEscape

    limit = TaskConfig().step_limit[2]
    planar = StallEscape.for_task(TaskConfig(stall_escape_after=3, stall_escape_frees_rotation=True,
                                             stall_escape_upright_above_deg=1.5))
    planar.left = 3
    reference = np.array([0.0, 0.0, np.radians(3.0)])
    past = planar.physical_action(reference, np.array([0.0, 0.0, np.radians(1.6)]))
    within = planar.physical_action(reference, np.array([0.0, 0.0, np.radians(1.4)]))
    assert past[2] == pytest.approx(-limit)  # towards 0, a step limit at most
    assert within[2] == pytest.approx(np.radians(1.4 - 3.0))  # onto the pose
    spatial = StallEscape.for_task(TaskConfig(dofs="spatial", stall_escape_after=3, stall_escape_frees_rotation=True,
                                              stall_escape_upright_above_deg=1.5))
    spatial.left = 1
    pose = np.array([0.0, 0.0, 0.0, np.radians(1.2), 0.01, np.radians(1.2)])  # 1.7° of tilt, 0.01 rad of yaw
    reference = np.array([0.0, 0.0, 0.0, 0.03, 0.004, -0.01])
    push = spatial.physical_action(reference, pose)
    assert push[3] == pytest.approx(-0.03) and push[5] == pytest.approx(0.01)  # the tilt references onto 0
    assert push[4] == pytest.approx(0.006)  # the yaw's onto the pose


def test_the_upright_turn_is_of_the_freed_rotation_only():
    from vcskill.safety import StallEscape
    from vcskill.task import ConfigError

    plain = StallEscape.for_task(TaskConfig(stall_escape_after=3, stall_escape_upright_above_deg=1.5))
    plain.left = 1
    np.testing.assert_array_equal(plain.physical_action(np.zeros(3), np.array([0.0, 0.0, np.radians(3.0)])),
                                  plain.push)  # the rotation reference stays: nothing freed, nothing turned
    for bad in (-1.0, 90.0):
        with pytest.raises(ConfigError, match="stall_escape_upright_above_deg"):
            TaskConfig(stall_escape_frees_rotation=True, stall_escape_upright_above_deg=bad)
    with pytest.raises(ValueError, match="tilt DOFs"):
        StallEscape(3, TaskConfig().step_limit, np.ones(3), free=(), upright_above=0.02, tilt_dofs=(2,))


def test_an_escape_pickled_before_the_freed_rotation_resumes_with_the_plain_push():
    import pickle

    from vcskill.safety import StallEscape

    escape = StallEscape.for_task(TaskConfig(stall_escape_after=3))
    old = StallEscape.__new__(StallEscape)
    added_since = ("free", "step_limit", "upright_above", "tilt_dofs")  # sessions 18 and 19
    old.__dict__.update({k: v for k, v in escape.__dict__.items() if k not in added_since})
    old = pickle.loads(pickle.dumps(old))
    old.left = 1
    np.testing.assert_array_equal(old.physical_action(np.zeros(3), np.array([0.0, 0.0, 0.01])), escape.push)
    assert old.upright_above == 0.0


def test_stall_escape_after_must_be_a_non_negative_integer():
    from vcskill.task import ConfigError

    for bad in (-1, 2.5, True):
        with pytest.raises(ConfigError, match="stall_escape_after"):
            TaskConfig(stall_escape_after=bad)


def _pattern(escape, steps: int, overload_at: int | None = None) -> str:
    """'L' where the learner acts, 'E' where the escape does, for a peg that never sinks, 3 mm in."""
    out = []
    for t in range(steps):
        if escape.acting():
            escape.physical_action(np.zeros(3), np.zeros(3))
            out.append("E")
        else:
            out.append("L")
        escape.observe(3.0, 0.0, lppr_active=False, overload=t == overload_at)
    return "".join(out)


def test_after_a_push_that_did_not_help_the_learner_gets_its_steps_back():
    from vcskill.safety import ESCAPE_STEPS, StallEscape

    escape = StallEscape.for_task(TaskConfig(stall_escape_after=3))
    assert _pattern(escape, 19) == "LLL" + "E" * ESCAPE_STEPS + "LLL" + "E" * ESCAPE_STEPS + "LLL"


def test_an_overload_ends_the_push():
    from vcskill.safety import StallEscape

    escape = StallEscape.for_task(TaskConfig(stall_escape_after=3))
    assert _pattern(escape, 12, overload_at=4) == "LLLEE" + "LLL" + "EEEE"  # the step after the overload: L


def test_the_escape_push_stays_within_the_task_stiffness_limits():
    from vcskill.safety import StallEscape

    task = TaskConfig(stall_escape_after=3, max_stiffness_xy_N_per_m=1500.0, max_stiffness_w_Nm_per_rad=2.0)
    push = StallEscape.for_task(task).push
    assert np.allclose(push[3:], [1000.0, 1500.0, 2.0]) and push[1] == -task.step_limit[1]
