"""TrainConfig: everything that defines a training run, grouped, validated, loadable from TOML.

A run is a method, a number of episodes and a seed, the task, and five groups, one TOML table each:

* ``[learner]`` (:class:`LearnerConfig`): the actor-critic learner of §IV.A — 2×64 networks, Adam
  3e−4 (actor) / 1e−4 (critic), replay 9000, minibatch 100, one gradient step per env step, the
  exploration noise, the symmetric actor;
* ``[cloning]`` (:class:`CloningConfig`): the behaviour-cloning term on demonstrations;
* ``[guide]`` (:class:`GuideConfig`): MGE's guide for the first I episodes (Algorithm 1) — which
  planner (``vcskill.planning.settings``), how it treats η, the upright guide;
* ``[imr]`` (:class:`ImrConfig`): imagination rollouts (Gu et al. 2016);
* ``[run]`` (:class:`RunConfig`): periodic evaluation, the actor freeze, best-policy delivery,
  checkpoints, logging.

The task is the ``[task]`` table (``vcskill.task.TaskConfig``). An unknown key or a bad value raises
``ConfigError`` naming the field (``"episodes"``, ``"cloning.weight"``, ``"task.friction"``); a key
of the flat form of earlier versions names its new place, or says why it was removed.

Presets live here and nowhere else (:data:`PRESETS`); the command line, the sweep, ``reproduce``
and the benchmarks read them from here.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

from vcskill.task import ConfigError, TaskConfig

#: method name -> (base algorithm, acceleration mechanism or None)
METHODS: dict[str, tuple[str, str | None]] = {
    "ddpg": ("ddpg", None),
    "mge": ("ddpg", "mge"),
    "imr": ("ddpg", "imr"),
    "td3": ("td3", None),
    "sac": ("sac", None),
    "mge-td3": ("td3", "mge"),
    "mge-sac": ("sac", "mge"),
    "imr-td3": ("td3", "imr"),
    "imr-sac": ("sac", "imr"),
}
ON_OVERLOAD = ("recover", "continue", "restart")
# The names of vcskill.planning.settings, repeated so that reading a config (and `vcskill --help`)
# does not import the planner (scipy: ~0.9 s); tests/test_structure.py checks they agree.
PLANNERS = ("exploration", "paper")
"""Names of the planner settings of ``vcskill.planning.settings.PLANNERS``."""
ETA_MODES = ("constant", "online", "optimistic")
"""How the guide's model treats the clamping probabilities η of the prior (13)."""
GUIDE_MODELS = ("klmf", "prior", "fit", "niw", "average")
"""The local models of ``vcskill.planning.settings.GUIDE_MODELS`` a guide can plan on."""


@dataclass(frozen=True)
class LearnerConfig:
    """The actor-critic learner (paper §IV.A; SB3 defaults where the paper is silent)."""

    net_arch: tuple[int, ...] = (64, 64)
    """Hidden layers of the actor and of the critic."""
    actor_learning_rate: float = 3e-4
    """Adam learning rate of the actor (also SAC's entropy coefficient)."""
    critic_learning_rate: float = 1e-4
    """Adam learning rate of the critic(s)."""
    buffer_size: int = 9000
    """b, capacity of the FIFO replay buffer R_DDPG."""
    batch_size: int = 100
    """Minibatch size (one gradient step per env step, from the first stored transition on)."""
    gamma: float = 0.99
    """Discount factor (SB3 default; the paper does not give it)."""
    tau: float = 0.005
    """Polyak coefficient of the target networks (SB3 default)."""
    noise_sigma: float = 0.2
    """Std of the Gaussian exploration noise on the normalized action (10 % of the range [−1, 1]);
    the guide's actions get this noise (Algorithm 1)."""
    actor_noise_scale: float = 0.5
    """The actor's own exploration noise is actor_noise_scale × noise_sigma (DDPG/TD3; paper: 1,
    i.e. σ = 0.2 on every action; default 0.5: σ = 0.1)."""
    symmetric_actor: bool = True
    """Mirror-equivariant actor ½(μ(s) + M μ(M s)) (x → −x, w → −w; DDPG/TD3; SAC ignores it)."""

    def _validate(self, method: str) -> None:
        if not (isinstance(self.net_arch, tuple) and self.net_arch
                and all(isinstance(n, int) and not isinstance(n, bool) and n > 0 for n in self.net_arch)):
            raise ConfigError("learner.net_arch",
                              f"must be a non-empty list of positive integers, got {self.net_arch!r}")
        for name in ("actor_learning_rate", "critic_learning_rate", "tau"):
            _number(self, "learner", name, low=0.0, low_open=True, high=1.0)
        _number(self, "learner", "gamma", low=0.0, high=1.0)
        _number(self, "learner", "noise_sigma", low=0.0)
        _number(self, "learner", "actor_noise_scale", low=0.0)
        for name in ("buffer_size", "batch_size"):
            _integer(self, "learner", name, 1)
        _boolean(self, "learner", "symmetric_actor")


@dataclass(frozen=True)
class CloningConfig:
    """A behaviour-cloning term on demonstrations in the actor loss (TD3+BC style; DDPG/TD3 only)."""

    weight: float = 0.4
    """Weight of the cloning term beside the Q term normalized by mean|Q| (TD3+BC's 1/α; 0 = off,
    the paper's DDPG). The guide's stored steps are demonstrations."""
    guide_share: float = 0.0
    """Share of each cloning minibatch drawn from the upright guide's DAgger labels while there are
    some (0 = uniform over the demo buffer)."""
    self_imitation: bool = True
    """Add the stored transitions of the actor's own successful training episodes to the demo buffer."""

    def _validate(self, method: str) -> None:
        _number(self, "cloning", "weight", low=0.0)
        _number(self, "cloning", "guide_share", low=0.0, high=1.0, high_open=True)
        _boolean(self, "cloning", "self_imitation")


@dataclass(frozen=True)
class GuideConfig:
    """MGE's guide (Algorithm 1): who acts in the first I episodes, and what labels the actor's states."""

    episodes: int = 10
    """I: the first I episodes are acted by the guide (+ the learner's noise)."""
    planner: str = "exploration"
    """The MPC's settings (``vcskill.planning.settings.PLANNERS``): 'exploration' (stiffness floor,
    trust region, eq. (6) energy term, fit on the prior's residual, η_y = 0.5; docs/planning.md) or
    'paper' (the bare cost −r of eq. (10, 11) on the paper's KLMF)."""
    eta: str = "online"
    """η of the guide's prior (13): 'constant' (the planner's η, the paper's), 'online' (estimated
    from R_fitting, ``vcskill.models.eta``; chosen on tuning seeds 110–129: 20/20 delivered policies
    insert from every θ ∈ −3…3° against 18/20) or 'optimistic' (online, never above the constant:
    a jammed peg's window cannot make the planner stop pushing; the full-range preset)."""
    model: str = "klmf"
    """The local model the MPC plans on: 'klmf' (the paper's Kalman fusion, eq. 14, 17, 18), or — to
    measure the paper's claim that the fusion is what makes MGE efficient — 'prior' (13) alone,
    'fit' (12) alone, 'niw' (the NIW average) or 'average' (fixed 50/50); docs/results.md, "The
    paper's claims, as learning results"."""
    search: bool = False
    """The search guide (agents/search.py) acts before the MPC while the peg is on the surface beside
    the hole: memoryless, it presses 2 N and leads the reference towards the side the spring moment
    points to, until the tip is 1 mm inside (docs/search.md); for a hole that is off by more than the
    clearance lets passive compliance find. Its labels teach with cloning.guide_share > 0. The robust
    preset."""
    upright_above_deg: float = 0.0
    """The upright guide rotates the peg upright while its measured tilt exceeds this, before the MPC
    inserts, and labels every stored actor state beyond it with its rotation step (DAgger; needs
    task.observe_tilt; 0 = the MPC alone, the paper's). The full-range preset uses 3°."""
    upright_until_depth_mm: float = 0.0
    """With > 0 the upright guide stands down once the tip is deeper than this in the hole: there the
    walls set the axis, and a hole whose axis is off the robot's jams a peg held upright in the robot's
    frame (0 = at any depth, the full-range preset; the cell preset 6 mm, docs/search.md)."""

    def _validate(self, method: str) -> None:
        _integer(self, "guide", "episodes", 0)
        if self.planner not in PLANNERS:
            raise ConfigError("guide.planner", f"must be one of {PLANNERS}, got {self.planner!r}")
        if self.eta not in ETA_MODES:
            raise ConfigError("guide.eta", f"must be one of {ETA_MODES}, got {self.eta!r}")
        if self.model not in GUIDE_MODELS:
            raise ConfigError("guide.model", f"must be one of {GUIDE_MODELS}, got {self.model!r}")
        _number(self, "guide", "upright_above_deg", low=0.0)
        _number(self, "guide", "upright_until_depth_mm", low=0.0)
        _boolean(self, "guide", "search")


@dataclass(frozen=True)
class ImrConfig:
    """Imagination rollouts (ImR, Gu et al. 2016) under the paper's KLMF."""

    rollout_length: int = 5
    """l, steps of each synthetic rollout (Gu et al.: 5-10); one rollout per stored real step."""
    ratio: float = 0.5
    """Share of synthetic transitions in every minibatch, in [0, 1)."""

    def _validate(self, method: str) -> None:
        _integer(self, "imr", "rollout_length", 1)
        _number(self, "imr", "ratio", low=0.0, high=1.0, high_open=True)


@dataclass(frozen=True)
class RunConfig:
    """What runs beside learning: periodic evaluation and what it decides, checkpoints, logging."""

    eval_every: int = 5
    """Deterministic evaluation every this many episodes on the 10 fixed training-range starts
    (0 = off, which needs freeze_actor and keep_best_policy off: both act on these evaluations)."""
    freeze_actor: bool = True
    """Once a periodic evaluation inserts from every start, the actor's learning rate goes to 0
    (the critic keeps learning); false = the paper's constant rate."""
    plateau_patience: int = 3
    """Part of the freeze (acts only with freeze_actor and keep_best_policy): once the best periodic
    evaluation is ≥ PLATEAU_LEVEL (0.8) and this many evaluations in a row fall below it, the actor
    gets the best evaluated weights back and is frozen, so a learner that plateaus short of 1.0 does
    not drift (0 = off: the paper, full-range; docs/agents.md, "The plateau freeze")."""
    keep_best_policy: bool = True
    """The run delivers (policy.zip) the policy of its best periodic evaluation on the training-range
    starts (the latest among ties), not its last; the last is kept as final_policy.zip (paper: the last)."""
    checkpoint_every: int = 10
    """K: write a checkpoint every K episodes (and at the end)."""
    tensorboard: bool = True
    """Write TensorBoard events through SB3's logger."""

    def _validate(self, method: str) -> None:
        _integer(self, "run", "eval_every", 0)
        _integer(self, "run", "checkpoint_every", 1)
        _integer(self, "run", "plateau_patience", 0)
        for name in ("freeze_actor", "keep_best_policy", "tensorboard"):
            _boolean(self, "run", name)
        if not self.eval_every:
            needing = [f"run.{name}" for name in ("freeze_actor", "keep_best_policy") if getattr(self, name)]
            if needing:
                raise ConfigError("run.eval_every", f"0 turns off the periodic evaluations that "
                                  f"{' and '.join(needing)} act on: set eval_every > 0 (the recipe's 5) "
                                  "or set them false")


GROUPS: dict[str, type] = {"learner": LearnerConfig, "cloning": CloningConfig, "guide": GuideConfig,
                           "imr": ImrConfig, "run": RunConfig}
"""TOML table -> the dataclass it configures."""


@dataclass(frozen=True)
class TrainConfig:
    """One training run of Algorithm 1 (or a baseline)."""

    method: str = "mge"
    """One of METHODS: ddpg, mge, imr, td3, sac, mge-td3, mge-sac, imr-td3, imr-sac."""
    episodes: int = 110
    """M, training episodes (paper Fig. 4: 110)."""
    seed: int = 0
    """Seeds torch, numpy, the env and the exploration noise."""
    robot: str = ""
    """'' trains on the embedded simulator; 'tcp://host:port' on a robot behind the socket bridge
    (docs/protocol.md; the token comes from $VCSKILL_ROBOT_TOKEN). Resuming such a run restores the
    learner exactly, the robot only as it stands; periodic evaluations still run in the simulator."""
    on_overload: str = "recover"
    """PegInHoleEnv overload mode: 'recover' (the overload ends the episode, LPPR at the next reset:
    the paper's), 'continue' (LPPR acts in the next step, the episode goes on) or 'restart' (the
    overload ends the episode and the next one starts fresh: learning without LPPR, issue 23)."""
    task: TaskConfig = field(default_factory=TaskConfig)
    """The peg-in-hole task."""
    learner: LearnerConfig = field(default_factory=LearnerConfig)
    cloning: CloningConfig = field(default_factory=CloningConfig)
    guide: GuideConfig = field(default_factory=GuideConfig)
    imr: ImrConfig = field(default_factory=ImrConfig)
    run: RunConfig = field(default_factory=RunConfig)

    def __post_init__(self):
        if self.method not in METHODS:
            raise ConfigError("method", f"unknown method {self.method!r}; choose one of {', '.join(METHODS)}")
        _integer(self, "", "episodes", 1)
        _integer(self, "", "seed", 0)
        for name, cls in GROUPS.items():
            if not isinstance(getattr(self, name), cls):
                raise ConfigError(name, f"must be a {cls.__name__}, got {type(getattr(self, name)).__name__}")
            getattr(self, name)._validate(self.method)
        if not isinstance(self.task, TaskConfig):
            raise ConfigError("task", f"must be a TaskConfig, got {type(self.task).__name__}")
        self._validate_environment()
        if self.guide.upright_until_depth_mm > 0 and not self.guide.upright_above_deg > 0:
            raise ConfigError("guide.upright_until_depth_mm",
                              "is the upright guide's; set guide.upright_above_deg > 0 too, or leave it 0")
        if self.guide.upright_above_deg > 0 and not self.task.observe_tilt:
            raise ConfigError("guide.upright_above_deg",
                              "the upright guide reads the measured tilt: set task.observe_tilt")
        for flag in ("observe_tilt", "observe_position"):
            if getattr(self.task, flag) and self.mechanism == "imr":
                raise ConfigError(f"task.{flag}", "ImR's model rollouts predict observation (8) only")
        if self.guide.eta == "optimistic" and self.guide.planner != "exploration":
            raise ConfigError("guide.eta", "'optimistic' caps the online η of the exploration planner: "
                              "needs guide.planner = 'exploration'")

    def _validate_environment(self) -> None:
        if not isinstance(self.robot, str):
            raise ConfigError("robot", f"must be '' or 'tcp://host:port', got {self.robot!r}")
        if self.robot:
            from vcskill.bridge.protocol import parse_robot_url

            try:
                parse_robot_url(self.robot)
            except ValueError as exc:
                raise ConfigError("robot", str(exc)) from None
        if self.on_overload not in ON_OVERLOAD:
            raise ConfigError("on_overload", f"must be one of {ON_OVERLOAD}, got {self.on_overload!r}")

    # --- derived ---
    @property
    def algorithm(self) -> str:
        """The SB3 base algorithm: 'ddpg', 'td3' or 'sac'."""
        return METHODS[self.method][0]

    @property
    def mechanism(self) -> str | None:
        """'mge', 'imr' or None."""
        return METHODS[self.method][1]

    @property
    def uses_cloning(self) -> bool:
        """Whether the actor loss has the cloning term (DDPG and TD3 with cloning.weight > 0; not SAC)."""
        return self.cloning.weight > 0 and self.algorithm != "sac"

    # --- building ---
    @classmethod
    def from_preset(cls, preset: str = "default", changes: dict | None = None) -> TrainConfig:
        """The config of a preset (PRESETS) with ``changes`` (a nested mapping as in TOML) over it."""
        return cls.from_dict(merge_changes(preset_fields(preset), changes or {}))

    def updated(self, changes: dict) -> TrainConfig:
        """A validated copy with ``changes`` (a nested mapping as in TOML: {"guide": {"episodes": 2}}) applied."""
        return type(self).from_dict(merge_changes(self.to_dict(), changes))

    def replace(self, **changes) -> TrainConfig:
        """A validated copy with some top-level fields (or whole groups) replaced."""
        return dataclasses.replace(self, **changes)

    # --- (de)serialization ---
    def to_dict(self) -> dict:
        """Plain values (lists for tuples), the task and each group as a nested dict; inverse of from_dict."""
        values = {}
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if dataclasses.is_dataclass(value):
                value = {k: _plain(v) for k, v in (value.to_dict() if f.name == "task"
                                                   else dataclasses.asdict(value)).items()}
            values[f.name] = value
        return values

    @classmethod
    def from_dict(cls, values: dict) -> TrainConfig:
        """Build from a mapping (a TOML document); unknown keys and bad values name the field; a key
        of the old flat form names its new place."""
        if not isinstance(values, dict):
            raise ConfigError("config", "must be a table of key = value pairs")
        _refuse_flat_keys(values)
        known = {f.name: f for f in dataclasses.fields(cls)}
        kwargs = {}
        for key, value in values.items():
            if key not in known:
                raise ConfigError(key, "unknown TrainConfig field")
            if key == "task":
                kwargs["task"] = _task_from(value)
            elif key in GROUPS:
                kwargs[key] = _group_from(key, value)
            else:
                kwargs[key] = _coerce(key, value, known[key].default)
        return cls(**kwargs)

    def to_toml(self) -> str:
        """The config as a TOML document that ``from_toml`` reads back to an equal config."""
        values = self.to_dict()
        tables = {name: values.pop(name) for name in (*GROUPS, "task")}
        lines = ["# vcskill training run (vcskill.agents.TrainConfig)"]
        lines += [f"{k} = {_toml_value(v)}" for k, v in values.items()]
        for name, table in tables.items():
            lines += ["", f"[{name}]"] + [f"{k} = {_toml_value(v)}" for k, v in table.items()]
        return "\n".join(lines) + "\n"

    @classmethod
    def from_toml(cls, text: str, source: str = "<config>", preset: str = "default",
                  defaults: dict | None = None) -> TrainConfig:
        """Fields of the TOML document over ``defaults`` (nested; e.g. an env id's cell) over those of
        ``preset`` (PRESETS) over the defaults."""
        try:
            document = tomllib.loads(text)
        except tomllib.TOMLDecodeError as exc:
            raise ConfigError("config", f"{source} is not valid TOML: {exc}") from None
        _refuse_flat_keys(document)
        return cls.from_dict(merge_changes(merge_changes(preset_fields(preset), defaults or {}), document))


# --- presets: the one place they are defined ----------------------------------------------
def merge_changes(base: dict, changes: dict) -> dict:
    """``base`` with ``changes`` over it, tables merged key by key (neither is modified)."""
    merged = dict(base)
    for key, value in changes.items():
        if isinstance(value, dict) and isinstance(merged.get(key), dict):
            merged[key] = merge_changes(merged[key], value)
        else:
            merged[key] = value
    return merged


_PAPER_LEARNER = {"learner": {"actor_noise_scale": 1.0, "symmetric_actor": False},
                  "cloning": {"weight": 0.0, "self_imitation": False},
                  "guide": {"eta": "constant"},
                  "run": {"freeze_actor": False, "keep_best_policy": False, "plateau_patience": 0}}

# What a peg on a dry edge needs is to be upright before it is pushed (the upright guide, standing down
# inside, where the hole's own axis rules) and slid over to the opening when it missed it (the search
# guide); the tilt and the tip position let the actor learn both; the sensor is tared as a cell does; the
# stall escape pushes a peg its policy stopped pushing inside the hole.
# (session 13: 5 guided episodes, actor learning rate 1e-3 and cloning weight 2.0 in place of 20, 3e-4 and
# 1.0 — the actor learns the search from the DAgger labels of its own states, so it must act early and
# fit them fast; docs/search.md, "Learning on the user's cell")
# (session 14: plateau patience 4 in place of 2 — the faster learner dips below its best for two or three
# evaluations on its way to 1.0, and patience 2 froze it at 0.9; docs/search.md, "Session 14")
# (session 15: the critic's learning rate 3e-4 in place of the paper's 1e-4 — on the tuning cells the runs
# reach 90 % 10 episodes sooner and stop short of it less often; docs/search.md, "Session 15")
# (session 18: the stall escape frees the rotation — its push puts the rotation reference on the pose — so
# the walls turn a peg wedged in a misaligned hole; docs/search.md, "Session 18")
# (session 19: a peg tilted over 1.5°, stalled at the mouth of a hole whose axis leans the other way, is
# turned upright instead; docs/search.md, "Session 19")
_CELL = {"task": {"observe_tilt": True, "observe_position": True, "tare_sensor": True, "stall_escape_after": 3,
                  "stall_escape_frees_rotation": True, "stall_escape_upright_above_deg": 1.5},
         "learner": {"actor_learning_rate": 1e-3, "critic_learning_rate": 3e-4},
         "guide": {"upright_above_deg": 0.5, "upright_until_depth_mm": 6.0, "search": True, "episodes": 5},
         "cloning": {"self_imitation": False, "guide_share": 0.5, "weight": 2.0},
         "run": {"plateau_patience": 4}}
# the cell preset's learner of session 12, which the robust preset keeps (with session 13's it learns its
# own cells 3x faster and freezes sooner, and transfers worse; docs/search.md, "Not in the robust preset")
_SESSION12_CELL_LEARNER = {"learner": {"actor_learning_rate": 3e-4, "critic_learning_rate": 1e-4},
                           "guide": {"episodes": 20},
                           "cloning": {"weight": 1.0}, "run": {"plateau_patience": 2}}

#: preset name -> the TrainConfig fields it sets over the defaults (a nested mapping, as in TOML).
PRESETS: dict[str, dict] = {
    "default": {},
    "paper": merge_changes(_PAPER_LEARNER, {"guide": {"planner": "paper"}}),
    "paper-learner": _PAPER_LEARNER,
    # beyond the paper: a user's real ±9° uncertainty (docs/agents.md, "Full range")
    # (no plateau freeze: its learners sit at 0.8-0.9 for 20-50 episodes before they reach 1.0)
    "full-range": {"task": {"train_angle_range_deg": 9.0, "observe_tilt": True},
                   "guide": {"upright_above_deg": 3.0, "eta": "optimistic"},
                   "cloning": {"self_imitation": False, "guide_share": 0.25, "weight": 0.6},
                   "run": {"plateau_patience": 0}},
    # beyond the paper: learn on the user's cell — dry friction, a tight or loose hole, a hole that is
    # off (issue 20; docs/search.md, "Learning on the user's cell")
    "cell": _CELL,
    # beyond the paper: one skill for cells it never met — the cell recipe trained on cells drawn per
    # episode over the robustness suite's ranges (issue 20; docs/search.md, "The robust preset")
    # (the compliance centre drawn too since session 17: docs/search.md, "Session 17")
    # (the plain stall escape: its numbers were measured with it, the freed one was not tried there)
    "robust": merge_changes(merge_changes(_CELL, _SESSION12_CELL_LEARNER), {"task": {
        "stall_escape_frees_rotation": False, "stall_escape_upright_above_deg": 0.0,
        "hole_offset_range_mm": 2.0, "stiffness_error": 0.3, "hole_axis_deg": 1.0,
        "randomize": {"friction": [0.1, 0.8], "hole_width_mm": [23.02, 23.5], "force_noise_N": [0.0, 1.0],
                      "compliance_center_mm": [0.0, 30.0]}}}),
}

#: preset name -> one line for --help: what it is and where it departs from the paper.
PRESET_HELP: dict[str, str] = {
    "default": "the measured recipe. Departs from the paper in: cloning of the guide's steps and own successes "
               "(weight 0.4), symmetric actor, actor noise 0.1, the exploration planner (docs/planning.md), η "
               "estimated online, the actor frozen once learned or once it plateaus, the best evaluated policy "
               "delivered",
    "paper": "the paper's literal Algorithm 1: DDPG with σ 0.2, the bare one-step iLQG on the cost of eq. (10, 11) "
             "on the paper's KLMF (η 0.99) for I = 10 episodes, no cloning, the last policy. Departs from the "
             "paper in nothing we know of",
    "paper-learner": "the paper's learner (as 'paper') guided by our exploration planner with the constant η: "
                     "departs from the paper only in the planner",
    "full-range": "the default trained on tilts of ±9°. Departs from the paper as the default, and: the measured "
                  "tilt as an input (planar one, spatial two), an upright guide before the MPC with DAgger labels "
                  "(cloning weight 0.6, share 0.25, no self-imitation), the guide's online η capped at the constant",
    "cell": "(planar) the default for learning on a cell other than ours (dry friction, tight clearance, a hole that "
            "is off). Departs from the paper as the default, and: the measured tilt and the lateral tip position as "
            "inputs, an upright guide (above 0.5°, down to 6 mm) and the search guide before the MPC for I = 5 "
            "episodes with DAgger labels (cloning weight 2.0, share 0.5, no self-imitation), the actor's and the "
            "critic's learning rates 1e-3 and 3e-4, the sensor tared at every fresh start, the plateau freeze "
            "(patience 4), the stall escape (the controller pushes once the peg has not sunk for 3 steps inside the "
            "hole, the rotation reference put on the pose, or turned upright when the peg is tilted over 1.5°)",
    "robust": "the cell preset's inputs, guides and escape (the rotation reference left where it is) with its "
              "session-12 learner (I = 20 guided episodes, "
              "actor rate 3e-4, critic rate 1e-4, cloning weight 1.0, plateau patience 2), trained on cells drawn "
              "per episode: friction U(0.1, 0.8), clearance U(0.02, 0.5) mm, force noise U(0, 1) N, compliance "
              "centre U(0, 30) mm, hole offsets ±2 mm, stiffness error ±30 %, hole axis ±1°",
}


def preset_fields(preset: str) -> dict:
    """The TrainConfig fields ``preset`` sets (PRESETS); ConfigError for an unknown name."""
    if preset not in PRESETS:
        raise ConfigError("preset", f"unknown preset {preset!r}; choose one of {', '.join(PRESETS)}")
    return PRESETS[preset]


def load_config(path: str | Path, preset: str | None = None, changes: dict | None = None,
                defaults: dict | None = None) -> TrainConfig:
    """Read a TOML file into a TrainConfig; ``changes`` (nested) replace file values, which replace
    ``defaults`` (nested; an env id's cell), which replace the ``preset``'s (PRESETS; None = the defaults)."""
    path = Path(path)
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise FileNotFoundError(f"config file {path} does not exist") from None
    except UnicodeDecodeError:
        raise ConfigError("config", f"{path} is not a text file") from None
    config = TrainConfig.from_toml(text, source=str(path), preset=preset or "default", defaults=defaults)
    return config.updated(changes) if changes else config


# --- the flat form of earlier versions ------------------------------------------------------
#: old top-level key -> its place now ("group.field"), or why it is gone (docs/agents.md keeps the numbers).
FLAT_KEYS: dict[str, str] = {
    **{k: f"learner.{k}" for k in ("net_arch", "actor_learning_rate", "critic_learning_rate", "buffer_size",
                                   "batch_size", "gamma", "tau", "noise_sigma", "actor_noise_scale",
                                   "symmetric_actor")},
    "bc_weight": "cloning.weight", "bc_guide_share": "cloning.guide_share",
    "bc_self_imitation": "cloning.self_imitation",
    "mge_episodes": "guide.episodes", "mpc_settings": "guide.planner",
    "model_eta_online": "guide.eta ('online' or 'constant')", "model_eta_optimistic": "guide.eta ('optimistic')",
    "mge_upright_above_deg": "guide.upright_above_deg",
    "imr_rollout_length": "imr.rollout_length", "imr_ratio": "imr.ratio",
    "eval_every": "run.eval_every", "checkpoint_every": "run.checkpoint_every", "tensorboard": "run.tensorboard",
    "keep_best_policy": "run.keep_best_policy",
    "consolidate_lr_factor": "run.freeze_actor (true for 0, false for 1)",
    **{k: "removed (measured worse, in no preset; docs/agents.md)" for k in (
        "bc_mpc_share", "n_step_returns", "mge_guide_failures", "mge_mpc_labels", "mge_warmup_steps", "imr_model",
        "mpc_min_stiffness", "consolidate_threshold", "consolidate_after")},
    "mge_guide_labels": "removed (always on with the upright guide)",
    **{k: "removed (a fixed part of the recipe)" for k in (
        "gradient_steps", "train_starts", "demo_buffer_size", "eval_starts", "imr_buffer_size",
        "imr_rollouts_per_step", "imr_start_window")},
    "model_n": "removed (part of the planner settings, vcskill.planning.settings)",
    "mpc_horizon": "removed (part of the planner settings, vcskill.planning.settings)",
}


def upgrade_flat(values: dict) -> dict:
    """A config of the flat form (a run or policy saved before issue 19) in today's nested form: moved
    fields to their place, removed ones dropped (they held their defaults in every preset), the task's
    η dropped (the planner's now). What the old code did is kept: without evaluations neither the
    freeze nor the best policy ever acted, and there was no plateau freeze."""
    nested: dict = {}
    for key, value in values.items():
        place = FLAT_KEYS.get(key, "")
        if key == "task" and isinstance(value, dict):
            nested["task"] = {k: v for k, v in value.items() if k != "eta"}
        elif key not in FLAT_KEYS:
            nested[key] = value
        elif " " not in place:  # a plain move, "group.field"
            group, name = place.split(".")
            nested.setdefault(group, {})[name] = value
    guide, run = nested.setdefault("guide", {}), nested.setdefault("run", {})
    if values.get("model_eta_online") is not None:
        guide["eta"] = ("optimistic" if values.get("model_eta_optimistic") else "online") \
            if values["model_eta_online"] else "constant"
    if "consolidate_lr_factor" in values:
        run["freeze_actor"] = values["consolidate_lr_factor"] < 1
    run.setdefault("plateau_patience", 0)  # the flat form predates the plateau freeze
    if not run.get("eval_every", 0):
        run.update(eval_every=0, freeze_actor=False, keep_best_policy=False)
    return nested


def upgrade_saved(values: dict) -> dict:
    """A config a run or policy saved (complete, as ``to_dict``) in today's form: the flat form of
    before issue 19 upgraded (:func:`upgrade_flat`); a nested one saved before the plateau freeze
    existed (no ``run.plateau_patience``, before commit 5f917a8) gets it off, as it ran."""
    if any(key in FLAT_KEYS for key in values):
        return upgrade_flat(values)
    run = values.get("run")
    if isinstance(run, dict) and "plateau_patience" not in run:
        values = {**values, "run": {**run, "plateau_patience": 0}}
    return values


def _refuse_flat_keys(values: dict) -> None:
    old = [key for key in values if key in FLAT_KEYS]
    if old:
        moves = "; ".join(f"{key} -> {FLAT_KEYS[key]}" for key in old)
        raise ConfigError(old[0], f"this config has the flat form of earlier versions: {moves}")


# --- helpers ------------------------------------------------------------------------------
def _plain(value):
    return list(value) if isinstance(value, tuple) else value


def _group_from(name: str, value):
    cls = GROUPS[name]
    if not isinstance(value, dict):
        raise ConfigError(name, f"must be a table ([{name}])")
    known = {f.name: f for f in dataclasses.fields(cls)}
    kwargs = {}
    for key, item in value.items():
        if key not in known:
            raise ConfigError(f"{name}.{key}", f"unknown field of [{name}]; it has {', '.join(known)}")
        kwargs[key] = _coerce(f"{name}.{key}", item, known[key].default
                              if known[key].default is not dataclasses.MISSING else known[key].default_factory())
    return cls(**kwargs)


def _integer(config, group: str, name: str, minimum: int) -> None:
    value = getattr(config, name)
    if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
        raise ConfigError(_dotted(group, name), f"must be an integer ≥ {minimum}, got {value!r}")


def _boolean(config, group: str, name: str) -> None:
    if not isinstance(getattr(config, name), bool):
        raise ConfigError(_dotted(group, name), f"must be true or false, got {getattr(config, name)!r}")


def _number(config, group: str, name: str, low=None, high=None, low_open=False, high_open=False) -> None:
    value = getattr(config, name)
    ok = isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
    if ok and low is not None:
        ok = value > low if low_open else value >= low
    if ok and high is not None:
        ok = value < high if high_open else value <= high
    if not ok:
        left = "(" if low_open else "["
        right = ")" if high_open else "]"
        span = f"{left}{low if low is not None else '-inf'}, {high if high is not None else 'inf'}{right}"
        raise ConfigError(_dotted(group, name), f"must be a finite number in {span}, got {value!r}")


def _dotted(group: str, name: str) -> str:
    return f"{group}.{name}" if group else name


def _coerce(name: str, value, default):
    """TOML value -> the field's Python type (lists to tuples, ints to floats); else unchanged."""
    if isinstance(default, tuple):
        if not isinstance(value, (list, tuple)):
            raise ConfigError(name, f"must be a list, got {value!r}")
        return tuple(value)
    if isinstance(default, float) and isinstance(value, int) and not isinstance(value, bool):
        return float(value)
    return value


def _task_from(value) -> TaskConfig:
    if isinstance(value, TaskConfig):
        return value
    if not isinstance(value, dict):
        raise ConfigError("task", "must be a table ([task])")
    defaults = TaskConfig()
    converted = {}
    for key, item in value.items():
        default = getattr(defaults, key, None)
        if isinstance(default, float) and isinstance(item, int) and not isinstance(item, bool):
            item = float(item)
        if isinstance(default, tuple) and not isinstance(item, (list, tuple)):
            raise ConfigError(f"task.{key}", f"must be a list, got {item!r}")
        converted[key] = item
    try:
        return TaskConfig.from_dict(converted)
    except ConfigError as exc:
        raise ConfigError(f"task.{exc.field_name}", str(exc).split(": ", 1)[-1]) from None
    except TypeError as exc:  # e.g. a comparison of a string with a number inside TaskConfig
        raise ConfigError("task", str(exc)) from None


def _toml_value(value) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (int, float)):
        return repr(value) if not isinstance(value, float) or math.isfinite(value) else str(value)
    if isinstance(value, str):
        return '"' + value.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    if isinstance(value, dict):  # an inline table (task.randomize)
        return "{" + ", ".join(f"{k} = {_toml_value(v)}" for k, v in value.items()) + "}"
    raise TypeError(f"cannot write {value!r} as TOML")
