"""MJCF of the two 3D peg-in-hole cells (issue 21, item 2): a square and a round peg, six DOF.

**Frames.** The planar convention carried to 3D: MuJoCo y is vertical with +y the hole's opening
(insertion goes toward −y), x and z are the two lateral directions; origin at the centre of the
hole's mouth. The planar cell (``model.py``) is the section z = 0 of the 3D one, and its DOFs
(x, y, w) are the 3D DOFs (x, y, r_z) with the same signs, so the 3-DOF task embeds as
``pose3d[[0, 1, 5]]``. (Gravity is off, so no physics depends on which axis is "up".)

**Six DOF.** The peg body carries three slide joints (x, y, z), then three hinges (r_x, r_y, r_z)
about axes through the compliance centre (``compliance_center_mm`` above the tip on the peg's
axis, so the tip when it is 0): ``qpos`` is the compliance-frame pose. MuJoCo composes joints of a
body in order, each about the axis as moved by the ones before, so the orientation is the
intrinsic X-Y-Z Euler product R = R_x(r_x) R_y(r_y) R_z(r_z). To first order R = I + [θ]× with
θ = (r_x, r_y, r_z), so the hinge angles are the small-angle rotation vector (the error is second
order: a few per cent at 10°), and the generalized force of a hinge is the moment about its
(moved) axis. A ball joint would avoid Euler angles but has no per-DOF affine actuator.

**Geometry** (each choice measured in docs/cells3d.md; benchmarks/bench_cells3d.py):

- square peg d × d: a box above the fillet band, a bottom box narrower by the fillet radius, and
  four capsules along the bottom edges, whose hemispherical ends meet at the corners (the sphere
  corners come free): exactly a box with 0.5 mm filleted bottom edges, all contacts analytic;
- square hole D × D: four walls, each with a rounded top inner edge (a capsule of the edge
  radius, as in the planar cell), in a table that extends ``table_half_width_mm`` on every side;
- round hole ⌀ D: a ring of ``hole_segments`` (32) box walls whose inner faces are tangent to the
  hole's radius, each with its edge capsule and a thin box of the table's top behind the edge,
  inside a square cut-out of four table slabs; a wall's middle faces +x (the planar section is
  exact there). Each wall's face is also a plane geom, compiled but off: StiffnessRobot3D collides
  it with the peg's bottom band instead of the box while the band is below the walls' top (the
  same surface there, cheaper). A centred round peg touches a flat wall at its middle, so the free
  play is the clearance up to 1/cos(π/N) − 1 (0.5 % at N = 32); a contact normal is off the radial
  direction by at most π/N (5.6°), inside the friction cone for μ ≥ tan(π/N) ≈ 0.1;
- round peg ⌀ d ("capsule+disc", the default): the side a capsule (analytic contacts) whose lower
  hemisphere lies inside the peg; below its full radius a *collar*, and at the bottom a thin
  *band*: both cylinders of radius d/2 − r_f with a contact margin r_f — MuJoCo's constraint acts
  at distance < margin, so each behaves as the cylinder swept by a ball of radius r_f, i.e. with
  exactly filleted rims (a torus is not a primitive). MuJoCo puts a margin contact midway between
  the cores, so the friction of the collar's and the band's contacts acts r_f/2 inside the peg's
  surface: the wedging depth is μ(d − r_f) = 0.978 μd instead of Whitney's μd (measured 0.974).
  "capsule+mesh" (convex meshes instead, exact contact points, facets ±0.43 µm) wedges at μd but
  costs 1.5–2× and settles worse. Contact filtering keeps the candidate pairs few: the walls, the
  table's top and the floor collide only with the band, the edges only with the side and the
  collar (see _PEG_BOTTOM for why nothing is lost); the edges, and the walls' planes, through
  explicit pairs (BAND_PEGS), which skip the midphase.

Gravity off, the solver settings and contact defaults of the planar cell (PhysicsConfig).
"""

from __future__ import annotations

import copy
import functools
import math
from dataclasses import dataclass

import mujoco
import numpy as np

from vcskill.sim.model import ROLL_FRICTION, SPIN_FRICTION, PhysicsConfig, _f, _options_and_defaults
from vcskill.task import TaskConfig

DOFS = ("x", "y", "z", "rx", "ry", "rz")
"""The six DOFs in qpos order: three slides, then three hinges (intrinsic X-Y-Z)."""
PLANAR_DOFS = (0, 1, 5)
"""Where the planar (x, y, w) sit in the 3D pose."""
SHAPES = ("square", "round")
ROUND_PEGS = ("mesh", "capsule+mesh", "capsule+disc", "cylinder+mesh", "cylinder+capsules")
"""Round-peg constructions. "capsule+disc" (default): the capsule side, inflated-cylinder collar and band
(module docstring). "capsule+mesh": the same with convex-mesh collar and band (``peg_sides``-gon prisms
whose rims follow the fillet in ``fillet_rings`` chords). Kept for the measurements of docs/cells3d.md:
"mesh", the whole peg one convex mesh; "cylinder+mesh", a cylinder primitive over a convex-mesh fillet
band; "cylinder+capsules", a cylinder over a bottom disc and a ``peg_sides``-gon of capsules for the
fillet's torus (axes at the mean radius of the torus' centre circle)."""


@dataclass(frozen=True)
class Cell3D:
    """Which 3D cell and how it is built. Lengths come from the TaskConfig (d, D, H, fillet, edge
    radius, peg length, table, compliance centre); ``peg_thickness_mm`` is not used in 3D."""

    shape: str = "square"
    """'square' (d × d peg in a D × D hole) or 'round' (⌀ d peg in a ⌀ D hole)."""
    hole_segments: int = 32
    """Round hole: box walls in the ring (a multiple of 4, so that walls face ±x and ±z)."""
    peg_sides: int = 256
    """Round peg, mesh constructions: sides of the mesh prism (or capsules of the fillet ring)."""
    fillet_rings: int = 16
    """Round peg, mesh constructions: segments of the fillet's quarter circle."""
    round_peg: str = "capsule+disc"
    """Round peg construction, one of ROUND_PEGS."""

    def __post_init__(self):
        if self.shape not in SHAPES:
            raise ValueError(f"shape must be one of {SHAPES}, got {self.shape!r}")
        if not (isinstance(self.hole_segments, int) and self.hole_segments >= 8 and self.hole_segments % 4 == 0):
            raise ValueError(f"hole_segments must be a multiple of 4 and ≥ 8, got {self.hole_segments!r}")
        if not (isinstance(self.peg_sides, int) and self.peg_sides >= 8):
            raise ValueError(f"peg_sides must be an integer ≥ 8, got {self.peg_sides!r}")
        if not (isinstance(self.fillet_rings, int) and self.fillet_rings >= 1):
            raise ValueError(f"fillet_rings must be a positive integer, got {self.fillet_rings!r}")
        if self.round_peg not in ROUND_PEGS:
            raise ValueError(f"round_peg must be one of {ROUND_PEGS}, got {self.round_peg!r}")


@dataclass(frozen=True)
class _Dims3:
    """The TaskConfig's lengths in metres."""

    d: float
    D: float
    H: float
    r: float
    L: float
    rho: float
    W: float
    cc: float
    floor_thick: float

    @classmethod
    def of(cls, task: TaskConfig) -> _Dims3:
        mm = 1e-3
        return cls(d=task.peg_width_mm * mm, D=task.hole_width_mm * mm, H=task.hole_depth_mm * mm,
                   r=task.fillet_mm * mm, L=task.peg_length_mm * mm, rho=task.edge_radius_mm * mm,
                   W=task.table_half_width_mm * mm, cc=task.compliance_center_mm * mm, floor_thick=10 * mm)


def _box(name: str, pos, size, quat=None, extra: str = "") -> str:
    q = f' quat="{_f(quat)}"' if quat is not None else ""
    return f'<geom name="{name}" type="box" pos="{_f(pos)}" size="{_f(size)}"{q}{extra}/>\n'


def _capsule(name: str, a, b, radius: float, extra: str = "") -> str:
    return f'<geom name="{name}" type="capsule" fromto="{_f(a)} {_f(b)}" size="{_f([radius])}"{extra}/>\n'


# Collision filtering of the round cell (contype of the peg's parts & conaffinity of the hole's). The round
# peg's side is ruled by straight vertical generators and the walls below the edges are planes: the distance
# from a wall to a generator is linear along it, so a side touches a wall only at an end of their common
# height range — at the bottom rim (the fillet band, whose top ring has the full radius) or at the wall's
# top, where the edge capsule is tangent to the wall's plane. So the walls (and the table's top and the
# floor, which only the bottom reaches) collide only with the peg's bottom band; the edges only with the
# side and the collar (which include the fillet). This drops most candidate pairs (docs/cells3d.md).
_PEG_BOTTOM, _PEG_SIDE = 1, 2
_ONLY_BOTTOM = f' contype="0" conaffinity="{_PEG_BOTTOM}"'
_ONLY_SIDE = f' contype="0" conaffinity="{_PEG_SIDE}"'
_BOTTOM = f' contype="{_PEG_BOTTOM}" conaffinity="0"'
_SIDE = f' contype="{_PEG_SIDE}" conaffinity="0"'
_WHOLE = f' contype="{_PEG_BOTTOM | _PEG_SIDE}" conaffinity="0"'
_PAIRED = ' contype="0" conaffinity="0"'
"""Out of the dynamic collisions: the geom meets its partners only through explicit pairs (_round_pairs)."""
BAND_PEGS = ("capsule+disc", "capsule+mesh")
"""Round pegs with a separate bottom band. Their side and collar meet the edges, and the band the walls' planes,
through explicit ``<pair>``s instead of the dynamic collisions: MuJoCo's midphase then has only the band against
the walls, the table's top and the floor to sort, and a pair costs one bounding-sphere test before its
narrowphase (docs/cells3d.md, "Explicit pairs")."""
PLANE_OFF_MARGIN = -1.0
"""Margin of a wall plane's pair while the planes are off [m]: a contact would need 1 m of penetration, and the
bounding-sphere test rejects the pair before its narrowphase (robot3d switches the planes on by the band's margin)."""
_BAND_HALF = 0.1e-3
"""Half-height of the straight part of the round peg's bottom band [m] (capsule+disc, capsule+mesh)."""
_TOP_THICK = 0.2e-3
"""Thickness of the round table's top ring [m] (≥ the edge radius, so that it closes the notch above the
walls): a thin ring is near the peg's bottom only when the bottom is at the table's level."""
_WALL_THICK = 1e-3
"""Radial thickness of the round hole's walls [m] (the hollow behind them and under the top is closed)."""


def _quat_about_y(angle: float) -> np.ndarray:
    """Unit quaternion (w, x, y, z) of a rotation by ``angle`` about +y."""
    return np.array([math.cos(angle / 2), 0.0, math.sin(angle / 2), 0.0])


_Y_UP = np.array([math.cos(-math.pi / 4), math.sin(-math.pi / 4), 0.0, 0.0])
"""Rotation by −90° about x: takes a primitive's local z axis (cylinder, mesh) to +y."""


# --- pegs -------------------------------------------------------------------------------------------
def _square_peg(g: _Dims3) -> str:
    """Box above the band; a bottom box narrower by r and four edge capsules (their ends: the corners)."""
    d, r, L = g.d, g.r, g.L
    out = _box("peg_body", [0, r + (L - r) / 2, 0], [d / 2, (L - r) / 2, d / 2])
    if r > 0:
        a = d / 2 - r
        out += _box("peg_bottom", [0, r / 2, 0], [a, r / 2, a])
        for s, tag in ((-1.0, "m"), (1.0, "p")):
            out += _capsule(f"peg_fillet_z{tag}", [-a, r, s * a], [a, r, s * a], r)  # along x, at z = ±a
            out += _capsule(f"peg_fillet_x{tag}", [s * a, r, -a], [s * a, r, a], r)  # along z, at x = ±a
    return out


def round_peg_profile(d: float, r: float, L: float, rings: int) -> list[tuple[float, float]]:
    """(radius, height) of the rings of the round peg's mesh, top to bottom: the top rim, then the
    fillet's quarter circle from (d/2, r) to (d/2 − r, 0) in ``rings`` segments [m]."""
    R = d / 2
    rows = [(R, L)]
    if r > 0:
        # vertices on the arc (a chord's sag, r (1 − cos(π/4·rings)), is inside it; the ends are exact)
        for a in np.linspace(0.0, math.pi / 2, rings + 1):
            rows.append((R - r + r * math.cos(a), r - r * math.sin(a)))
    else:
        rows.append((R, 0.0))
    return rows


def _prism_vertices(rows, sides: int) -> np.ndarray:
    """(len(rows)·sides, 3) vertices in the mesh's local frame (axis z), radii raised by half the
    facet sag so that a facet's mean radius is the nominal one."""
    phi = 2 * math.pi * (np.arange(sides) + 0.5) / sides  # a facet's middle at angle 0: faces ±x
    scale = 1.0 + 0.5 * (1.0 - math.cos(math.pi / sides))
    verts = []
    for radius, height in rows:
        rr = radius * scale
        verts += [(rr * math.cos(p), rr * math.sin(p), height) for p in phi]
    return np.array(verts)


def _mesh_asset(name: str, vertices: np.ndarray) -> str:
    return f'<mesh name="{name}" vertex="{_f(vertices.ravel())}"/>\n'


def _round_peg(g: _Dims3, cell: Cell3D) -> tuple[str, str]:
    """(assets, geoms) of the round peg (mesh and cylinder axes: local z, mapped to +y by _Y_UP)."""
    d, r, L, R = g.d, g.r, g.L, g.d / 2
    n = cell.peg_sides
    if cell.round_peg == "mesh" or (r == 0 and cell.round_peg != "capsule+disc"):
        verts = _prism_vertices(round_peg_profile(d, r, L, cell.fillet_rings), n)
        return (_mesh_asset("peg_mesh", verts),
                f'<geom name="peg_body" type="mesh" mesh="peg_mesh" quat="{_f(_Y_UP)}"{_WHOLE}/>\n')
    a = R + 0.1e-3  # the side capsule's axis starts here: its lower hemisphere lies inside the peg
    side = _capsule("peg_body", [0, a, 0], [0, L - R, 0], R, _PAIRED)
    if cell.round_peg == "capsule+mesh":
        # below the capsule's full radius, the collar (cylinder + fillet) for the edges, and a thin band at the
        # bottom for the rest: convex meshes (a torus is not a primitive)
        collar = _prism_vertices(round_peg_profile(d, r, a + 0.1e-3, cell.fillet_rings), n)
        band = _prism_vertices(round_peg_profile(d, r, r + 2 * _BAND_HALF, cell.fillet_rings), n)
        return (_mesh_asset("peg_collar_mesh", collar) + _mesh_asset("peg_band_mesh", band), side
                + f'<geom name="peg_collar" type="mesh" mesh="peg_collar_mesh" quat="{_f(_Y_UP)}"{_PAIRED}/>\n'
                + f'<geom name="peg_bottom" type="mesh" mesh="peg_band_mesh" quat="{_f(_Y_UP)}"{_BOTTOM}/>\n')
    if cell.round_peg == "capsule+disc":
        # cylinders of radius d/2 − r_f inflated by a contact margin r_f (the constraint acts at distance
        # < margin: a cylinder swept by a ball of radius r_f, i.e. with filleted rims): the collar, from the
        # tip to above the capsule's full radius, for the edges; a thin band at the bottom for the rest
        band_top = r + _BAND_HALF * 2
        return "", side + (
            f'<geom name="peg_collar" type="cylinder" fromto="0 {_f([r])} 0 0 {_f([a + 0.1e-3])} 0" '
            f'size="{_f([R - r])}" margin="{_f([r])}"{_PAIRED}/>\n'
            f'<geom name="peg_bottom" type="cylinder" fromto="0 {_f([r])} 0 0 {_f([band_top])} 0" '
            f'size="{_f([R - r])}" margin="{_f([r])}"{_BOTTOM}/>\n')
    body = (f'<geom name="peg_body" type="cylinder" pos="{_f([0, r + (L - r) / 2, 0])}" '
            f'size="{_f([R, (L - r) / 2])}" quat="{_f(_Y_UP)}"{_SIDE}/>\n')
    if cell.round_peg == "cylinder+mesh":
        verts = _prism_vertices(round_peg_profile(d, r, L, cell.fillet_rings)[1:], n)
        return (_mesh_asset("peg_fillet_mesh", verts),
                body + f'<geom name="peg_fillet" type="mesh" mesh="peg_fillet_mesh" quat="{_f(_Y_UP)}"{_WHOLE}/>\n')
    # cylinder+capsules: a bottom disc and an n-gon of capsules for the fillet's torus
    a = R - r
    out = body + (f'<geom name="peg_bottom" type="cylinder" pos="{_f([0, r / 2, 0])}" size="{_f([a, r / 2])}" '
                  f'quat="{_f(_Y_UP)}"{_WHOLE}/>\n')
    rv = a * (1.0 + 0.5 * (1.0 - math.cos(math.pi / n)))  # the capsules' axes: mean radius a
    for i in range(n):
        p0, p1 = 2 * math.pi * (i - 0.5) / n, 2 * math.pi * (i + 0.5) / n
        out += _capsule(f"peg_fillet_{i}", [rv * math.cos(p0), r, rv * math.sin(p0)],
                        [rv * math.cos(p1), r, rv * math.sin(p1)], r, _WHOLE)
    return "", out


# --- holes ------------------------------------------------------------------------------------------
def _square_hole(g: _Dims3) -> str:
    """Four walls with rounded top inner edges, the table around them, the floor."""
    D, H, rho, W = g.D, g.H, g.rho, g.W
    a = D / 2 + rho  # where the table's top begins, and the walls' half-length along the face
    span = (W - a) / 2
    out = ""
    for s, tag in ((-1.0, "m"), (1.0, "p")):
        # table: the ±x slabs between the ±z slabs, which run the table's full width
        out += _box(f"table_x{tag}", [s * (a + span), -H / 2, 0], [span, H / 2, a])
        out += _box(f"table_z{tag}", [0, -H / 2, s * (a + span)], [W, H / 2, span])
        if rho > 0:
            out += _box(f"wall_x{tag}", [s * (D / 2 + rho / 2), -(H + rho) / 2, 0], [rho / 2, (H - rho) / 2, a])
            out += _box(f"wall_z{tag}", [0, -(H + rho) / 2, s * (D / 2 + rho / 2)], [a, (H - rho) / 2, rho / 2])
            out += _capsule(f"edge_x{tag}", [s * a, -rho, -a], [s * a, -rho, a], rho)
            out += _capsule(f"edge_z{tag}", [-a, -rho, s * a], [a, -rho, s * a], rho)
    return out


def round_hole_outer(g: _Dims3, segments: int) -> tuple[float, float]:
    """(S, R_out): half-width of the table's square cut-out and the ring's outer radius [m], so
    that the ring's outer polygon covers the cut-out's corners."""
    S = g.D / 2 + g.rho + 1e-3
    return S, S * math.sqrt(2) / math.cos(math.pi / segments) + 0.5e-3


def _round_hole(g: _Dims3, segments: int, paired: bool) -> str:
    """A ring of box walls tangent to the radius D/2, their edge capsules and table boxes, the slabs; ``paired``:
    the edges and the planes collide only through explicit pairs (BAND_PEGS)."""
    D, H, rho, W = g.D, g.H, g.rho, g.W
    R = D / 2
    S, R_out = round_hole_outer(g, segments)
    t = math.tan(math.pi / segments)
    out = ""
    for i in range(segments):
        phi = 2 * math.pi * i / segments  # the wall's middle at angle phi from +x toward +z
        q = _quat_about_y(-phi)  # local x -> (cos φ, 0, sin φ): local x radial, local z tangential
        e = np.array([math.cos(phi), 0.0, math.sin(phi)])
        tang = np.array([-math.sin(phi), 0.0, math.cos(phi)])
        a = R + rho
        if rho > 0:
            c = a * e + np.array([0.0, -rho, 0.0])
            out += _capsule(f"edge_{i}", c - a * t * tang, c + a * t * tang, rho, _PAIRED if paired else _ONLY_SIDE)
        w = max(_WALL_THICK, rho)
        out += _box(f"wall_{i}", (R + w / 2) * e + [0, -(H + rho) / 2, 0], [w / 2, (H - rho) / 2, (R + w) * t], q,
                    _ONLY_BOTTOM)
        # the wall's face as a plane (solid beyond it), for a bottom band wholly below the walls' top, where the
        # plane and the box are the same (robot3d). Paired: met through its pair, switched by the pair's margin;
        # else compiled collidable (MuJoCo leaves geoms that collide with nothing out of its bounding-volume
        # tree) and switched off by build_model3d, on by the robot
        plane_filter = _PAIRED if paired else _ONLY_BOTTOM
        out += (f'<geom name="plane_{i}" type="plane" pos="{_f(R * e + [0, -(H + rho) / 2, 0])}" '
                f'zaxis="{_f(-e)}" size="{_f([(H - rho) / 2, R * t, 1e-3])}"{plane_filter} group="3"/>\n')
        top = max(_TOP_THICK, 2 * rho)
        out += _box(f"top_{i}", ((a + R_out) / 2) * e + [0, -top / 2, 0], [(R_out - a) / 2, top / 2, R_out * t], q,
                    _ONLY_BOTTOM)
    span = (W - S) / 2
    for s, tag in ((-1.0, "m"), (1.0, "p")):
        out += _box(f"table_x{tag}", [s * (S + span), -H / 2, 0], [span, H / 2, S], extra=_ONLY_BOTTOM)
        out += _box(f"table_z{tag}", [0, -H / 2, s * (S + span)], [W, H / 2, span], extra=_ONLY_BOTTOM)
    return out


def _round_pairs(task: TaskConfig, physics: PhysicsConfig, segments: int, margins: dict[str, float]) -> str:
    """The explicit pairs of a BAND_PEGS round cell: every edge with the side and the collar, every wall plane with
    the band (its margin PLANE_OFF_MARGIN: off until robot3d switches it on). ``margins``: the peg geoms' contact
    margins [m]. A pair's parameters are the ones MuJoCo mixes for a dynamic contact of the two geoms (the same
    solref, solimp and friction on both, margin their maximum; the hole's geoms have margin 0): a paired contact
    is the dynamic one."""
    mu = task.friction
    friction = _f([mu, mu, SPIN_FRICTION, ROLL_FRICTION, ROLL_FRICTION])
    common = f'condim="3" friction="{friction}" solref="{physics.solref}" solimp="{physics.solimp}"'
    out = ""
    for i in range(segments):
        if task.edge_radius_mm > 0:
            for geom in ("peg_body", "peg_collar"):
                out += (f'    <pair name="edge_{i}_{geom}" geom1="edge_{i}" geom2="{geom}" {common} '
                        f'margin="{_f([margins[geom]])}"/>\n')
        out += (f'    <pair name="plane_{i}" geom1="plane_{i}" geom2="peg_bottom" {common} '
                f'margin="{PLANE_OFF_MARGIN}"/>\n')
    return out


# --- the model --------------------------------------------------------------------------------------
def _actuators(physics: PhysicsConfig) -> str:
    """One filtered affine spring per DOF; gain and bias zero here, the robot sets them every step."""
    springs = "".join(
        f'    <general name="spring_{dof}" joint="{dof}" dyntype="filterexact" dynprm="{physics.reference_filter_s}"'
        f' gaintype="fixed" gainprm="0" biastype="affine" biasprm="0 0 0"/>\n'
        for dof in DOFS
    )
    return f"  <actuator>\n{springs}  </actuator>\n"


def build_mjcf3d(task: TaskConfig, cell: Cell3D | None = None, physics: PhysicsConfig | None = None) -> str:
    """The MJCF string of a 3D cell; every length from the TaskConfig, converted to metres."""
    cell = cell or Cell3D()
    physics = physics or PhysicsConfig()
    g = _Dims3.of(task)
    pairs = ""
    if cell.shape == "square":
        assets, peg = "", _square_peg(g)
        hole = _square_hole(g)
    else:
        assets, peg = _round_peg(g, cell)
        paired = cell.round_peg in BAND_PEGS
        hole = _round_hole(g, cell.hole_segments, paired)
        if paired:
            inflated = g.r if cell.round_peg == "capsule+disc" else 0.0  # the collar's margin (_round_peg)
            pairs = _round_pairs(task, physics, cell.hole_segments, {"peg_body": 0.0, "peg_collar": inflated})
    floor_filter = _ONLY_BOTTOM if cell.shape == "round" else ""
    hole += _box("hole_floor", [0, -g.H - g.floor_thick / 2, 0], [g.W, g.floor_thick / 2, g.W], extra=floor_filter)
    asset = f"  <asset>\n    {assets}  </asset>\n" if assets else ""
    inertia = physics.peg_inertia
    return f"""
<mujoco model="vcskill_peg_in_hole_3d_{cell.shape}">
{_options_and_defaults(task, physics)}{asset}  <worldbody>
    <body name="hole" pos="0 0 0">
      {hole}    </body>
    <body name="peg" pos="0 0 0">
      <inertial pos="0 {g.cc} 0" mass="{physics.peg_mass}" diaginertia="{inertia} {inertia} {inertia}"/>
      <joint name="x" type="slide" axis="1 0 0"/>
      <joint name="y" type="slide" axis="0 1 0"/>
      <joint name="z" type="slide" axis="0 0 1"/>
      <joint name="rx" type="hinge" axis="1 0 0" pos="0 {g.cc} 0"/>
      <joint name="ry" type="hinge" axis="0 1 0" pos="0 {g.cc} 0"/>
      <joint name="rz" type="hinge" axis="0 0 1" pos="0 {g.cc} 0"/>
      {peg}    </body>
  </worldbody>
  <contact>
    <exclude body1="hole" body2="hole"/>
{pairs}  </contact>
{_actuators(physics)}</mujoco>
"""


def build_model3d(task: TaskConfig, cell: Cell3D | None = None, physics: PhysicsConfig | None = None) -> mujoco.MjModel:
    """Compile a 3D cell (the round hole's wall planes switched off: its boxes are right everywhere). A fresh
    copy each call (the robot writes gains, damping, the hole's offset into it); compiled once per MJCF (the
    round peg's convex hulls take ~0.1 s)."""
    return copy.copy(_compiled(_mjcf_cached(task, cell or Cell3D(), physics or PhysicsConfig())))


@functools.lru_cache(maxsize=16)
def _mjcf_cached(task: TaskConfig, cell: Cell3D, physics: PhysicsConfig) -> str:
    return build_mjcf3d(task, cell, physics)


@functools.lru_cache(maxsize=16)
def _compiled(mjcf: str) -> mujoco.MjModel:
    model = mujoco.MjModel.from_xml_string(mjcf)
    model.geom_conaffinity[plane_geoms(model)] = 0
    return model


def plane_pairs(model: mujoco.MjModel) -> np.ndarray:
    """Ids of the explicit pairs of the round hole's wall planes with the band (empty without them)."""
    return np.array([i for i in range(model.npair) if model.pair(i).name.startswith("plane_")], dtype=int)


def plane_geoms(model: mujoco.MjModel) -> np.ndarray:
    """Ids of the round hole's wall planes (empty for the square cell)."""
    return np.array([i for i in range(model.ngeom) if model.geom(i).name.startswith("plane_")], dtype=int)
