"""Physics of the simulated cell against quasi-static theory (DESIGN.md "Physics notes").

Each test states the numbers it checks in its assertion messages.
"""

import math

import numpy as np
import pytest
from tests.conftest import physical_step

from vcskill.env import PegInHoleEnv
from vcskill.experiments.baselines import PurePushController, RecoveryHeuristic
from vcskill.rollout import Start, rollout
from vcskill.task import TaskConfig


def test_aligned_peg_with_offset_inside_fillet_inserts():
    env = PegInHoleEnv()
    for offset in (-0.4, 0.25, 0.4):  # fillet is 0.5 mm
        r = rollout(env, PurePushController(env.task, step_mm=1.0), Start(0.0, offset), seed=0)
        assert r.success and r.steps <= 40, f"offset {offset} mm: {r.ending.value} in {r.steps} steps"


def test_tilted_stiff_push_wedges():
    env = PegInHoleEnv()
    push = PurePushController(env.task, stiffness=(1000.0, 2000.0, 200.0))
    r = rollout(env, push, Start(3.0, 0.0), seed=0)
    assert r.overload and not r.success
    depth = r.first_overload_depth_mm
    assert depth < 5.0, f"wedged at {depth:.2f} mm, expected < 5"


def test_soft_rotation_self_aligns_at_3_degrees():
    env = PegInHoleEnv()
    push = PurePushController(env.task, stiffness=(1000.0, 2000.0, 5.0))
    for angle in (-3.0, 3.0):
        r = rollout(env, push, Start(angle, 0.2), seed=0)
        assert r.success, f"k_w = 5 at {angle}° should self-align and insert"


def test_pure_push_cannot_enter_at_6_degrees():
    # above acos(d/D) ≈ 3.4° the tilted peg bridges the mouth
    env = PegInHoleEnv()
    for kw in (5.0, 200.0):
        r = rollout(env, PurePushController(env.task, stiffness=(1000.0, 2000.0, kw)), Start(6.0, 0.0), seed=0)
        assert not r.success and r.depth_mm < 3.0, f"k_w {kw}: depth {r.depth_mm:.2f} mm, expected < 3"


@pytest.mark.parametrize("angle", [3.0, 6.0, -9.0, 9.0])
def test_recovery_heuristic_inserts(angle):
    env = PegInHoleEnv()
    r = rollout(env, RecoveryHeuristic(env.task), Start(angle, 0.3), seed=0)
    assert r.success, f"{angle}°: {r.ending.value} after {r.steps} steps"


def test_free_space_follows_reference(physical_env):
    env = physical_env
    env.reset(seed=0, options={"angle_deg": 1.0, "offset_mm": 0.0})
    robot = env.unwrapped.robot
    for dx, dy, dw in [(1e-3, 1e-3, 0.02), (-0.5e-3, 0.8e-3, -0.03), (0.2e-3, 0.5e-3, 0.01)]:
        obs, *_ = physical_step(env, dx, dy, dw, k=(500.0, 800.0, 20.0))
        # e = 0 to the settle accuracy (< 5 µm, 0.5 % of a step)
        np.testing.assert_allclose(robot.pose, robot.reference, atol=5e-6, err_msg="e = 0 in free space")
        np.testing.assert_allclose(obs[3:6], 0, atol=2e-3, err_msg="f = 0 in free space")


def _push_to_floor(env, force_y):
    """Push the aligned peg onto the hole floor until the spring presses with ``force_y``."""
    env.reset(seed=0, options={"angle_deg": 0.0, "offset_mm": 0.0})
    k = (1000.0, 4000.0, 50.0)
    for _ in range(60):
        obs, _, terminated, _, info = physical_step(env, dy=-1e-3, k=k)
        if info["depth_mm"] > 35.9:
            break
    robot = env.unwrapped.robot
    # floor reached: lower the reference (≤ 1 mm a step) until the spring pushes with force_y
    target = robot.pose[1] - force_y / k[1]
    for _ in range(20):
        obs, _, _, _, info = physical_step(env, dy=max(target - robot.reference[1], -1e-3), k=k)
        if abs(target - robot.reference[1]) < 1e-9:
            break
    return obs, info


def test_settled_penetration_and_wrench_balance():
    # success never ends the episode here (ξ > 1 is impossible), so the peg can rest on the floor
    env = PegInHoleEnv(TaskConfig(success_depth_fraction=1.0), normalized=False)
    obs, info = _push_to_floor(env, 38.0)
    assert abs(info["wrench"][1] + 38.0) < 0.5, f"f_y = {info['wrench'][1]:.2f} N, expected −38"
    assert info["penetration_um"] < 20.0, f"penetration {info['penetration_um']:.1f} µm at 38 N, expected < 20"
    robot = env.unwrapped.robot
    balance = robot.sensed_wrench() + robot.contact_wrench()
    assert np.max(np.abs(balance)) < 0.1, f"|K e + contact wrench| = {np.max(np.abs(balance)):.3f}, expected < 0.1 N"


def test_start_places_the_tip_with_a_compliance_centre_offset():
    """With the hinge c above the tip, the tip (not qpos) starts on the axis, the start gap above the mouth."""
    import math

    from vcskill.env import start_height

    task = TaskConfig(compliance_center_mm=50.0)
    env = PegInHoleEnv(task)
    for angle in (-6.0, 0.0, 6.0):
        env.reset(seed=0, options={"angle_deg": angle, "offset_mm": 0.0})
        tip = env.unwrapped.robot.tip_position
        expected_y = start_height(task, math.radians(angle)) + task.start_gap_mm * 1e-3
        np.testing.assert_allclose(tip, [0.0, expected_y], atol=1e-9, err_msg=f"{angle}°")


def test_a_bridged_peg_that_chattered_at_1ms_settles():
    """The pure MPC from 6° bridges the mouth; at the 1 ms step one of its steps chattered in a limit
    cycle for the whole 2000-substep budget (residual 3.7 N: "did not settle"). The finer step
    taken after settle_refine_after resolves it: no step fails, and every settled step is in
    quasi-static equilibrium."""
    from vcskill.experiments.baselines import MPCController
    from vcskill.sim import PhysicsConfig

    env = PegInHoleEnv()
    steps = []
    outcome = rollout(env, MPCController(env.task), Start(6.0, 0.2863194711504502), on_step=steps.append)
    assert outcome.ending.value != "sim error", steps[-1].info["sim_error"]
    refined = [s.info for s in steps if s.info["substeps"] > env.unwrapped.robot.physics.settle_refine_after]
    assert refined, "this start needs the finer step at least once"
    assert all(i["settled"] and i["residual"] < 0.03 for i in refined), [(i["settled"], i["residual"]) for i in refined]
    assert env.unwrapped.robot.model.opt.timestep == PhysicsConfig().timestep  # restored after the step


def test_refinement_leaves_steps_that_settle_in_time_unchanged():
    """A step that settles before settle_refine_after is bit for bit what it was without refinement."""
    from vcskill.sim import PhysicsConfig

    poses = []
    for physics in (PhysicsConfig(), PhysicsConfig(settle_refine_after=10**9)):
        env = PegInHoleEnv(physics=physics, normalized=False)
        env.reset(seed=0, options={"angle_deg": 2.0, "offset_mm": 0.1})
        trace = []
        for dy in (1e-3, -1e-3, -1e-3, -1e-3, -1e-3):
            _, _, _, _, info = physical_step(env, dy=dy, k=(1000.0, 2000.0, 5.0))
            assert info["substeps"] < physics.settle_refine_after or physics.settle_refine_after > 10**8
            trace.append(info["pose"])
        poses.append(np.array(trace))
    assert np.array_equal(poses[0], poses[1])


@pytest.mark.parametrize("angle", [-6.0, 6.0])
def test_reference_on_the_axis_start_rotates_the_peg_upright(angle):
    """start_reference='axis' (the paper's "initial angle error e_w" read literally): the first
    observation shows e_w = −tilt, and a soft constant push rotates the peg onto the axis in free
    space and inserts, where from the 'pose' start it bridges the mouth (acos(d/D) = 3.4°)."""
    import math

    task = TaskConfig(start_reference="axis")
    env = PegInHoleEnv(task, normalized=False)
    obs, _ = env.reset(seed=0, options={"angle_deg": angle, "offset_mm": 0.2})
    assert obs[2] == pytest.approx(-math.radians(angle), abs=1e-12)
    assert rollout(PegInHoleEnv(task), PurePushController(task), Start(angle, 0.2)).success
    assert not rollout(PegInHoleEnv(), PurePushController(TaskConfig()), Start(angle, 0.2)).success


# A learned policy's episode from 3° (MGE, evaluation seed 3, a Table II start): with k_x ≈ k_w ≈ 0
# its last step creeps for longer than the 2 s budget and used to end with "did not settle".
_CREEPING_ACTIONS = [
    [0.0, -0.999135494, 0.0, -0.996557951, -0.315619856, -0.9993487],
    [0.0, -0.999979436, 0.0, -0.999838829, -0.20385924, -0.999983847],
    [0.0208304729, -0.99998188, 0.205293268, -0.999853969, -0.181620494, -0.999985874],
    [-0.0891197473, -0.999834299, -0.128907114, -0.999086499, -0.216676563, -0.999873519],
    [-0.0191378705, -0.999648094, -0.0329668932, -0.998297691, -0.187724233, -0.999742508],
    [-0.00344659016, -0.999767542, -0.00719231879, -0.998760998, -0.118390128, -0.99983114],
    [-0.000181343406, -0.999856472, -0.00178986136, -0.999144018, -0.0271537919, -0.999896467],
    [0.000500045717, -0.999916553, -0.000640772283, -0.999433994, 0.0857648477, -0.999940038],
    [0.000428114086, -0.999956131, -0.000848822296, -0.999656975, 0.204507098, -0.999968767],
    [0.000701960176, -0.999978185, -0.000387251377, -0.999800324, 0.330308855, -0.999984503],
    [-0.100941859, -1.0, -0.946142435, -0.99999994, -0.230289608, -1.0],
]


def _replay(physics, angle_deg: float, offset_mm: float, actions) -> tuple[PegInHoleEnv, list[dict]]:
    """The env and every step's info of a recorded episode (normalized actions) from a fresh start."""
    env = PegInHoleEnv(physics=physics)
    env.reset(seed=0, options={"angle_deg": angle_deg, "offset_mm": offset_mm})
    return env, [env.step(np.asarray(a, dtype=np.float32))[4] for a in actions]


def test_a_creeping_compliant_step_gets_its_rescue_budget():
    """The step out of equilibrium at the end of its budget (residual 0.77 N > 0.5 N) continues for
    settle_rescue_substeps and reaches equilibrium; without the rescue it is a simulation error."""
    from vcskill.sim import PhysicsConfig

    ends = {}
    for rescue in (0, PhysicsConfig().settle_rescue_substeps):
        _, infos = _replay(PhysicsConfig(settle_rescue_substeps=rescue), 3.0, -0.254007290712871, _CREEPING_ACTIONS)
        ends[rescue] = infos[-1]
    assert ends[0]["sim_error"] and ends[0]["residual"] > 0.5
    rescued = ends[PhysicsConfig().settle_rescue_substeps]
    assert rescued["sim_error"] is None and rescued["residual"] < 1e-3, rescued["residual"]


# A learned policy's Table II episode from +5° (DDPG, evaluation seed 6, hole offset −0.278 mm):
# pushed down hard (k_y ≈ 4000 N/m) with a soft hinge, the bridged peg tips over the wall's edge in
# its last step; at the 1 ms step the contact fell into a limit cycle that the refinement never left.
_TIPPING_ACTIONS = [
    [0.0, -0.9906652569770813, 0.0, -0.9897170662879944, 0.9830352663993835, -0.9745752811431885],
    [0.0, -0.9947819709777832, 0.0, -0.9939613938331604, 0.9908628463745117, -0.9779809713363647],
    [0.0, -0.9951255321502686, 0.0, -0.9943331480026245, 0.9913804531097412, -0.9790984392166138],
    [-0.029956817626953125, -0.994455099105835, 0.06599383056163788, -0.9935705661773682, 0.9900157451629639,
     -0.9796454906463623],
    [-0.021580427885055542, -0.9943323731422424, 0.054314061999320984, -0.9937208294868469, 0.988939642906189,
     -0.9831075072288513],
    [-0.015729203820228577, -0.9955428838729858, 0.04174885153770447, -0.9950053691864014, 0.990949273109436,
     -0.9861409664154053],
    [-0.012489527463912964, -0.996518075466156, 0.03404056280851364, -0.9960613250732422, 0.9926081895828247,
     -0.9887410402297974],
    [-0.016658127307891846, -0.9973331093788147, 0.04960382729768753, -0.9969462752342224, 0.994057834148407,
     -0.9909679889678955],
    [-0.029623061418533325, -0.9980096817016602, 0.07371772825717926, -0.9976651668548584, 0.9952672123908997,
     -0.9928270578384399],
    [-0.04955156147480011, -0.9985671043395996, 0.10977031290531158, -0.998275637626648, 0.9963050484657288,
     -0.9944177865982056],
    [-0.07407526671886444, -0.9990495443344116, 0.1543046534061432, -0.9988185167312622, 0.9972789287567139,
     -0.9958587884902954],
]


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_a_step_that_would_fail_is_run_again_at_a_finer_step(sign):
    """The last step of the tipping episode ends out of equilibrium after its budget and rescue
    (residual ≈ 28 N) without the retry; run again from its start at timestep/4 it follows the peg
    over the edge: in equilibrium (residual < 0.5 N), tilted past the 15° workspace bound — the
    episode ends out of the workspace, the physical outcome, not a simulation error. Every earlier
    step settled and is bit for bit the same with and without the retry. Mirror start: same story."""
    from vcskill.agents.symmetry import ACT_SIGN
    from vcskill.sim import PhysicsConfig

    actions = np.array(_TIPPING_ACTIONS, dtype=np.float32) * (ACT_SIGN if sign < 0 else 1.0)  # mirrored
    runs = {}
    for factor in (1, PhysicsConfig().settle_retry_factor):
        env, runs[factor] = _replay(PhysicsConfig(settle_retry_factor=factor), sign * 5.0,
                                    -sign * 0.2781242614199082, actions)
    failed, retried = runs[1][-1], runs[PhysicsConfig().settle_retry_factor][-1]
    assert failed["sim_error"] and failed["residual"] > 10.0, failed["residual"]
    assert retried["sim_error"] is None and retried["residual"] < 0.5, retried["residual"]
    assert retried["retried"] and not failed["retried"] and retried["substeps"] > failed["substeps"]
    assert retried["out_of_workspace"] and abs(math.degrees(retried["pose"][2])) > 15.0
    assert env.unwrapped.robot.model.opt.timestep == PhysicsConfig().timestep  # restored after the retry
    for before, after in zip(runs[1][:-1], runs[PhysicsConfig().settle_retry_factor][:-1], strict=True):
        assert np.array_equal(before["pose"], after["pose"]) and before["substeps"] == after["substeps"]
