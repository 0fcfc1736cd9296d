"""TaskConfig: the peg-in-hole task of the paper, its limits and reward weights.

Numbers default to the paper: geometry of §IV.A, limits of its parameter table
(§III.D, "Table I — specific parameters of LBC"), reward weights of eq. (10),
T = 100 steps. Fields carry their unit in the name when it is not SI; the
properties return SI arrays (m, rad, N, N·m, N/m, N·m/rad) in the task's DOF order: planar
(x, y, w) or spatial (x, y, z, r_x, r_y, r_z) (``dofs``, issue 21). Every size below is the task's:
n DOFs, state (8) of 4n + 1 entries, action (2) of 2n; the module constants OBS_DIM, ACT_DIM,
OBS_SLICES and ACTION_NAMES are the planar case (n = 3).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

import numpy as np

from vcskill.errors import UsageError

#: Observation layout of eq. (8) of the planar task: name -> slice into the 13-vector (any task:
#: ``TaskConfig.obs_slices``).
OBS_SLICES = {
    "e": slice(0, 3),
    "f": slice(3, 6),
    "df": slice(6, 9),
    "dx": slice(9, 12),
    "xi": slice(12, 13),
}
OBS_DIM = 13
EXTRA_OBS = ("tilt", "position")
"""Entries a TaskConfig may append to observation (8), for the learner only, in this order after the
state: the measured tilt (``observe_tilt``; one entry planar, two spatial: ``TaskConfig.tilt_dofs``) and
the measured lateral tip position (``observe_position``, planar only)."""
TARE_SAMPLES = 100
"""Readings averaged by the sensor tare (TaskConfig.tare_sensor): 0.1 s at 1 kHz."""
ACT_DIM = 6
ACTION_NAMES = ("dx_d", "dy_d", "dw_d", "k_x", "k_y", "k_w")
"""The planar action's entries, eq. (2): [Δx_d, Δy_d, Δw_d, k_x, k_y, k_w] (any task: ``action_names``)."""
DOF_SETS = {"planar": ("x", "y", "w"), "spatial": ("x", "y", "z", "rx", "ry", "rz")}
"""The DOFs of a task (``TaskConfig.dofs``), in pose order. Planar: the plane oxy, y vertical (+y the
hole's opening), w the tilt about z. Spatial: the 3D cells of sim/model3d.py, whose section z = 0 is the
planar cell: x, z lateral, y vertical, then the intrinsic X-Y-Z hinge angles (r_y the yaw about the
peg's axis; planar w = r_z)."""
DOF_KINDS = {"planar": (0, 1, 2), "spatial": (0, 1, 0, 2, 2, 2)}
"""Each DOF as the planar DOF whose limits (eq. 3, 4), noise scale and planner settings it takes: 0 a
lateral translation (like x), 1 the vertical (y), 2 a rotation (like w)."""
D4_MATRICES = {
    "identity": ((1, 0), (0, 1)),
    "quarter turn": ((0, -1), (1, 0)),
    "half turn": ((-1, 0), (0, -1)),
    "three-quarter turn": ((0, 1), (-1, 0)),
    "mirror x": ((-1, 0), (0, 1)),
    "mirror z": ((1, 0), (0, -1)),
    "mirror diagonal": ((0, 1), (1, 0)),
    "mirror antidiagonal": ((0, -1), (-1, 0)),
}
"""The 8 elements of D4 as signed permutations Q of the lateral coordinates (x, z): (x, z) → Q (x, z); the
symmetry group of the spatial cells (vcskill.agents.symmetry, vcskill.rollout.transform_start)."""

SHAPES = ("square", "round")
"""Peg and hole cross-sections (``TaskConfig.shape``); the planar task is the square's section."""


class ConfigError(UsageError):
    """A configuration field has a value that makes no physical sense."""

    def __init__(self, field_name: str, message: str):
        super().__init__(f"{field_name}: {message}")
        self.field_name = field_name


@dataclass(frozen=True)
class TaskConfig:
    """Geometry, limits and reward of the peg-in-hole task (paper §II, §III, §IV.A): planar (the
    paper's) or spatial (issue 21)."""

    # --- degrees of freedom and cell (issue 21) ---
    dofs: str = "planar"
    """'planar' (x, y, w: the paper's 2D task) or 'spatial' (x, y, z, r_x, r_y, r_z: the 3D cells of
    sim/model3d.py). DOF_SETS; every array of the task is sized by it."""
    shape: str = "square"
    """Peg and hole cross-section, 'square' (d × d in D × D) or 'round' (⌀ d in ⌀ D; spatial only)."""
    yaw_range_deg: float = 0.5
    """Spatial square peg: the start's yaw error about the peg's axis ~ U(−a, a) (the robot's ±0.5°
    orientation error of §IV.A about the axis the planar task cannot show; docs/task.md, "3D")."""

    # --- geometry (§IV.A) ---
    peg_width_mm: float = 23.00
    """Peg width d."""
    hole_width_mm: float = 23.04
    """Hole width D (0.04 mm clearance with the default peg)."""
    hole_depth_mm: float = 36.0
    """Hole depth H; the floor of the hole is this far below the mouth."""
    fillet_mm: float = 0.5
    """Radius of the fillet on the peg's two bottom corners."""
    peg_length_mm: float = 60.0
    """Peg length along its axis (free in the paper)."""
    peg_thickness_mm: float = 15.0
    """Peg thickness normal to the assembly plane (free in the paper)."""
    edge_radius_mm: float = 0.1
    """Radius of the rounded top inner edges of the hole (DESIGN.md physics notes). With a chamfer
    (``chamfer_mm > 0``) it rounds the chamfer's two 135° corners instead (0: sharp corners)."""
    chamfer_mm: float = 0.0
    """Leg length of a 45° chamfer on the hole's top inner edges (0: no chamfer, the edge is rounded
    by ``edge_radius_mm``). Machined lead-in chamfers are typically 0.2–2 mm (docs/task.md, "The cell")."""
    table_half_width_mm: float = 120.0
    """The hole is a slot in a table this wide on each side of the axis."""
    friction: float = 0.2
    """Coulomb friction coefficient, steel on steel."""
    compliance_center_mm: float = 0.0
    """Height of the compliance centre above the peg tip (0 = tip, DESIGN.md)."""

    # --- limits (paper's parameter table, eq. 3 and 4) ---
    force_limit_xy_N: float = 40.0
    """f_x^Lmt = f_y^Lmt."""
    torque_limit_Nm: float = 5.0
    """m_w^Lmt."""
    max_step_xy_mm: float = 1.0
    """Δx_d^Lmt = Δy_d^Lmt."""
    max_step_w_deg: float = 2.0
    """Δw_d^Lmt."""
    max_stiffness_xy_N_per_m: float = 4000.0
    """k_x^Lmt = k_y^Lmt."""
    max_stiffness_w_Nm_per_rad: float = 200.0
    """k_w^Lmt."""

    # --- beyond the paper: the controller's answer to a stall, as LPPR's to an overload ---
    stall_escape_after: int = 0
    """The stall escape (beyond the paper; 0 = off): once the tip is inside the hole (deeper than 1 mm)
    and has not sunk 0.01 mm for this many steps in a row, the controller pushes for
    ``vcskill.safety.ESCAPE_STEPS`` steps in place of the learner — −Δy^Lmt a step, ESCAPE_STIFFNESS —
    as LPPR acts in place of it on an overload, and its steps are not stored for the learner. A
    deterministic policy that stops pushing in a stalled state holds it to the time-out
    (docs/search.md, "Why the learned policy fails a misaligned hole")."""
    stall_escape_frees_rotation: bool = False
    """The stall escape's push also moves the rotation reference onto the pose (at most Δw^Lmt a step), so
    its soft k_w commands no moment and the hole's walls turn the peg onto their axis; false = the
    rotation reference stays where the learner left it (docs/search.md, "Session 18")."""
    stall_escape_upright_above_deg: float = 0.0
    """With the freed rotation (without it, this does nothing) and > 0: while the peg's tilt exceeds this
    (the norm of its tilt angles, the tilt to first order), the push turns the tilt references towards
    upright (0, at most Δw^Lmt a step each) instead of onto the pose. A peg tilted past any hole axis the
    cell has stalls at the mouth in two-point contact with ℓ < μd, Whitney's wedging condition; the pose
    holds it there, a turn towards the hole's axis opens the contact (docs/search.md, "Session 19").
    0 = always onto the pose."""

    # --- reward (eq. 10, 11) and episode ---
    reward_weights: tuple[float, float, float] = (1.0, 1.0, 0.1)
    """(w_dis, w_f, w_stf) of eq. (10)."""
    success_depth_fraction: float = 0.98
    """ξ above this is success, eq. (11)."""
    max_steps: int = 100
    """T, steps per episode before truncation."""

    # --- allowable workspace (pseudo absorbing state, §III.A) ---
    workspace_lateral_mm: float = 10.0
    """Tip farther than this from the hole axis leaves the workspace."""
    workspace_above_mm: float = 10.0
    """Tip higher than this above the mouth leaves the workspace."""
    workspace_angle_deg: float = 15.0
    """|w| beyond this leaves the workspace."""

    # --- starting state ---
    train_angle_range_deg: float = 3.0
    """Training tilt e_w ~ U(-a, a) (§IV.B)."""
    hole_offset_range_mm: float = 0.5
    """Unobserved lateral hole offset ~ U(-r, r): the robot's position error (§IV.A)."""
    start_gap_mm: float = 0.3
    """Height of the peg's lowest point above the mouth at reset."""
    start_reference: str = "pose"
    """Where the reference starts at a fresh start: 'pose' (on the tilted pose, zero force: our
    reading) or 'axis' (upright on the hole's axis, so e_w = −tilt in the first observation: the
    reading the paper's symbol "initial angle error e_w" suggests; docs/task.md)."""
    observe_tilt: bool = False
    """Append the measured tilt of the peg (forward kinematics, in the robot's frame — the nominal hole axis,
    not a misaligned hole's (``hole_axis_deg``); normalized by workspace_angle_deg) to observation (8), for
    the learner only — the models and the planner see (8).
    Planar: w, a 14th entry; spatial: the tilt about x and about z, two entries after the 25
    (``vcskill.sim.robot3d.tilt_vector``). Not the paper's (False); docs/task.md, "Observation"."""
    force_noise_N: float = 0.0
    """Standard deviation of Gaussian noise on the sensed force (torque noise scales by
    torque_limit/force_limit)."""
    observe_position: bool = False
    """Append the measured lateral tip position x against the nominal hole axis (forward kinematics:
    the robot does not know the hole offset; normalized by workspace_lateral_mm) to the observation,
    after the tilt entry when observe_tilt, for the learner only (``extra_obs_index``)."""

    # --- the cell: what a real robot differs in (docs/task.md, "The cell") ---
    sensor_bias_N: float = 0.0
    """Force/torque sensor bias range b: per fresh start each DOF's bias is drawn from U(−b, b) (the
    torque's scaled by torque_limit/force_limit) and added to the sensed wrench only — never to the
    physics. Not observed."""
    tare_sensor: bool = False
    """Zero the force/torque sensor at every fresh start, in free space with the reference on the
    pose (what a real cell does before an insertion): the episode's readings have the average of
    TARE_SAMPLES readings (bias + noise) taken off. A recovered start keeps the last tare."""
    stiffness_error: float = 0.0
    """Stiffness-tracking error range e: per fresh start ε_i ~ U(−e, e) per DOF, and the robot realizes
    K(1 + ε) where the learner commands K. The sensed wrench is the realized spring wrench."""
    hole_axis_deg: float = 0.0
    """Hole-axis misalignment range a: per fresh start the hole is rotated about its mouth's centre by
    α ~ U(−a, a) (out-of-plane axis, counter-clockwise positive), unknown to the learner."""
    randomize: dict = field(default_factory=dict)
    """Per-episode randomization: field name -> [low, high]; each fresh start draws every listed field
    uniformly (``RANDOMIZABLE`` lists the fields that may be drawn), e.g. {"friction": [0.1, 0.6]}."""

    # --- episodes ---
    max_recoveries_in_a_row: int = 3
    """After this many LPPR-recovered starts in a row, reset draws a fresh start."""

    extra: dict = field(default_factory=dict, compare=False, repr=False)
    """Free-form metadata carried with the config (not used by the physics)."""

    def __post_init__(self):
        positive = [
            "peg_width_mm", "hole_width_mm", "hole_depth_mm", "peg_length_mm",
            "peg_thickness_mm", "table_half_width_mm", "force_limit_xy_N",
            "torque_limit_Nm", "max_step_xy_mm", "max_step_w_deg",
            "max_stiffness_xy_N_per_m", "max_stiffness_w_Nm_per_rad",
            "workspace_lateral_mm", "workspace_above_mm", "workspace_angle_deg",
        ]
        for name in positive:
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ConfigError(name, f"must be a positive finite number, got {value!r}")
        non_negative = [
            "fillet_mm", "edge_radius_mm", "friction", "compliance_center_mm",
            "train_angle_range_deg", "hole_offset_range_mm", "start_gap_mm", "force_noise_N",
            "chamfer_mm", "sensor_bias_N", "stiffness_error", "hole_axis_deg", "yaw_range_deg",
            "stall_escape_upright_above_deg",
        ]
        for name in non_negative:
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0):
                raise ConfigError(name, f"must be a non-negative finite number, got {value!r}")
        if self.hole_width_mm <= self.peg_width_mm:
            raise ConfigError(
                "hole_width_mm",
                f"hole ({self.hole_width_mm} mm) must be wider than the peg ({self.peg_width_mm} mm)",
            )
        if 2 * self.fillet_mm >= self.peg_width_mm:
            raise ConfigError("fillet_mm", "two fillets must fit across the peg width")
        if self.peg_length_mm <= self.hole_depth_mm:
            raise ConfigError("peg_length_mm", "the peg must be longer than the hole is deep")
        if not 0 < self.success_depth_fraction <= 1:
            raise ConfigError("success_depth_fraction", "must lie in (0, 1]")
        if not (isinstance(self.stall_escape_after, int) and not isinstance(self.stall_escape_after, bool)
                and self.stall_escape_after >= 0):
            raise ConfigError("stall_escape_after", f"must be a non-negative integer, got {self.stall_escape_after!r}")
        if not (isinstance(self.max_steps, int) and self.max_steps > 0):
            raise ConfigError("max_steps", f"must be a positive integer, got {self.max_steps!r}")
        if len(self.reward_weights) != 3 or any(w < 0 for w in self.reward_weights):
            raise ConfigError("reward_weights", "must be three non-negative numbers")
        if self.start_reference not in ("pose", "axis"):
            raise ConfigError("start_reference", f"must be 'pose' or 'axis', got {self.start_reference!r}")
        if self.workspace_angle_deg >= 90:
            raise ConfigError("workspace_angle_deg", "must be below 90°")
        for name in ("observe_tilt", "observe_position", "tare_sensor", "stall_escape_frees_rotation"):
            if not isinstance(getattr(self, name), bool):
                raise ConfigError(name, f"must be true or false, got {getattr(self, name)!r}")
        if self.stall_escape_upright_above_deg >= 90:
            raise ConfigError("stall_escape_upright_above_deg", "must be below 90°")
        if self.stiffness_error >= 1:
            raise ConfigError("stiffness_error", "must be below 1 (the realized stiffness K(1 + ε) stays ≥ 0)")
        if self.hole_axis_deg >= 45:
            raise ConfigError("hole_axis_deg", "must be below 45°")
        if self.chamfer_mm > 0:
            if self.chamfer_mm >= self.hole_depth_mm:
                raise ConfigError("chamfer_mm", "must be shallower than the hole is deep")
            # the flat face left between the two rounded 135° corners: c√2 − 2ρ tan(22.5°) > 0
            if self.chamfer_mm * math.sqrt(2) <= 2 * self.edge_radius_mm * (math.sqrt(2) - 1):
                raise ConfigError("chamfer_mm", f"a {self.chamfer_mm} mm chamfer has no flat face left between "
                                  f"its corners rounded by edge_radius_mm = {self.edge_radius_mm}")
        if self.dofs not in DOF_SETS:
            raise ConfigError("dofs", f"must be one of {tuple(DOF_SETS)}, got {self.dofs!r}")
        if self.shape not in SHAPES:
            raise ConfigError("shape", f"must be one of {SHAPES}, got {self.shape!r}")
        if self.dofs == "planar" and self.shape != "square":
            raise ConfigError("shape", "the planar task is the square's section; a round peg needs dofs = 'spatial'")
        if self.dofs == "spatial":
            if self.observe_position:
                raise ConfigError("observe_position", "not available with dofs = 'spatial' (planar only: the "
                                  "3D cells have no lateral-position entry yet; observe_tilt is available)")
            for name in ("hole_axis_deg", "chamfer_mm"):
                if getattr(self, name) > 0:
                    raise ConfigError(name, "not available with dofs = 'spatial' (the 3D cells have neither)")
            if self.yaw_range_deg >= self.workspace_angle_deg:
                raise ConfigError("yaw_range_deg", "must be inside the workspace angle")
        object.__setattr__(self, "randomize", self._checked_randomize())

    def _checked_randomize(self) -> dict:
        """``randomize`` as {field: (low, high)} floats, every range checked: a known randomizable field,
        low ≤ high, and a valid config at every corner of the ranges."""
        if not isinstance(self.randomize, dict):
            raise ConfigError("randomize", f"must be a table of field = [low, high], got {self.randomize!r}")
        ranges = {}
        for key, value in self.randomize.items():
            name = f"randomize.{key}"
            if key not in RANDOMIZABLE:
                raise ConfigError(name, "not a field that can be drawn per episode; these can: "
                                  + ", ".join(RANDOMIZABLE))
            if (isinstance(value, (str, bytes)) or not hasattr(value, "__len__") or len(value) != 2
                    or not all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
                               for v in value)):
                raise ConfigError(name, f"must be [low, high], two finite numbers, got {value!r}")
            low, high = float(value[0]), float(value[1])
            if low > high:
                raise ConfigError(name, f"low {low} is above high {high}")
            ranges[key] = (low, high)
        if not ranges:
            return ranges
        names = sorted(ranges)
        if len(names) <= 8:  # every corner of the box of ranges (the extremes of the checks above)
            corners = [[ranges[k][(i >> j) & 1] for j, k in enumerate(names)] for i in range(2 ** len(names))]
        else:
            corners = [[ranges[k][i] for k in names] for i in (0, 1)]
        for corner in corners:
            try:
                dataclasses.replace(self, randomize={}, **dict(zip(names, corner, strict=True)))
            except ConfigError as exc:
                raise ConfigError(f"randomize.{exc.field_name}" if exc.field_name in ranges else "randomize",
                                  f"the ranges allow an invalid cell: {exc}") from None
        return ranges

    def __hash__(self):
        return hash(tuple(
            tuple(sorted(value.items())) if isinstance(value, dict) else value
            for value in (getattr(self, f.name) for f in dataclasses.fields(self) if f.compare)
        ))

    # --- degrees of freedom -------------------------------------------------------
    @property
    def dof_names(self) -> tuple[str, ...]:
        """The DOFs in pose order (DOF_SETS)."""
        return DOF_SETS[self.dofs]

    @property
    def n_dof(self) -> int:
        """n, the number of DOFs: 3 planar, 6 spatial."""
        return len(DOF_KINDS[self.dofs])

    @property
    def dof_kinds(self) -> tuple[int, ...]:
        """Each DOF as the planar DOF (0 x, 1 y, 2 w) whose limits and settings it takes (DOF_KINDS)."""
        return DOF_KINDS[self.dofs]

    @property
    def rotational(self) -> np.ndarray:
        """Indices of the rotational DOFs (planar: [2]; spatial: [3, 4, 5])."""
        return np.array([i for i, kind in enumerate(self.dof_kinds) if kind == 2])

    @property
    def tilt_dofs(self) -> np.ndarray:
        """The DOFs the peg tilts about, in the order of the measured tilt's entries (observe_tilt): planar
        [2] (w); spatial [3, 5] (r_x, r_z, the two horizontal axes; r_y is the yaw about the peg's axis)."""
        return np.array([2]) if self.dofs == "planar" else np.array([3, 5])

    def per_dof(self, planar_values) -> np.ndarray:
        """A per-DOF array from values given per planar DOF (x, y, w), shape (3,) -> (n,): each DOF takes
        its kind's value (DOF_KINDS); values already of length n are returned as an array unchanged."""
        values = np.asarray(planar_values, dtype=float)
        if values.shape == (self.n_dof,):
            return values
        if values.shape != (3,):
            raise ValueError(f"expected 3 values (x, y, w) or {self.n_dof} (one per DOF), got shape {values.shape}")
        return values[list(self.dof_kinds)]

    def per_action(self, planar_values) -> np.ndarray:
        """A per-action-entry array from values given for the planar action (6,) -> (2n,) (``per_dof`` of
        the step half and of the stiffness half); values of length 2n are returned unchanged."""
        values = np.asarray(planar_values, dtype=float)
        if values.shape == (self.act_dim,):
            return values
        if values.shape != (6,):
            raise ValueError(f"expected 6 values (the planar action) or {self.act_dim}, got shape {values.shape}")
        return np.concatenate([self.per_dof(values[:3]), self.per_dof(values[3:])])

    @property
    def state_dim(self) -> int:
        """Length of the state (8): e, f, Δf, Δx per DOF and ξ, 4n + 1 (13 planar, 25 spatial)."""
        return 4 * self.n_dof + 1

    @property
    def act_dim(self) -> int:
        """Length of the action (2): [Δx_d (n), k (n)], 2n (6 planar, 12 spatial)."""
        return 2 * self.n_dof

    @property
    def obs_slices(self) -> dict[str, slice]:
        """Layout of the state (8): name -> slice (e, f, df, dx of n entries, xi of one)."""
        n = self.n_dof
        return {"e": slice(0, n), "f": slice(n, 2 * n), "df": slice(2 * n, 3 * n), "dx": slice(3 * n, 4 * n),
                "xi": slice(4 * n, 4 * n + 1)}

    @property
    def dy_index(self) -> int:
        """Index of Δy (the vertical motion of eq. 10) in the state (8)."""
        return 3 * self.n_dof + 1

    @property
    def xi_index(self) -> int:
        """Index of ξ in the state (8)."""
        return 4 * self.n_dof

    @property
    def action_names(self) -> tuple[str, ...]:
        """The action's entries, eq. (2): Δ of each DOF's reference, then each DOF's stiffness."""
        if self.dofs == "planar":
            return ACTION_NAMES
        return tuple(f"d{name}_d" for name in self.dof_names) + tuple(f"k_{name}" for name in self.dof_names)

    # --- SI views -----------------------------------------------------------
    @property
    def force_limit(self) -> np.ndarray:
        """f^upperLmt of eq. (4), shape (n,): [N] per translation, [N·m] per rotation."""
        return np.array([self.force_limit_xy_N, self.force_limit_xy_N, self.torque_limit_Nm])[list(self.dof_kinds)]

    @property
    def step_limit(self) -> np.ndarray:
        """Δx_d^Lmt of eq. (3), shape (n,): [m] per translation, [rad] per rotation."""
        return np.array(
            [self.max_step_xy_mm * 1e-3, self.max_step_xy_mm * 1e-3, math.radians(self.max_step_w_deg)]
        )[list(self.dof_kinds)]

    @property
    def stiffness_limit(self) -> np.ndarray:
        """k^Lmt of eq. (3), shape (n,): [N/m] per translation, [N·m/rad] per rotation."""
        return np.array(
            [self.max_stiffness_xy_N_per_m, self.max_stiffness_xy_N_per_m, self.max_stiffness_w_Nm_per_rad]
        )[list(self.dof_kinds)]

    @property
    def wrench_scale(self) -> np.ndarray:
        """Per DOF, 1 for a force and torque_limit/force_limit for a torque (noise and bias scale), (n,)."""
        return np.array([1.0, 1.0, self.torque_limit_Nm / self.force_limit_xy_N])[list(self.dof_kinds)]

    @property
    def action_low(self) -> np.ndarray:
        """a^lowerLmt of eq. (3), shape (2n,)."""
        return np.concatenate([-self.step_limit, np.zeros(self.n_dof)])

    @property
    def action_high(self) -> np.ndarray:
        """a^upperLmt of eq. (3), shape (2n,)."""
        return np.concatenate([self.step_limit, self.stiffness_limit])

    @property
    def deviation_scale(self) -> np.ndarray:
        """f^Lmt / k^Lmt: the deviation at which the stiffest spring reaches the limit [m, m, rad]."""
        return self.force_limit / self.stiffness_limit

    @property
    def obs_scale(self) -> np.ndarray:
        """Divide a physical observation (8) by this to normalize it, shape (4n + 1,)."""
        return np.concatenate(
            [self.deviation_scale, self.force_limit, self.force_limit, self.step_limit, [1.0]]
        )

    @property
    def tilt_scale(self) -> float:
        """Divide the measured tilt [rad] by this to normalize it (observe_tilt): the workspace angle."""
        return math.radians(self.workspace_angle_deg)

    @property
    def position_scale(self) -> float:
        """Divide the measured lateral tip position [m] by this to normalize it (observe_position)."""
        return self.workspace_lateral_mm * 1e-3

    @property
    def extra_obs(self) -> tuple[str, ...]:
        """The entries appended to observation (8), in order (a subsequence of EXTRA_OBS)."""
        return tuple(name for name, on in zip(EXTRA_OBS, (self.observe_tilt, self.observe_position), strict=True)
                     if on)

    def extra_obs_width(self, name: str) -> int:
        """How many numbers an appended entry takes: the tilt one per tilt DOF (1 planar, 2 spatial), the
        position 1."""
        if name not in EXTRA_OBS:
            raise ValueError(f"unknown extra observation {name!r}; there are {EXTRA_OBS}")
        return len(self.tilt_dofs) if name == "tilt" else 1

    @property
    def obs_dim(self) -> int:
        """Length of the env's observation: the state (8) (13 planar, 25 spatial), plus the appended entries
        (planar: one each for observe_tilt and observe_position; spatial: two for observe_tilt)."""
        return self.state_dim + sum(self.extra_obs_width(name) for name in self.extra_obs)

    @property
    def hole_depth(self) -> float:
        """H [m]."""
        return self.hole_depth_mm * 1e-3

    @property
    def clearance(self) -> float:
        """D − d [m]."""
        return (self.hole_width_mm - self.peg_width_mm) * 1e-3

    def replace(self, **changes) -> TaskConfig:
        """A copy with some fields changed (validated again)."""
        return dataclasses.replace(self, **changes)

    def updated(self, changes: dict) -> TaskConfig:
        """A copy with ``changes`` as read from TOML or a command line (lists for tuples); an unknown
        field is a ConfigError naming it (``from_dict``)."""
        return type(self).from_dict({**self.to_dict(), **changes})

    @classmethod
    def from_dict(cls, values: dict) -> TaskConfig:
        """Build from a mapping (e.g. a TOML table); unknown keys are an error naming the key."""
        known = {f.name for f in dataclasses.fields(cls)}
        for key in values:
            if key == "eta":
                raise ConfigError(key, "η is no longer a task field: it is the planner's "
                                  "(vcskill.planning.settings; guide.planner and guide.eta in a TrainConfig)")
            if key not in known:
                raise ConfigError(key, "unknown TaskConfig field")
        converted = dict(values)
        for key in ("reward_weights",):
            if key in converted:
                converted[key] = tuple(converted[key])
        if "randomize" in converted and isinstance(converted["randomize"], dict):
            converted["randomize"] = dict(converted["randomize"])  # checked and made (low, high) by the config
        return cls(**converted)

    def to_dict(self) -> dict:
        values = dataclasses.asdict(self)
        values.pop("extra")
        return values


RANDOMIZABLE = ("friction", "hole_width_mm", "peg_width_mm", "edge_radius_mm", "chamfer_mm", "force_noise_N",
                "compliance_center_mm")
"""Fields ``TaskConfig.randomize`` may draw per episode: the contact, the cell's tolerances and where the robot's
compliance centre sits (the start is placed from the drawn cell, and the pose is the tip's at w = 0 for any
centre, so the goal does not move). The others change the task's definition (limits, reward, depth H that ξ
divides by, the start) or are ranges themselves (bias, stiffness error, hole axis, offset), and are refused."""

GEOMETRY_FIELDS = ("dofs", "shape", "peg_width_mm", "hole_width_mm", "hole_depth_mm", "fillet_mm", "peg_length_mm",
                   "peg_thickness_mm", "edge_radius_mm", "chamfer_mm", "table_half_width_mm",
                   "compliance_center_mm")
"""The fields the MJCF's geometry is built from (friction is set in the compiled model in place)."""


def extra_obs_slice(task: TaskConfig, name: str) -> slice:
    """Where an appended observation entry lies: ``"tilt"`` (observe_tilt: one number planar, two spatial)
    or ``"position"`` (observe_position); ValueError when the task does not append it."""
    width = task.extra_obs_width(name)  # checks the name
    extra = task.extra_obs
    if name not in extra:
        raise ValueError(f"the task does not observe the {name} (TaskConfig.observe_{name})")
    start = task.state_dim + sum(task.extra_obs_width(other) for other in extra[: extra.index(name)])
    return slice(start, start + width)


def extra_obs_index(task: TaskConfig, name: str) -> int:
    """Index of an appended observation entry's first number (:func:`extra_obs_slice`)."""
    return extra_obs_slice(task, name).start


# --- normalization (paper §III.A: "s and a are normalized") -------------------
def normalize_obs(obs: np.ndarray, task: TaskConfig) -> np.ndarray:
    """Physical observation (..., 4n + 1) -> normalized."""
    return np.asarray(obs, dtype=float) / task.obs_scale


def denormalize_obs(obs_n: np.ndarray, task: TaskConfig) -> np.ndarray:
    """Normalized observation (..., 4n + 1) -> physical."""
    return np.asarray(obs_n, dtype=float) * task.obs_scale


def normalize_action(action: np.ndarray, task: TaskConfig) -> np.ndarray:
    """Physical action (..., 2n) -> [-1, 1]^2n: Δ/Δ^Lmt and 2k/k^Lmt − 1."""
    action = np.asarray(action, dtype=float)
    n = task.n_dof
    step = action[..., :n] / task.step_limit
    stiff = 2.0 * action[..., n:] / task.stiffness_limit - 1.0
    return np.concatenate([step, stiff], axis=-1)


def denormalize_action(action_n: np.ndarray, task: TaskConfig) -> np.ndarray:
    """[-1, 1]^2n -> physical action (..., 2n)."""
    action_n = np.asarray(action_n, dtype=float)
    n = task.n_dof
    step = action_n[..., :n] * task.step_limit
    stiff = 0.5 * (action_n[..., n:] + 1.0) * task.stiffness_limit
    return np.concatenate([step, stiff], axis=-1)
