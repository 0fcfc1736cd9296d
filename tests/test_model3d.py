"""The two 3D cells (issue 21 item 2; docs/cells3d.md): geometry against analytic oracles, the 6-DOF spring
law, Whitney's wedging carried from the planar cell, and the DOF-generic controller against the planar one.

Geometry is probed with MuJoCo's own collision detection (bisection on the placement, probes3d.free_play);
the oracles are the clearance, the analytic support of the filleted pegs and the planar analysis
(vcskill.sim.statics) in the vertical plane of a tilt.
"""

import math
import re

import mujoco
import numpy as np
import pytest

from vcskill.sim import probes3d as p3
from vcskill.sim import statics as st
from vcskill.sim.model import PhysicsConfig, build_model
from vcskill.sim.model3d import (
    _ONLY_SIDE,
    _PAIRED,
    _SIDE,
    DOFS,
    PLANE_OFF_MARGIN,
    Cell3D,
    build_mjcf3d,
    build_model3d,
    plane_geoms,
    plane_pairs,
)
from vcskill.sim.robot import StiffnessRobot
from vcskill.sim.robot3d import StiffnessRobot3D, StiffnessRobotN, angles_from_matrix, hinge_axes, rotation_matrix
from vcskill.task import TaskConfig

TASK = TaskConfig()
G = st.Geometry.of(TASK)
HALF_CLEARANCE = (G.D - G.d) / 2  # 20 µm
SQUARE, ROUND = Cell3D("square"), Cell3D("round")
MESHED = Cell3D("round", round_peg="capsule+mesh")
CELLS = {"square": SQUARE, "round": ROUND, "round-mesh": MESHED}
TOLERANCE = {"square": 0.01e-6, "round": 0.01e-6, "round-mesh": 0.6e-6}
"""Geometric tolerance per construction: the square's primitives and the default round peg's capsule and
inflated cylinders are exact; the meshes of "capsule+mesh" have facets (±0.43 µm, vertices raised by half
the sag of 256 sides) and a fillet of 16 chords (0.6 µm sag)."""
DIRECTIONS = (np.arange(37) + 0.31) * 2 * math.pi / 37
"""37 lateral directions, none on a wall's middle or joint (plus the exact ones where it matters)."""


def _model(cell):
    model = build_model3d(TASK, cell)
    return model, mujoco.MjData(model)


# --- geometry ----------------------------------------------------------------------------------------
@pytest.mark.parametrize("depth", [1e-3, 18e-3, 35e-3])
def test_square_free_play_is_the_clearance(depth):
    """The upright square peg moves ±20 µm across each pair of walls: along a direction e the free play
    is 20 µm / max(|e_x|, |e_z|) (the centre's free region is a 40 µm square), within 0.01 µm."""
    model, data = _model(SQUARE)
    pose = np.array([0.0, -depth, 0, 0, 0, 0])
    for phi in np.concatenate([DIRECTIONS, [0.0, math.pi / 2, math.pi / 4]]):
        e = p3.horizontal(phi)
        play = p3.free_play(model, data, pose, e) * max(abs(e[0]), abs(e[2]))
        assert play == pytest.approx(HALF_CLEARANCE, abs=0.01e-6), f"phi {phi:.3f}"


@pytest.mark.parametrize("cell", ["round", "round-mesh"])
@pytest.mark.parametrize("depth", [1e-3, 18e-3, 35e-3])
def test_round_free_play_is_the_clearance_in_every_direction(depth, cell):
    """The upright round peg's free play is 20 µm within 2 µm in 37 + 2 directions (issue 21): the polygon's
    20 µm / cos δ, δ the angle to the nearest wall's middle (at most 0.1 µm more at N = 32), within the
    construction's tolerance (the mesh's facets: 0.43 µm)."""
    model, data = _model(CELLS[cell])
    pose = np.array([0.0, -depth, 0, 0, 0, 0])
    N = ROUND.hole_segments
    for phi in np.concatenate([DIRECTIONS, [0.0, math.pi / N]]):
        play = p3.free_play(model, data, pose, p3.horizontal(phi))
        delta = abs((phi + math.pi / N) % (2 * math.pi / N) - math.pi / N)
        assert abs(play - HALF_CLEARANCE) < 2e-6
        assert play == pytest.approx(HALF_CLEARANCE / math.cos(delta), abs=TOLERANCE[cell]), f"phi {phi:.3f}"


@pytest.mark.parametrize("cell", ["square", "round", "round-mesh"])
def test_fillet_geometry_matches_the_analytic_peg(cell):
    """Lowered onto the flat table beside the hole at tilts 0–75° in 7 directions, the peg first touches it
    at the height of its analytic lowest point (the fillet, 0.5 mm, on the bottom edges), within the
    construction's tolerance."""
    shape = CELLS[cell].shape
    model, data = _model(CELLS[cell])
    down = np.array([0.0, -1.0, 0.0])
    for tilt_deg in (0.0, 1.0, 5.0, 15.0, 45.0, 75.0):
        for phi in DIRECTIONS[::5]:
            angles = p3.tilt_angles(math.radians(tilt_deg), phi)
            tip = np.array([70e-3, 25e-3, 0.0])
            drop = p3.free_play(model, data, np.concatenate([tip, angles]), down, reach=40e-3)
            lowest = -p3.peg_support(TASK, shape, tip, angles, down)
            assert drop == pytest.approx(lowest, abs=TOLERANCE[cell]), f"tilt {tilt_deg}°, phi {phi:.3f}"


@pytest.mark.parametrize("cell", ["square", "round", "round-mesh"])
def test_fillet_rests_on_the_rounded_edge_where_the_planar_analysis_puts_it(cell):
    """An upright peg lowered with overhang h past a wall's middle touches the edge (ρ = 0.1 mm) with its fillet
    at the tip height of the planar analysis, statics.fillet_edge_tip, within the construction's tolerance
    (a radial error ε of the peg's surface moves the resting height by ε·tan φ, φ the contact normal's angle
    from vertical: 66° at h = 0.05 mm)."""
    shape = CELLS[cell].shape
    model, data = _model(CELLS[cell])
    walls = (0.0, math.pi / 2, math.pi) if shape == "square" else (0.0, 2 * math.pi * 5 / ROUND.hole_segments)
    for phi in walls:
        for h in (0.05e-3, 0.3e-3, 0.55e-3):
            x, y = st.fillet_edge_tip(G, h)
            start = np.concatenate([x * p3.horizontal(phi) + [0.0, 1e-3, 0.0], np.zeros(3)])
            drop = p3.free_play(model, data, start, np.array([0.0, -1.0, 0.0]), reach=3e-3)
            tol = TOLERANCE[cell] * (1 + math.tan(st.fillet_edge_angle(h, G.fillet, G.edge)))
            assert 1e-3 - drop == pytest.approx(y, abs=tol), f"phi {phi:.3f}, h {h * 1e3} mm"


def test_round_hole_is_closed_and_planes_start_switched_off():
    """No way down beside the walls: a peg lowered anywhere on the table within 30 mm of the axis (outside
    the hole) rests on its top; the wall planes are compiled but off in a fresh model."""
    model, data = _model(ROUND)
    assert len(plane_geoms(model)) == ROUND.hole_segments
    assert np.all(model.geom_conaffinity[plane_geoms(model)] == 0)
    planes = plane_pairs(model)
    assert len(planes) == ROUND.hole_segments and np.all(model.pair_margin[planes] == PLANE_OFF_MARGIN)
    down = np.array([0.0, -1.0, 0.0])
    for radius in (12.2e-3, 14e-3, 17e-3, 24e-3, 30e-3):
        for phi in DIRECTIONS[::4]:
            tip = radius * p3.horizontal(phi) + np.array([0.0, 2e-3, 0.0])
            if radius - G.d / 2 < G.D / 2 + G.edge:  # partly over the hole: it must still be held up
                continue
            drop = p3.free_play(model, data, np.concatenate([tip, np.zeros(3)]), down, reach=5e-3)
            assert drop == pytest.approx(2e-3, abs=0.01e-6), f"r {radius * 1e3} mm, phi {phi:.2f}"


def _dynamic_twin(cell: Cell3D) -> mujoco.MjModel:
    """The same round cell with its explicit pairs replaced by the dynamic collisions they stand for (the edges
    with the side and the collar by contype/conaffinity; the planes off)."""
    mjcf = re.sub(r"\s*<pair [^>]*/>", "", build_mjcf3d(TASK, cell))
    for name, bits in (("edge_", _ONLY_SIDE), ("peg_body", _SIDE), ("peg_collar", _SIDE)):
        mjcf = re.sub(rf'(<geom name="{name}[^>]*?){_PAIRED}', rf"\1{bits}", mjcf)
    return mujoco.MjModel.from_xml_string(mjcf)


def _contacts(model, data) -> list[tuple]:
    """Every contact as (geom names, dist, includemargin, position, normal, friction, solref, solimp), sorted."""
    out = []
    for c in data.contact[: data.ncon]:
        names = tuple(sorted(model.geom(int(g)).name for g in c.geom))
        out.append((names, c.dist, c.includemargin, *c.pos, *c.frame[:3], *c.friction, *c.solref, *c.solimp))
    return sorted(out)


@pytest.mark.parametrize("cell", ["round", "round-mesh"])
def test_round_pairs_are_the_dynamic_contacts(cell):
    """The round cell's explicit pairs (edges × side and collar) give exactly the contacts MuJoCo's dynamic
    collisions give for the same geoms (distance, margin, point, normal, friction, solver parameters), at tilted
    placements pressed against the edges near the mouth; and set_friction reaches the pairs."""
    robot = StiffnessRobot3D(TASK, CELLS[cell])
    model, data = robot.model, robot.data
    twin = _dynamic_twin(CELLS[cell])
    twin_data = mujoco.MjData(twin)
    rng = np.random.default_rng(4)
    touching = placements = 0
    for mu in (TASK.friction, 0.6):
        robot.set_friction(mu)
        twin.geom_friction[:, 0] = mu
        for _ in range(20):
            phi = rng.uniform(0, 2 * math.pi)
            angles = p3.tilt_angles(math.radians(rng.uniform(0.5, 3.0)), phi)
            pose = np.concatenate([[0.0, rng.uniform(-1.5e-3, -0.1e-3), 0.0], angles])
            if p3.touching(model, data, pose):
                continue
            for e in (p3.horizontal(phi), -p3.horizontal(phi)):  # pressed 3 µm into the rim on either side
                pressed = pose.copy()
                pressed[:3] += (p3.free_play(model, data, pose, e, reach=3e-3) + 3e-6) * e
                for m, d in ((model, data), (twin, twin_data)):
                    d.qpos[:6] = pressed
                    mujoco.mj_forward(m, d)
                ours, dynamic = _contacts(model, data), _contacts(twin, twin_data)
                assert [c[0] for c in ours] == [c[0] for c in dynamic]
                np.testing.assert_allclose([c[1:] for c in ours], [c[1:] for c in dynamic], rtol=0, atol=1e-12)
                edge = [c for c in ours if c[0][0].startswith("edge_")]
                touching, placements = touching + (len(edge) > 0), placements + 1
                assert all(c[9] == mu for c in edge)  # the pair's sliding friction
    assert placements >= 30 and touching >= 15, "the placements touch the edges"


def test_a_round_robot_pickled_before_the_pairs_keeps_its_boxes():
    """A checkpoint's round robot from before the explicit pairs (no ``_plane_pairs``; its planes dynamic geoms,
    maybe on at pickling) resumes on the walls' boxes: walls collidable again, the planes no longer used."""
    robot = StiffnessRobot3D(TASK, ROUND)
    walls = robot._walls
    state = dict(robot.__dict__)
    for key in ("_plane_pairs", "_plane_margin"):
        state.pop(key)
    planes = plane_geoms(robot.model)
    state.update(_planes=planes, _deep=True)
    robot.model.geom_conaffinity[walls] = 0  # as _set_deep(True) left an old model
    robot.model.geom_conaffinity[planes] = 1
    old = StiffnessRobot3D.__new__(StiffnessRobot3D)
    old.__setstate__(state)
    assert not old.use_planes and not old._deep
    assert np.all(old.model.geom_conaffinity[walls] > 0) and np.all(old.model.geom_conaffinity[planes] == 0)
    k = np.array([1000.0, 2000.0, 1000.0, 5.0, 5.0, 5.0])
    old.place(np.array([0.0, 0.2e-3, 0, 0, 0, 0]), k)
    assert old.step(np.array([0.0, -3e-3, 0, 0, 0, 0]), k).pose[1] < -2e-3 and old.plane_chunks == 0


def test_cell_config_is_validated():
    with pytest.raises(ValueError, match="shape"):
        Cell3D("hexagon")
    with pytest.raises(ValueError, match="hole_segments"):
        Cell3D("round", hole_segments=30)
    with pytest.raises(ValueError, match="round_peg"):
        Cell3D("round", round_peg="torus")
    assert 'angle="radian"' in build_mjcf3d(TASK, ROUND)  # MuJoCo's euler default is degrees


# --- rotations and the 6-DOF spring law -----------------------------------------------------------
def test_hinge_angles_are_intrinsic_xyz_and_first_order_rotation_vector():
    """The peg's orientation is R_x R_y R_z of its hinge angles (MuJoCo's composition), the helpers invert each
    other, hinge_axes are MuJoCo's joint axes, and to first order the angles are the rotation vector."""
    model, data = _model(SQUARE)
    rng = np.random.default_rng(0)
    joints = [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, n) for n in DOFS[3:]]
    for _ in range(20):
        angles = rng.uniform(-0.3, 0.3, 3)
        data.qpos[:6] = np.concatenate([rng.uniform(-1e-3, 1e-3, 3), angles])
        mujoco.mj_kinematics(model, data)
        mujoco.mj_comPos(model, data)
        R = data.xmat[model.body("peg").id].reshape(3, 3)
        assert np.allclose(R, rotation_matrix(angles), atol=1e-12)
        assert np.allclose(angles_from_matrix(R), angles, atol=1e-12)
        assert np.allclose(hinge_axes(angles), data.xaxis[joints].T, atol=1e-12)
    theta = np.array([0.01, -0.02, 0.015])
    K = np.array([[0, -theta[2], theta[1]], [theta[2], 0, -theta[0]], [-theta[1], theta[0], 0]])
    assert np.abs(rotation_matrix(theta) - (np.eye(3) + K)).max() < 1e-3  # second order: |θ|² ≈ 7e-4


@pytest.mark.parametrize("cc", [0.0, 30.0])
def test_six_dof_spring_law_in_free_space(cc):
    """Away from the hole, a reference displaced by δ on one DOF gives qfrc_actuator = K δ on that DOF and 0 on
    the others; settled, the peg sits on the reference (to 0.5 % of K δ); a hinge torque of the spring is the
    Cartesian moment about the compliance centre (exactly its component on the moved axis)."""
    task = TaskConfig(compliance_center_mm=cc)
    robot = StiffnessRobot3D(task, SQUARE)
    K = np.array([800.0, 1500.0, 2500.0, 3.0, 40.0, 120.0])
    start = robot.pose_for_tip(np.array([30e-3, 5e-3, -20e-3]), np.array([0.02, -0.05, 0.03]))
    for i in range(6):
        delta = np.zeros(6)
        delta[i] = 0.7e-3 if i < 3 else math.radians(1.5)
        robot.place(start, K)
        robot.set_reference(start + delta)
        expected = np.zeros(6)
        expected[i] = K[i] * delta[i]
        assert np.allclose(robot.data.qfrc_actuator[:6], expected, rtol=1e-9, atol=1e-12), DOFS[i]
        assert np.allclose(robot.sensed_wrench(), expected, rtol=1e-9, atol=1e-12)
        res = robot.step(start + delta, K)
        assert res.settled and robot.data.ncon == 0
        # at rest on the reference, to the settle criterion's speeds: f below 0.5 % of K δ
        assert np.all(np.abs(res.wrench) < 5e-3 * K[i] * delta[i]), res.wrench
        assert np.allclose(res.pose, start + delta, atol=0.01 * delta[i])
    # the moment about the compliance centre whose hinge components are the torques, and back
    robot.place(start, K)
    moment = np.array([0.3, -0.2, 0.5])
    torques = robot.joint_wrench(np.concatenate([np.zeros(3), moment]))[3:]
    assert np.allclose(robot.cartesian_moment(torques), moment, atol=1e-12)
    assert np.allclose(torques, moment, atol=0.06 * np.abs(moment).max())  # first order at these angles
    # the tip is where pose_for_tip put it, whatever the compliance centre
    assert np.allclose(robot.tip_position, [30e-3, 5e-3, -20e-3], atol=1e-12)


def test_generic_controller_reproduces_the_planar_robot_exactly():
    """StiffnessRobotN (the DOF-generic settle loop of sim/stiffness.py) built by hand on the planar model is
    StiffnessRobot, step for step, bit for bit: a tilted peg pushed into the hole with changing stiffness
    (contacts, wedging, refinement)."""
    physics = PhysicsConfig()
    planar = StiffnessRobot(TASK, physics)
    generic = StiffnessRobotN(build_model(TASK, physics), physics, mass=[physics.peg_mass, physics.peg_mass,
                              physics.peg_inertia], min_damping=[physics.min_damping_linear,
                              physics.min_damping_linear, physics.min_damping_angular],
                              speed_tol=[physics.settle_speed_linear, physics.settle_speed_linear,
                                         physics.settle_speed_angular], n_linear=2)
    w = math.radians(2.0)
    start = np.array([0.2e-3, 0.3e-3 + G.d / 2 * math.sin(w) + 1e-4, w])
    rng = np.random.default_rng(1)
    for robot in (planar, generic):
        robot.place(start, np.array([500.0, 1000.0, 20.0]))
    reference = start.copy()
    for _ in range(25):
        reference = reference + np.array([rng.uniform(-0.1e-3, 0.1e-3), -0.8e-3, rng.uniform(-0.01, 0.01)])
        k = rng.uniform([0, 500, 0], [4000, 4000, 200])
        a, b = planar.step(reference, k), generic.step(reference, k)
        assert np.array_equal(a.pose, b.pose) and np.array_equal(a.wrench, b.wrench)
        assert (a.substeps, a.settled, a.retried) == (b.substeps, b.settled, b.retried)
        assert a.residual == b.residual and a.penetration == b.penetration


@pytest.mark.parametrize("cell", ["round", "round-mesh"])
def test_round_planes_give_the_boxes_contacts(cell):
    """With the bottom band wholly below the walls' top the round robot collides it with the walls' planes
    instead of their boxes: the same free play, the same deepest contact (depth and normal) at tilted,
    pressed placements, and an insertion along the same path; the planes are used at depth."""
    robot = StiffnessRobot3D(TASK, CELLS[cell])
    model, data = robot.model, robot.data
    rng = np.random.default_rng(2)
    for _ in range(12):
        phi = rng.uniform(0, 2 * math.pi)
        angles = p3.tilt_angles(math.radians(rng.uniform(0.0, 0.03)), phi)
        pose = np.concatenate([[0.0, -rng.uniform(3e-3, 30e-3), 0.0], angles])
        e = p3.horizontal(phi)
        robot._set_deep(False)
        pose[:3] += (p3.free_play(model, data, pose, e) + 2e-6) * e  # pressed 2 µm into the wall
        deepest = []
        for deep in (False, True):
            robot._set_deep(deep)
            data.qpos[:6] = pose
            mujoco.mj_forward(model, data)
            con = data.contact
            i = int(np.argmin(con.dist[: data.ncon] - con.includemargin[: data.ncon]))
            deepest.append((con.dist[i] - con.includemargin[i], con.frame[i, :3].copy()))
        (d0, n0), (d1, n1) = deepest
        assert d1 == pytest.approx(d0, abs=0.05e-6) and abs(n1 @ n0) > 1 - 1e-6  # (the pair order may differ)
    runs = []
    for use_planes in (False, True):
        robot = StiffnessRobot3D(TASK, CELLS[cell])
        robot.use_planes = use_planes
        robot.set_hole_offset([0.1e-3, -0.05e-3])
        k = np.array([1000.0, 2000.0, 1000.0, 5.0, 5.0, 5.0])
        q = np.array([0.0, 0.2e-3, 0, 0, 0, 0])
        robot.place(q, k)
        poses = []
        for _ in range(10):
            q = q + np.array([0, -2e-3, 0, 0, 0, 0])
            poses.append(robot.step(q, k).pose)
        runs.append((np.array(poses), robot.plane_chunks))
    (boxes, _), (planes, chunks) = runs
    assert chunks > 30, "the planes were used"
    assert np.abs(boxes[:, :3] - planes[:, :3]).max() < 2e-6
    assert planes[-1, 1] < -15e-3, "it went in"


# --- Whitney's wedging, carried to 3D ------------------------------------------------------------------
WEDGE_CASES = [("square", 0.0), ("square", math.pi / 2), ("round", 0.0), ("round", math.pi / 32), ("round", 1.0)]


@pytest.mark.parametrize("shape, phi", WEDGE_CASES, ids=[f"{s}-{p:.2f}" for s, p in WEDGE_CASES])
@pytest.mark.parametrize("mu", [0.2, 0.6])
def test_a_two_point_wedge_holds_only_where_whitney_allows_it(shape, mu, phi):
    """The planar wedge probe in the vertical plane along horizontal(phi) (for the round peg also between wall
    middles): jammed at the exact two-point contact and let go (all six stiffnesses 0), the peg keeps its
    internal force at l = 2.5 mm (l/d = 0.11 < μ) and loses it at once at l = 2μd (λ = 2), as in 2D."""
    task = TaskConfig(friction=mu)
    held = p3.wedge_release3d(task, CELLS[shape], 2.5e-3, phi=phi, hold=8)
    assert held.kept > 0.8, f"kept {held.kept:.2f}"
    assert held.creep < 2e-6
    released = p3.wedge_release3d(task, CELLS[shape], 2 * mu * G.d, phi=phi, hold=3)
    assert released.normal_force[released.loaded_steps] < 0.01 * released.normal_force[released.loaded_steps - 1]


WEDGING = [("square", 0.0, G.d), ("round-mesh", math.pi / 32, G.d), ("round", math.pi / 32, G.d - G.fillet)]


@pytest.mark.parametrize("cell, phi, width", WEDGING, ids=["square", "round-mesh-joint", "round-joint"])
def test_wedging_depth_is_mu_d(cell, phi, width):
    """Bisection of the release depth at μ 0.2 (as tests/test_statics.py in 2D): a wedge keeps > 50 % of its
    force 5 steps after release up to l = μd within 2 % (square; round meshes, tilted toward a joint of two
    walls). The default round peg's contacts with its collar and band are margin contacts, whose friction
    MuJoCo applies midway between the cores, r_f/2 inside the peg: the contacts are d − r_f apart across the
    peg, and the wedge holds to μ(d − r_f) = 0.978 μd."""
    mu = 0.2
    task = TaskConfig(friction=mu)
    lo, hi = 0.7 * mu * G.d, 1.3 * mu * G.d
    for _ in range(6):
        mid = 0.5 * (lo + hi)
        res = p3.wedge_release3d(task, CELLS[cell], mid, phi=phi, hold=5)
        lo, hi = (mid, hi) if res.normal_force[-1] > 0.5 * res.normal_force[4] else (lo, mid)
    assert 0.5 * (lo + hi) == pytest.approx(mu * width, rel=0.02 if cell != "round" else 0.01)
