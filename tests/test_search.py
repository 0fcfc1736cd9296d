"""Finding a hole that is off (issue 20): the spiral search baseline, MGE's search guide and the
success-against-offset experiment. Deterministic episodes at the nominal friction 0.2."""

import numpy as np
import pytest

from vcskill.agents.mge import MPCGuide, UprightGuide, make_guide
from vcskill.agents.search import SearchGuide, SpiralSweep
from vcskill.env import PegInHoleEnv
from vcskill.experiments.baselines import GuideController, make_baseline
from vcskill.rollout import Start, rollout
from vcskill.task import TaskConfig, denormalize_action, extra_obs_index

#: Far offsets at both tilt signs and upright: the mirror pairs (±θ, ±o) of the task's symmetry.
FAR_STARTS = [Start(angle, offset) for offset in (-2.0, 2.0) for angle in (-3.0, 0.0, 3.0)]


def _search_sequence(task):
    """MGE's guide with the search guide, as make_guide builds it (constant η: the noise-free MPC)."""
    guide = make_guide(task, eta="constant", search=True)
    return guide, guide.guides[0]


def test_make_guide_puts_the_search_guide_before_the_mpc_and_keeps_the_default():
    task = TaskConfig()
    assert type(make_guide(task)) is MPCGuide  # the default: the MPC alone, as before
    assert [type(g) for g in make_guide(TaskConfig(observe_tilt=True), upright_above_deg=3).guides] == \
        [UprightGuide, MPCGuide]
    assert [type(g) for g in make_guide(task, search=True).guides] == [SearchGuide, MPCGuide]
    assert [type(g) for g in make_guide(TaskConfig(observe_tilt=True), upright_above_deg=3, search=True).guides] \
        == [UprightGuide, SearchGuide, MPCGuide]


def test_the_spiral_sweep_turns_at_growing_alternating_points():
    sweep = SpiralSweep(leg=0.5e-3, speed=0.5e-3, lead=10e-3, max_step=1e-3)
    position, turns = 0.0, []
    for _ in range(40):  # a peg that follows its reference exactly (e_x = 0)
        turns.append(sweep.turning_point(position))
        position += sweep.step(position, 0.0)
    assert list(dict.fromkeys(np.round(np.array(turns) * 1e3, 9))) == [0.5, -1.0, 1.5, -2.0, 2.5, -3.0, 3.5]


@pytest.mark.parametrize("name", ["spiral", "search guide + MPC"])
def test_search_inserts_from_two_millimetres_off_at_both_tilts(name):
    """±2 mm is four times the training range: the peg lands on the table beside the hole (the guide
    handles), is swept over the opening and inserts, from ±3° and upright (~2 s per controller)."""
    env = PegInHoleEnv(TaskConfig())
    controller = make_baseline(name, env.task)
    for start in FAR_STARTS:
        outcome = rollout(env, controller, start)
        assert outcome.success, (name, start, outcome.ending, outcome.steps)
    # without a search the same cell is not solved: the MPC alone does not find the hole 2 mm off
    mpc = make_baseline("pure MPC (KLMF)", env.task)
    assert not any(rollout(env, mpc, Start(0.0, offset)).success for offset in (-2.0, 2.0))


def test_the_guide_is_memoryless_so_its_demonstrations_are_a_policy():
    """The search guide's answer to an observation does not depend on the observations before it:
    the same states, replayed to a fresh guide one at a time and in reverse, get the same actions
    (the property that lets the actor clone it; docs/search.md, "Learning the search")."""
    env = PegInHoleEnv(TaskConfig())
    guide, search = _search_sequence(env.task)
    seen = []

    class Logged(GuideController):
        def act(self, obs, info):
            seen.append((np.asarray(obs).copy(), search.handles(obs), search.act(obs)))
            return super().act(obs, info)

    outcome = rollout(env, Logged(guide), Start(-3.0, 2.0))
    assert outcome.success and sum(h for _, h, _ in seen) >= 2  # it searched
    for obs, handled, action in reversed(seen):
        fresh = SearchGuide(env.task)
        assert fresh.handles(obs) == handled and np.array_equal(fresh.act(obs), action)


def test_the_guide_hands_over_once_the_tip_is_inside_and_keeps_out_of_r_fitting():
    """Beside the hole a tilted peg's tip is already below the mouth (ξ > 0), so the guide hands over
    only once the tip is deeper than a peg resting beside the hole can reach (1 mm); the MPC's
    R_fitting gets the transitions the MPC acted in, none of the search's."""
    task = TaskConfig()
    env = PegInHoleEnv(task)
    guide, search = _search_sequence(task)
    mpc = guide.guides[-1]
    fed, log = [], []
    mpc_observe = mpc.observe

    def observe(s, a, s_next):
        fed.append(np.asarray(s).copy())
        mpc_observe(s, a, s_next)

    mpc.observe = observe

    class Logged(GuideController):
        def act(self, obs, info):
            action = super().act(obs, info)
            log.append((np.asarray(obs).copy(), search.handles(obs), float(obs[12]) * task.hole_depth_mm))
            return action

    outcome = rollout(env, Logged(guide), Start(3.0, -1.5))
    assert outcome.success
    handled = np.array([h for _, h, _ in log])
    depth = np.array([d for *_, d in log])
    assert handled.any() and not handled[depth > 1.0].any()
    assert (depth[handled] > 0).any()  # the tilted peg on the edge: ξ > 0 outside the hole
    first_inside = int(np.argmax(depth > 1.0))
    assert handled[first_inside - 1] and not handled[first_inside:].any()  # handed over for good
    mpc_states = [obs for obs, h, _ in log[:-1] if not h]  # the last step's transition is never fed
    assert len(fed) == len(mpc_states) and all(np.array_equal(a, b) for a, b in zip(fed, mpc_states, strict=True))


@pytest.mark.parametrize("angle", [-3.0, 0.0, 3.0])
def test_the_spring_moment_points_to_the_hole_while_the_guide_searches(angle):
    """Resting on the edge beside the hole, sign(m_w) is the side of the hole (DESIGN.md): in every
    state the guide handles, from both offsets, it leads the reference towards the hole."""
    task = TaskConfig()
    env = PegInHoleEnv(task)
    guide, search = _search_sequence(task)
    for offset in (-1.5, 1.5):
        obs, _ = env.reset(options={"angle_deg": angle, "offset_mm": offset})
        guide.reset()
        handled = 0
        for _ in range(40):
            if search.handles(obs):
                handled += 1
                assert np.sign(obs[5]) == np.sign(offset), (offset, handled)
                assert np.sign(denormalize_action(search.act(obs), task)[0] + 0.0) in (0.0, np.sign(offset))
            obs, _, terminated, truncated, _ = env.step(guide.act(obs))
            if terminated or truncated:
                break
        assert handled >= 2


def test_search_guide_labels_where_it_handles_like_the_upright_guide():
    task = TaskConfig()
    search = SearchGuide(task)
    in_air = np.zeros(13, dtype=np.float32)
    assert not search.handles(in_air) and search.label(in_air) is None
    pressed = in_air.copy()
    pressed[4] = -3.0 / task.force_limit[1]  # f_y = −3 N
    pressed[5] = 0.02 / task.force_limit[2]  # m_w > 0: the hole lies towards +x
    label = search.label(pressed)
    assert label is not None and np.allclose(label, search.act(pressed))
    physical = denormalize_action(label, task)
    assert physical[0] == pytest.approx(1.2 * 2.0 / 1000.0 if 2.4e-3 <= task.step_limit[0] else task.step_limit[0])
    assert physical[1] == pytest.approx(-2.0 / 2000.0) and physical[2] == 0  # press 2 N; the rotation stays
    towards_minus = pressed.copy()
    towards_minus[5] = -pressed[5]
    assert denormalize_action(search.label(towards_minus), task)[0] < 0
    inside = pressed.copy()
    inside[12] = 2.0 / task.hole_depth_mm
    assert search.label(inside) is None
    stalled = in_air.copy()  # k_y = 0: no force, but the reference 0.5 mm below a pose that does not sink
    stalled[1] = -0.5e-3 / task.deviation_scale[1]
    assert search.handles(stalled)
    sinking = stalled.copy()  # the same, but the pose went down 0.5 mm in the last step: free space
    sinking[10] = -0.5e-3 / task.step_limit[1]
    assert not search.handles(sinking)
    with pytest.raises(ValueError, match="pressed_N"):
        SearchGuide(task, press_N=1.0, pressed_N=1.0)


def test_offset_trials_write_the_table_and_plot(tmp_path):
    import csv

    from vcskill.experiments.offsets import CSV_FIELDS, offset_trials, success_table, write_offset_results

    rows = offset_trials("spiral", offsets=[-1.0, 0.0], angles=[0.0], friction=0.6)
    rows += offset_trials(lambda task: make_baseline("constant-stiffness push", task), offsets=[-1.0, 0.0],
                          angles=[0.0], label="push")
    assert [(r["controller"], r["friction"], r["offset_mm"], r["success"]) for r in rows] == [
        ("spiral", 0.6, -1.0, True), ("spiral", 0.6, 0.0, True), ("push", 0.2, -1.0, False), ("push", 0.2, 0.0, True)]
    paths = write_offset_results(rows, tmp_path)
    with open(paths["csv"]) as handle:
        read = list(csv.DictReader(handle))
    assert tuple(read[0]) == CSV_FIELDS and len(read) == 4 and paths["png"].stat().st_size > 0
    assert "| spiral | 0.6 | 1/1 | 1/1 | 2/2 |" in success_table(rows)
    with pytest.raises(ValueError, match="neither a baseline"):
        offset_trials("no such controller")


@pytest.mark.parametrize("seed", [3, 4])  # env seeds whose drawn hole axis is −0.83° and +0.89°
def test_an_upright_guide_that_stands_down_inside_follows_a_misaligned_hole(seed):
    """A hole tilted ~0.9° against the robot: a peg held upright in the robot's frame jams in it (0.9° over
    a few mm of depth is far more than the 0.04 mm clearance); standing down below 6 mm lets the walls set
    the axis, and the peg goes in."""
    task = TaskConfig(hole_axis_deg=1.0, observe_tilt=True, observe_position=True)
    endings = {}
    for until in (0.0, 6.0):
        guide = make_guide(task, eta="constant", upright_above_deg=0.5, search=True, upright_until_depth_mm=until)
        out = rollout(PegInHoleEnv(task), GuideController(guide), Start(0.0, 0.0), seed=seed)
        endings[until] = out.ending.value
        assert abs(out.reset_info["cell"]["hole_axis_deg"]) > 0.8
    assert endings == {0.0: "time out", 6.0: "success"}
    upright = make_guide(task, upright_above_deg=0.5, upright_until_depth_mm=6.0).guides[0]
    obs = np.zeros(task.obs_dim)
    obs[extra_obs_index(task, "tilt")] = np.radians(1.0) / task.tilt_scale  # tilted 1°: beyond 0.5°
    assert upright.handles(obs)
    obs[task.xi_index] = 6.5 / task.hole_depth_mm
    assert not upright.handles(obs)


def test_the_stand_down_depth_needs_the_upright_guide():
    from vcskill.agents.config import TrainConfig
    from vcskill.task import ConfigError

    with pytest.raises(ConfigError, match="upright_until_depth_mm"):
        TrainConfig.from_dict({"method": "mge", "guide": {"upright_until_depth_mm": 6.0}})
    assert TrainConfig.from_preset("cell", {"method": "mge"}).guide.upright_until_depth_mm == 6.0
