"""MJCF of the 2D peg-in-hole cell, generated from a TaskConfig.

MuJoCo axes map one-to-one on the paper's plane oxy: MuJoCo x = lateral x, MuJoCo y =
vertical y (+y is the hole's opening), rotation w about MuJoCo z (counter-clockwise
positive); MuJoCo z is the thickness direction normal to the plane. Gravity is off (the
robot compensates). The settings are those of DESIGN.md "Physics notes".
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import mujoco

from vcskill.task import TaskConfig


@dataclass(frozen=True)
class PhysicsConfig:
    """Solver and controller settings known to work for this task (DESIGN.md)."""

    timestep: float = 1e-3
    """Simulation substep [s]."""
    solref: str = "0.002 1"
    solimp: str = "0.99 0.99 0.001 0.5 2"
    impratio: float = 10.0
    solver_iterations: int = 50
    solver_tolerance: float = 1e-10
    peg_mass: float = 0.1
    """Small artificial mass [kg]: the process is quasi-static."""
    peg_inertia: float = 0.0005
    """Small artificial rotational inertia about z [kg·m²]. A tenth of DESIGN.md's 0.005: at
    k_w = 200 the hinge still has ω·dt = 0.63 (stable), and a soft k_w ≤ 5 settles 3× faster."""
    reference_filter_s: float = 0.005
    """Time constant of the first-order (filterexact) reference filter [s]."""
    damping_ratio: float = 1.0
    """ζ of the joint damping 2ζ√(K·m) + c_min."""
    min_damping_linear: float = 2.0
    """c_min for the slide joints [N·s/m], keeps a zero-stiffness DOF from drifting forever."""
    min_damping_angular: float = 0.02
    """c_min for the hinge [N·m·s/rad]."""
    settle_chunk: int = 10
    """Substeps between checks of the settle criterion."""
    settle_min_substeps: int = 20
    """Never stop settling before this (the reference filter needs a few time constants)."""
    settle_max_substeps: int = 2000
    """Cap on the settling time per control step, in substeps of ``timestep`` (2 s simulated)."""
    settle_refine_after: int = 1000
    """Substeps after which a step that has not settled continues at ``timestep / settle_refine_factor``.
    A wedged or bridged peg (5–9° tilts) can chatter in a limit cycle at the 1 ms step — the same
    state recurs every few substeps, the speeds never fall — and a finer step resolves its contact
    and settles it; the quasi-static equilibrium does not depend on the step (docs/task.md)."""
    settle_refine_factor: int = 2
    """Divisor of the timestep for the rest of such a step (its budget is counted in simulated time)."""
    settle_rescue_substeps: int = 4000
    """Fine substeps a step may add after its budget when it is still out of equilibrium (residual
    above settle_residual_tol), which would otherwise end the episode with a simulation error: a
    peg with k_x ≈ k_w ≈ 0 creeps for longer than 2 s (learned policies at 2–9°, docs/task.md)."""
    settle_retry_factor: int = 4
    """A step that still ends out of equilibrium (or diverged) after its budget and rescue is run again
    from its start at ``timestep / settle_retry_factor`` for the same simulated time (1 = never). A peg
    tipping over a wall's edge under a strong push can fall into a contact limit cycle at the 1 ms step
    that the later refinement no longer leaves (DDPG, 5°: residual 28 N after 7000 substeps); from the
    step's start the finer step follows the peg's real motion (docs/task.md)."""
    settle_residual_tol: float = 0.5
    """A step that hits the cap is still accepted when its equilibrium residual is below this
    [N or N·m] (slow stick-slip creep); above it the step "does not settle" (sim_error)."""
    settle_speed_linear: float = 1e-4
    """Settled when every slide speed is below this [m/s] ..."""
    settle_speed_angular: float = 1e-3
    """... and the hinge speed below this [rad/s]."""

    def refined(self, factor: int) -> PhysicsConfig:
        """This config at ``timestep / factor``, every substep count scaled by ``factor`` so that the
        simulated times (settle checks, minimum, cap, refinement point, rescue) stay the same.

        Not the default: the 1 ms step is right at μ = 0.2 but lets a jammed or wedged peg walk in at
        μ ≥ 0.4 (a rocking limit cycle under a sudden load); ``refined(2)``–``refined(4)`` follows the
        quasi-static analysis there at 2–4× the cost (docs/statics.md).
        """
        if not (isinstance(factor, int) and factor >= 1):
            raise ValueError(f"factor must be a positive integer, got {factor!r}")
        return dataclasses.replace(
            self, timestep=self.timestep / factor, settle_chunk=self.settle_chunk * factor,
            settle_min_substeps=self.settle_min_substeps * factor,
            settle_max_substeps=self.settle_max_substeps * factor,
            settle_refine_after=self.settle_refine_after * factor,
            settle_rescue_substeps=self.settle_rescue_substeps * factor,
        )


HIGH_FRICTION = 0.3
"""From this friction on, a cell is simulated with :func:`physics_for`'s finer setting."""


def physics_for(task: TaskConfig) -> PhysicsConfig:
    """The physics a task is simulated with when none is given: the default below HIGH_FRICTION, and
    impratio 100 at half the step from it on (the highest friction the task can meet, its randomized
    range included). At μ 0.2 the 1 ms step follows Whitney's quasi-static analysis; at μ ≥ 0.4 it lets
    a jammed or wedged peg walk in and held contacts creep, and this setting matched a 4× finer step on
    all 36 constant-push episodes at μ 0.6, for 1.5× the step time (docs/statics.md)."""
    low_high = task.randomize.get("friction") if task.randomize else None
    highest = max(task.friction, low_high[1] if low_high else task.friction)
    if highest < HIGH_FRICTION:
        return PhysicsConfig()
    return dataclasses.replace(PhysicsConfig(), impratio=100.0).refined(2)


def _f(values) -> str:
    return " ".join(f"{v:.9g}" for v in values)


@dataclass(frozen=True)
class _Dims:
    """The TaskConfig's lengths in metres, named as in the paper's figures (d, D, H, r, ...)."""

    d: float
    D: float
    H: float
    r: float
    L: float
    ht: float
    rho: float
    W: float
    cc: float
    floor_thick: float
    c: float = 0.0
    """Leg length of the 45° chamfer on the hole's top inner edges (0: none)."""

    @classmethod
    def of(cls, task: TaskConfig) -> _Dims:
        mm = 1e-3
        return cls(
            d=task.peg_width_mm * mm, D=task.hole_width_mm * mm, H=task.hole_depth_mm * mm,
            r=task.fillet_mm * mm, L=task.peg_length_mm * mm, ht=task.peg_thickness_mm * mm / 2,
            rho=task.edge_radius_mm * mm, W=task.table_half_width_mm * mm,
            cc=task.compliance_center_mm * mm, floor_thick=10 * mm, c=task.chamfer_mm * mm,
        )


def _peg_geoms(g: _Dims) -> list[str]:
    """The peg: a box, and with a fillet a narrower bottom band whose corners are two capsules."""
    d, r, L, ht = g.d, g.r, g.L, g.ht
    geoms = [
        # main body above the fillet band
        f'<geom name="peg_body" type="box" pos="0 {_f([r + (L - r) / 2])} 0" '
        f'size="{_f([d / 2, (L - r) / 2, ht])}"/>',
    ]
    if r > 0:
        geoms += [
            # bottom band, narrower by the fillet radius, closed by two capsules (the fillets)
            f'<geom name="peg_bottom" type="box" pos="0 {_f([r / 2])} 0" '
            f'size="{_f([d / 2 - r, r / 2, ht])}"/>',
            f'<geom name="peg_fillet_left" type="capsule" fromto="{_f([-(d / 2 - r), r, -ht + r])} '
            f'{_f([-(d / 2 - r), r, ht - r])}" size="{_f([r])}"/>',
            f'<geom name="peg_fillet_right" type="capsule" fromto="{_f([d / 2 - r, r, -ht + r])} '
            f'{_f([d / 2 - r, r, ht - r])}" size="{_f([r])}"/>',
        ]
    return geoms


def chamfer_points(g: _Dims, sign: float) -> dict:
    """Key points of one side's chamfered edge (sign −1 left, +1 right), in the hole's frame [m].

    The chamfer is the plane through (±D/2, −c) and (±(D/2 + c), 0), with unit normal ``n`` into the
    free space and direction ``t`` along it, upward and outward. With ρ > 0 its two 135° corners are
    rounded by arcs of radius ρ centred ``low`` (tangent to the wall face x = ±D/2) and ``top``
    (tangent to the table's top y = 0); the flat face runs from ``low_tangent`` to ``top_tangent``.
    """
    D, c, rho = g.D, g.c, g.rho
    k = rho * (math.sqrt(2.0) - 1.0)  # ρ tan(22.5°): how far a rounded 135° corner cuts back the face
    n = (-sign / math.sqrt(2.0), 1.0 / math.sqrt(2.0))
    low = (sign * (D / 2 + rho), -c - k)
    top = (sign * (D / 2 + c + k), -rho)
    return {
        "n": n, "t": (sign / math.sqrt(2.0), 1.0 / math.sqrt(2.0)), "low": low, "top": top,
        "low_tangent": (low[0] + rho * n[0], low[1] + rho * n[1]),
        "top_tangent": (top[0] + rho * n[0], top[1] + rho * n[1]),
    }


def _chamfered_hole_geoms(g: _Dims) -> list[str]:
    """The hole with 45° chamfers of leg c on its top inner edges, built from boxes (a box rotated by
    45° whose face is the chamfer plane) and, with ρ > 0, capsules rounding the chamfer's corners, so
    that every contact with the peg is box–box or box/capsule–capsule (exact in MuJoCo)."""
    D, H, rho, W, ht, c = g.D, g.H, g.rho, g.W, g.ht, g.c
    geoms = []
    for side, sign in (("left", -1.0), ("right", 1.0)):
        p = chamfer_points(g, sign)
        x_top = p["top"][0]  # where the table's top begins (the top arc's tangent point on y = 0)
        outer_span = (W - abs(x_top)) / 2
        geoms.append(
            f'<geom name="table_{side}" type="box" pos="{_f([sign * (abs(x_top) + outer_span), -H / 2, 0])}" '
            f'size="{_f([outer_span, H / 2, ht * 2])}"/>'
        )
        # the wall below the chamfer, out to the table block (its top at the lower arc's centre)
        y_low = p["low"][1]
        half_x, half_y = (abs(x_top) - D / 2) / 2, (H + y_low) / 2
        geoms.append(
            f'<geom name="wall_{side}" type="box" pos="{_f([sign * (D / 2 + half_x), -H + half_y, 0])}" '
            f'size="{_f([half_x, half_y, ht * 2])}"/>'
        )
        # the chamfer: a box whose face lies on the plane between the two tangent points
        (ax, ay), (bx, by) = p["low_tangent"], p["top_tangent"]
        length = math.hypot(bx - ax, by - ay)
        thick = c + rho
        nx, ny = p["n"]
        centre = ((ax + bx) / 2 - nx * thick / 2, (ay + by) / 2 - ny * thick / 2, 0.0)
        angle = math.atan2(p["t"][1], p["t"][0])  # the box's x axis along the chamfer
        geoms.append(
            f'<geom name="chamfer_{side}" type="box" pos="{_f(centre)}" euler="0 0 {angle:.17g}" '
            f'size="{_f([length / 2, thick / 2, ht * 2])}"/>'
        )
        if rho > 0:
            for corner in ("low", "top"):
                x, y = p[corner]
                geoms.append(
                    f'<geom name="chamfer_{corner}_{side}" type="capsule" '
                    f'fromto="{_f([x, y, -ht * 2])} {_f([x, y, ht * 2])}" size="{_f([rho])}"/>'
                )
    geoms.append(
        f'<geom name="hole_floor" type="box" pos="{_f([0, -H - g.floor_thick / 2, 0])}" '
        f'size="{_f([W, g.floor_thick / 2, ht * 2])}"/>'
    )
    return geoms


def _hole_geoms(g: _Dims) -> list[str]:
    """The hole: two walls (each with a rounded top inner edge when ρ > 0, or a chamfer) and the floor."""
    if g.c > 0:
        return _chamfered_hole_geoms(g)
    D, H, rho, W, ht = g.D, g.H, g.rho, g.W, g.ht
    geoms = []
    for side, sign in (("left", -1.0), ("right", 1.0)):
        inner = sign * D / 2
        # the wall's top, cut back by the edge radius; the slot extends to the table's edge
        outer_span = (W - D / 2 - rho) / 2
        geoms.append(
            f'<geom name="table_{side}" type="box" pos="{_f([sign * (D / 2 + rho + outer_span), -H / 2, 0])}" '
            f'size="{_f([outer_span, H / 2, ht * 2])}"/>'
        )
        if rho > 0:
            # inner face below the rounded edge, and the rounded top inner edge itself
            geoms.append(
                f'<geom name="wall_{side}" type="box" pos="{_f([inner + sign * rho / 2, -(H + rho) / 2, 0])}" '
                f'size="{_f([rho / 2, (H - rho) / 2, ht * 2])}"/>'
            )
            geoms.append(
                f'<geom name="edge_{side}" type="capsule" '
                f'fromto="{_f([inner + sign * rho, -rho, -ht * 2])} {_f([inner + sign * rho, -rho, ht * 2])}" '
                f'size="{_f([rho])}"/>'
            )
    geoms.append(
        f'<geom name="hole_floor" type="box" pos="{_f([0, -H - g.floor_thick / 2, 0])}" '
        f'size="{_f([W, g.floor_thick / 2, ht * 2])}"/>'
    )
    return geoms


SPIN_FRICTION, ROLL_FRICTION = 0.005, 0.0001
"""Torsional and rolling friction of every geom (MuJoCo's defaults): the sliding one is the task's."""


def _options_and_defaults(task: TaskConfig, physics: PhysicsConfig) -> str:
    """Solver options and the contact defaults every geom inherits (the friction is the task's)."""
    return f"""  <compiler angle="radian" autolimits="true"/>
  <option timestep="{physics.timestep}" integrator="implicitfast" solver="Newton"
          iterations="{physics.solver_iterations}" tolerance="{physics.solver_tolerance}"
          cone="elliptic" impratio="{physics.impratio}" gravity="0 0 0"/>
  <default>
    <geom solref="{physics.solref}" solimp="{physics.solimp}" margin="0"
          friction="{task.friction} {SPIN_FRICTION} {ROLL_FRICTION}" condim="3"/>
  </default>
"""


def _actuators(physics: PhysicsConfig) -> str:
    """One filtered spring per joint; gain and bias are zero here, the robot sets them every step."""
    springs = "".join(
        f"""    <general name="spring_{dof}" joint="{dof}" dyntype="filterexact" dynprm="{physics.reference_filter_s}"
             gaintype="fixed" gainprm="0" biastype="affine" biasprm="0 0 0"/>
"""
        for dof in "xyw"
    )
    return f"  <actuator>\n{springs}  </actuator>\n"


def build_mjcf(task: TaskConfig, physics: PhysicsConfig) -> str:
    """The MJCF string; every length from the TaskConfig, converted to metres."""
    g = _Dims.of(task)
    return f"""
<mujoco model="vcskill_peg_in_hole_2d">
{_options_and_defaults(task, physics)}  <worldbody>
    <body name="hole" pos="0 0 0">
      {"".join(_hole_geoms(g))}
    </body>
    <body name="peg" pos="0 0 0">
      <inertial pos="0 {g.cc} 0" mass="{physics.peg_mass}"
                diaginertia="{physics.peg_inertia} {physics.peg_inertia} {physics.peg_inertia}"/>
      <joint name="x" type="slide" axis="1 0 0"/>
      <joint name="y" type="slide" axis="0 1 0"/>
      <joint name="w" type="hinge" axis="0 0 1" pos="0 {g.cc} 0"/>
      {"".join(_peg_geoms(g))}
    </body>
  </worldbody>
  <contact>
    <exclude body1="hole" body2="hole"/>
  </contact>
{_actuators(physics)}</mujoco>
"""


def build_model(task: TaskConfig, physics: PhysicsConfig | None = None) -> mujoco.MjModel:
    """Compile the cell for this task."""
    return mujoco.MjModel.from_xml_string(build_mjcf(task, physics or physics_for(task)))
