"""TrainConfig: everything that defines a training run, validated, loadable from TOML.

Defaults are the paper's (§IV.A): 2×64 actor and critic, Adam 3e−4 (actor) / 1e−4 (critic),
replay 9000, minibatch 100, Gaussian exploration noise σ = 10 % of the action range (0.2 on the
normalized [−1, 1] actions), one gradient step per env step, KLMF buffer n = 5, one-step MPC,
I = 10 MGE episodes, 110 episodes. A TOML file holds the same keys at top level and the task in
a ``[task]`` table (``vcskill.task.TaskConfig`` fields); an unknown key or a bad value raises
``ConfigError`` naming the field (``"episodes"``, ``"task.friction"``).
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
ON_OVERLOAD = ("recover", "continue")

#: preset name -> the TrainConfig fields it sets. 'paper': the literal settings of the paper's
#: Algorithm 1 (docs/results.md Fig. 4); 'default': the dataclass defaults (issue 11's measured
#: recipe). Fields not listed are the same in both.
PRESETS: dict[str, dict] = {
    "paper": dict(actor_noise_scale=1.0, bc_weight=0.0, bc_self_imitation=False, symmetric_actor=False,
                  n_step_returns=1, keep_best_policy=False, consolidate_lr_factor=1.0, model_eta_online=False),
    "default": {},
    # beyond the paper: a user's real ±9° uncertainty (docs/agents.md, "Full range")
    "full-range": dict(task={"train_angle_range_deg": 9.0, "observe_tilt": True}, mge_upright_above_deg=3.0,
                       bc_self_imitation=False, bc_guide_share=0.25, bc_weight=0.6, model_eta_optimistic=True),
}
MPC_SETTINGS = ("exploration", "paper")


@dataclass(frozen=True)
class TrainConfig:
    """One training run of Algorithm 1 (or a baseline). SB3 defaults where the paper is silent."""

    method: str = "mge"
    """One of METHODS: ddpg, mge, imr, td3, sac, mge-td3, mge-sac, imr-td3, imr-sac."""
    episodes: int = 110
    """M, training episodes (paper Fig. 4: 110)."""
    seed: int = 0
    """Seeds torch, numpy, the env and the exploration noise."""

    # --- the learner (§IV.A) ---
    net_arch: tuple[int, ...] = (64, 64)
    """Hidden layers of the actor and of the critic."""
    actor_learning_rate: float = 3e-4
    """Adam learning rate of the actor (also SAC's entropy coefficient)."""
    critic_learning_rate: float = 1e-4
    """Adam learning rate of the critic(s)."""
    buffer_size: int = 9000
    """b, capacity of the FIFO replay buffer R_DDPG."""
    batch_size: int = 100
    """Minibatch size."""
    gamma: float = 0.99
    """Discount factor (SB3 default; the paper does not give it)."""
    tau: float = 0.005
    """Polyak coefficient of the target networks (SB3 default)."""
    gradient_steps: int = 1
    """Gradient steps per env step."""
    train_starts: int = 1
    """Stored transitions before the first gradient step ("updated every step from the start")."""
    noise_sigma: float = 0.2
    """Std of the Gaussian exploration noise on the normalized action (10 % of the range [−1, 1])."""

    # --- learning from the MPC's data, symmetry (issue 11; vcskill.agents.cloning, .symmetry) ---
    actor_noise_scale: float = 0.5
    """The actor's own exploration noise is actor_noise_scale × noise_sigma (DDPG/TD3; the MPC's
    actions keep noise_sigma; paper: 1, i.e. σ = 0.2 on every action; default 0.5: σ = 0.1)."""
    bc_weight: float = 0.4
    """Weight of the behaviour-cloning term on the demo buffer in the actor loss, beside the
    Q term normalized by mean|Q| (TD3+BC's 1/α; 0 = off, the paper's DDPG). DDPG/TD3 (SAC ignores it)."""
    bc_mpc_share: float = 0.0
    """Share of each BC minibatch drawn from the MPC's demonstrations once own successes exist
    (0 = uniform over the demo buffer)."""
    bc_guide_share: float = 0.0
    """Share of each BC minibatch drawn from the upright guide's labels (mge_guide_labels) while
    there are some (0 = uniform over the demo buffer)."""
    bc_self_imitation: bool = True
    """Add the stored transitions of the actor's own successful training episodes to the demo buffer."""
    demo_buffer_size: int = 20000
    """Capacity of the FIFO demo buffer (MPC transitions, and own successes with bc_self_imitation)."""
    symmetric_actor: bool = True
    """Mirror-equivariant actor ½(μ(s) + M μ(M s)) (x → −x, w → −w; DDPG/TD3; SAC ignores it)."""
    n_step_returns: int = 1
    """n of the critic's n-step return targets (1 = the paper's one-step TD target; not with ImR)."""
    consolidate_lr_factor: float = 0.0
    """Once the periodic evaluation reaches consolidate_threshold (consolidate_after times in a row),
    the actor's learning rate is multiplied by this: 0 (default) freezes the actor that has
    learned the skill (the critic keeps learning);
    1 = never (the paper's constant rate)."""
    consolidate_threshold: float = 1.0
    """The periodic evaluation's success (on the training-range starts) that counts as learned:
    1.0, every start (chosen on tuning seeds 100–109 over 0.9: 10/10 seeds insert from every
    θ ∈ −3…3° against 9/10; docs/agents.md)."""
    consolidate_after: int = 1
    """How many periodic evaluations in a row must reach consolidate_threshold before the cut."""
    keep_best_policy: bool = True
    """The run delivers (policy.zip) the policy of its best periodic evaluation on the training-range
    starts (the latest among ties), not its last; the last is kept as final_policy.zip. Needs
    eval_every > 0 (paper: the last policy)."""

    # --- MGE (Algorithm 1) ---
    mge_episodes: int = 10
    """I: the first I episodes act with the MPC on KLMF (+ the same noise)."""
    mge_warmup_steps: int = 0
    """Extra gradient steps on the MPC's transitions when the actor takes over (0 = the paper's
    Algorithm 1; our reading of "primary training ... to achieve a warm start", §III.B)."""
    model_n: int = 5
    """n, FIFO length of R_fitting (KLMF)."""
    mpc_horizon: int = 1
    """H of the iLQG MPC (paper: one step)."""
    mpc_settings: str = "exploration"
    """'exploration': the planner of ``vcskill.agents.mge.exploration_mpc`` (stiffness floor, trust
    region, eq. (6) energy term; docs/planning.md); 'paper': the bare cost −r of eq. (10, 11) with
    the stiffness floor ``mpc_min_stiffness`` (0 = the paper's box)."""
    model_eta_online: bool = True
    """MGE's exploration KLMF estimates the clamping probabilities η of the prior (13) online from
    R_fitting (``vcskill.models.eta``: realized/commanded motion per DOF, shrunk toward the constant
    η, reset with R_fitting each episode); False = the constant η (the paper's). Chosen on tuning
    seeds 110–129: 20/20 delivered policies insert from every θ ∈ −3…3° against 18/20 (docs/agents.md)."""
    model_eta_optimistic: bool = False
    """With model_eta_online: η̂ never exceeds the constant η (the estimate may find a DOF freer,
    never more clamped). Without it, a jammed peg's window says "clamped", the planner stops
    pushing and stays stuck (noise-free guide: 16 of 70 starts stuck or tipped over, 0 with it).
    On in the full-range preset (tuning seeds 166–207); on ±3° it made no difference."""
    mge_upright_above_deg: float = 0.0
    """MGE's guide rotates the peg upright while its measured tilt exceeds this, then the MPC
    inserts (needs task.observe_tilt; 0 = the MPC alone, the paper's). The full-range preset uses
    3°, below the 3.38° from which a tilted peg bridges the mouth (docs/agents.md, "Full range")."""
    mge_guide_labels: bool = True
    """With the upright guide: every stored actor state beyond its threshold joins the cloning set
    with the guide's rotation step as its label (DAgger); needs bc_weight > 0 to matter."""
    mge_guide_failures: int = 0
    """After the I guided episodes: after each periodic evaluation, up to this many of the starts it
    failed are run again as guided episodes (the MPC, with the upright guide if on, acts and its
    steps are demonstrations) before the actor's own episodes go on; they count as training
    episodes. Failures are taken in the order of the evaluation starts; a due LPPR recovery goes
    first. Needs MGE and 0 < this < eval_every (0 = off, the paper's)."""
    mge_mpc_labels: bool = False
    """DAgger with the planner: after the I episodes the MPC follows the actor's episodes (R_fitting
    fed with their stored steps) and every stored actor state the upright guide does not label joins
    the cloning set labelled with the MPC's noise-free action. Needs MGE (false = off, the paper's)."""
    mpc_min_stiffness: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """With mpc_settings = 'paper': lower bound (k_x [N/m], k_y [N/m], k_w [N·m/rad]) of the MPC's
    stiffness (paper: none, i.e. 0). On the clamped-spring prior (13) the predicted motion does not
    depend on k, so the planner drives k to 0 and the deviation e grows (docs/planning.md); a floor
    keeps force feedback."""

    # --- ImR (Gu et al. 2016) ---
    imr_rollout_length: int = 5
    """l, steps of each synthetic rollout under KLMF (Gu et al.: 5-10)."""
    imr_rollouts_per_step: int = 1
    """Synthetic rollouts generated after each stored real transition."""
    imr_ratio: float = 0.5
    """Share of synthetic transitions in every minibatch, in [0, 1)."""
    imr_buffer_size: int = 1000
    """Capacity of the FIFO synthetic buffer (small: keeps imagination near the current policy)."""
    imr_model: str = "paper"
    """KLMF the rollouts imagine with: 'paper' (η = 0.99, eq. 12 fitted to s') or 'exploration'
    (the MGE planner's: fit on the prior's residual, η_y = 0.5; docs/planning.md)."""
    imr_start_window: int = 5
    """Rollouts start from one of the last this-many real states of the episode."""

    # --- environment ---
    robot: str = ""
    """'' trains on the embedded simulator; 'tcp://host:port' on a robot behind the socket bridge
    (docs/protocol.md; the token comes from $VCSKILL_ROBOT_TOKEN). Resuming such a run restores the
    learner exactly, the robot only as it stands; periodic evaluations still run in the simulator."""
    on_overload: str = "recover"
    """PegInHoleEnv overload mode: 'recover' (LPPR at the next reset) or 'continue'."""
    task: TaskConfig = field(default_factory=TaskConfig)
    """The peg-in-hole task."""

    # --- bookkeeping ---
    eval_every: int = 0
    """Deterministic evaluation every this many episodes on fixed starts (0 = off; DESIGN: 5)."""
    eval_starts: int = 10
    """Fixed starts (tilt, offset) from the training range per evaluation."""
    checkpoint_every: int = 10
    """K: write a checkpoint every K episodes (and at the end)."""
    tensorboard: bool = True
    """Write TensorBoard events through SB3's logger."""

    def __post_init__(self):
        if self.method not in METHODS:
            raise ConfigError("method", f"unknown method {self.method!r}; choose one of {', '.join(METHODS)}")
        _integer(self, "episodes", 1)
        _integer(self, "seed", 0)
        if not (isinstance(self.net_arch, tuple) and self.net_arch
                and all(isinstance(n, int) and not isinstance(n, bool) and n > 0 for n in self.net_arch)):
            raise ConfigError("net_arch", f"must be a non-empty list of positive integers, got {self.net_arch!r}")
        for name in ("actor_learning_rate", "critic_learning_rate", "tau"):
            _number(self, name, low=0.0, low_open=True, high=1.0)
        _number(self, "gamma", low=0.0, high=1.0)
        _number(self, "noise_sigma", low=0.0)
        _number(self, "actor_noise_scale", low=0.0)
        _number(self, "bc_weight", low=0.0)
        _number(self, "consolidate_lr_factor", low=0.0, high=1.0)
        _number(self, "consolidate_threshold", low=0.0, low_open=True, high=1.0)
        _number(self, "bc_mpc_share", low=0.0, high=1.0)
        _number(self, "bc_guide_share", low=0.0, high=1.0, high_open=True)
        for name in ("bc_self_imitation", "symmetric_actor", "keep_best_policy", "mge_guide_labels"):
            if not isinstance(getattr(self, name), bool):
                raise ConfigError(name, f"must be true or false, got {getattr(self, name)!r}")
        if self.n_step_returns > 1 and self.mechanism == "imr":
            raise ConfigError("n_step_returns", "n-step returns are not combined with ImR (use 1)")

        _number(self, "imr_ratio", low=0.0, high=1.0, high_open=True)
        for name in ("buffer_size", "batch_size", "gradient_steps", "train_starts", "model_n", "mpc_horizon",
                     "imr_rollout_length", "imr_buffer_size", "demo_buffer_size", "imr_start_window", "eval_starts",
                     "checkpoint_every", "consolidate_after",
                     "n_step_returns"):
            _integer(self, name, 1)
        for name in ("mge_episodes", "mge_warmup_steps", "imr_rollouts_per_step", "eval_every", "mge_guide_failures"):
            _integer(self, name, 0)
        if self.mge_guide_failures and (self.mechanism != "mge" or not self.eval_every):
            raise ConfigError("mge_guide_failures", "replays failed evaluation starts with MGE's guide: "
                              "needs an MGE method and eval_every > 0")
        if self.mge_guide_failures and self.mge_guide_failures >= self.eval_every:
            raise ConfigError("mge_guide_failures", f"must be < eval_every = {self.eval_every}: the actor acts "
                              "between evaluations")
        k_max = self.task.stiffness_limit if isinstance(self.task, TaskConfig) else None
        if not (isinstance(self.mpc_min_stiffness, tuple) and len(self.mpc_min_stiffness) == 3
                and all(isinstance(k, (int, float)) and not isinstance(k, bool) and math.isfinite(k) and k >= 0
                        for k in self.mpc_min_stiffness)
                and (k_max is None or all(k <= m for k, m in zip(self.mpc_min_stiffness, k_max, strict=True)))):
            raise ConfigError("mpc_min_stiffness", "must be three stiffnesses within [0, k^Lmt] "
                              f"(N/m, N/m, N·m/rad), got {self.mpc_min_stiffness!r}")
        if not isinstance(self.robot, str):
            raise ConfigError("robot", f"must be '' or 'tcp://host:port', got {self.robot!r}")
        if self.robot:
            from vcskill.bridge.protocol import parse_robot_url

            try:
                parse_robot_url(self.robot)
            except ValueError as exc:
                raise ConfigError("robot", str(exc)) from None
        if self.imr_model not in MPC_SETTINGS:
            raise ConfigError("imr_model", f"must be one of {MPC_SETTINGS}, got {self.imr_model!r}")
        if self.mpc_settings not in MPC_SETTINGS:
            raise ConfigError("mpc_settings", f"must be one of {MPC_SETTINGS}, got {self.mpc_settings!r}")
        if self.on_overload not in ON_OVERLOAD:
            raise ConfigError("on_overload", f"must be one of {ON_OVERLOAD}, got {self.on_overload!r}")
        if not isinstance(self.task, TaskConfig):
            raise ConfigError("task", f"must be a TaskConfig, got {type(self.task).__name__}")
        _number(self, "mge_upright_above_deg", low=0.0)
        if self.mge_upright_above_deg > 0 and not self.task.observe_tilt:
            raise ConfigError("mge_upright_above_deg",
                              "the upright guide reads the measured tilt: set task.observe_tilt")
        if self.task.observe_tilt and self.mechanism == "imr":
            raise ConfigError("task.observe_tilt", "ImR's model rollouts predict observation (8) only")
        if self.mge_mpc_labels and self.mechanism != "mge":
            raise ConfigError("mge_mpc_labels", "labels the actor's states with MGE's MPC: needs an MGE method")
        for name in ("model_eta_online", "model_eta_optimistic", "mge_mpc_labels"):
            if not isinstance(getattr(self, name), bool):
                raise ConfigError(name, f"must be true or false, got {getattr(self, name)!r}")
        if self.model_eta_optimistic and not (self.model_eta_online and self.mpc_settings == "exploration"):
            raise ConfigError("model_eta_optimistic", "caps the online η of the exploration planner: needs "
                              "model_eta_online and mpc_settings = 'exploration'")
        if not isinstance(self.tensorboard, bool):
            raise ConfigError("tensorboard", f"must be true or false, got {self.tensorboard!r}")

    # --- derived ---
    @property
    def algorithm(self) -> str:
        """The SB3 base algorithm: 'ddpg', 'td3' or 'sac'."""
        return METHODS[self.method][0]

    @property
    def uses_cloning(self) -> bool:
        """Whether the actor loss has the cloning term (DDPG and TD3 with bc_weight > 0; not SAC)."""
        return self.bc_weight > 0 and self.algorithm != "sac"

    @property
    def mechanism(self) -> str | None:
        """'mge', 'imr' or None."""
        return METHODS[self.method][1]

    @classmethod
    def from_preset(cls, preset: str = "default", **changes) -> TrainConfig:
        """The config of a preset (PRESETS: 'default', 'paper', 'full-range') with some fields changed."""
        fields = dict(preset_fields(preset))
        if "task" in fields:
            fields["task"] = _task_from(fields["task"])
        return cls(**{**fields, **changes})

    def replace(self, **changes) -> TrainConfig:
        """A validated copy with some fields changed."""
        return dataclasses.replace(self, **changes)

    # --- (de)serialization ---
    def to_dict(self) -> dict:
        """Plain values (lists for tuples), the task as a nested dict; inverse of from_dict."""
        values = {}
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if f.name == "task":
                value = {k: list(v) if isinstance(v, tuple) else v for k, v in value.to_dict().items()}
            elif isinstance(value, tuple):
                value = list(value)
            values[f.name] = value
        return values

    @classmethod
    def from_dict(cls, values: dict) -> TrainConfig:
        """Build from a mapping (a TOML document); unknown keys and bad values name the field."""
        if not isinstance(values, dict):
            raise ConfigError("config", "must be a table of key = value pairs")
        known = {f.name: f for f in dataclasses.fields(cls)}
        kwargs = {}
        for key, value in values.items():
            if key not in known:
                raise ConfigError(key, "unknown TrainConfig field")
            if key == "task":
                kwargs["task"] = _task_from(value)
                continue
            default = known[key].default
            if default is dataclasses.MISSING:
                default = None
            kwargs[key] = _coerce(key, value, default)
        return cls(**kwargs)

    def to_toml(self) -> str:
        """The config as a TOML document that ``from_toml`` reads back to an equal config."""
        values = self.to_dict()
        task = values.pop("task")
        lines = ["# vcskill training run (vcskill.agents.TrainConfig)"]
        lines += [f"{k} = {_toml_value(v)}" for k, v in values.items()]
        lines += ["", "[task]"]
        lines += [f"{k} = {_toml_value(v)}" for k, v in task.items()]
        return "\n".join(lines) + "\n"

    @classmethod
    def from_toml(cls, text: str, source: str = "<config>", preset: str = "default") -> TrainConfig:
        """Fields of the TOML document over those of ``preset`` (PRESETS) over the defaults."""
        fields = preset_fields(preset)
        try:
            document = tomllib.loads(text)
        except tomllib.TOMLDecodeError as exc:
            raise ConfigError("config", f"{source} is not valid TOML: {exc}") from None
        values = {**fields, **document}
        if "task" in fields and isinstance(document.get("task", {}), dict):  # the file's [task] over the preset's
            values["task"] = {**fields["task"], **document.get("task", {})}
        return cls.from_dict(values)


def preset_fields(preset: str) -> dict:
    """The TrainConfig fields ``preset`` sets (PRESETS); ConfigError for an unknown name."""
    if preset not in PRESETS:
        raise ConfigError("preset", f"unknown preset {preset!r}; choose one of {', '.join(PRESETS)}")
    return PRESETS[preset]


def load_config(path: str | Path, preset: str | None = None, **overrides) -> TrainConfig:
    """Read a TOML file into a TrainConfig; ``overrides`` (not None) replace file values, which
    replace the ``preset``'s (PRESETS; None = the defaults)."""
    path = Path(path)
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise FileNotFoundError(f"config file {path} does not exist") from None
    except UnicodeDecodeError:
        raise ConfigError("config", f"{path} is not a text file") from None
    config = TrainConfig.from_toml(text, source=str(path), preset=preset or "default")
    changes = {k: v for k, v in overrides.items() if v is not None}
    return config.replace(**changes) if changes else config


# --- helpers ------------------------------------------------------------------------------
def _integer(config, name: str, minimum: int) -> None:
    value = getattr(config, name)
    if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
        raise ConfigError(name, f"must be an integer ≥ {minimum}, got {value!r}")


def _number(config, name: str, low=None, high=None, low_open=False, high_open=False) -> None:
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
        raise ConfigError(name, f"must be a finite number in {span}, got {value!r}")


def _coerce(name: str, value, default):
    """TOML value -> the field's Python type (lists to tuples, ints to floats); else unchanged."""
    if isinstance(default, tuple) or name == "net_arch":
        if not isinstance(value, list):
            raise ConfigError(name, f"must be a list, got {value!r}")
        return tuple(value)
    if isinstance(default, float) and isinstance(value, int) and not isinstance(value, bool):
        return float(value)
    return value


def _task_from(value) -> TaskConfig:
    if not isinstance(value, dict):
        raise ConfigError("task", "must be a table ([task])")
    defaults = TaskConfig()
    converted = {}
    for key, item in value.items():
        default = getattr(defaults, key, None)
        if isinstance(default, float) and isinstance(item, int) and not isinstance(item, bool):
            item = float(item)
        if isinstance(default, tuple) and not isinstance(item, list):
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
    if isinstance(value, dict) and not value:
        return "{}"
    raise TypeError(f"cannot write {value!r} as TOML")
