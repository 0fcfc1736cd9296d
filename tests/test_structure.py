"""The code base's structure: imports run one way, one episode loop, and the fixes of its clean-up."""

import ast
import re
from pathlib import Path

import numpy as np
import pytest
from tests.conftest import physical_step

from vcskill.env import LPPREventLog, PegInHoleEnv
from vcskill.rollout import Ending, Start, evaluation_starts, rollout, table2_starts
from vcskill.task import TaskConfig

SRC = Path(__file__).resolve().parents[1] / "src" / "vcskill"

#: The layers, lowest first: a module may import from its own layer and the layers below it.
LAYERS = [
    {"errors", "files", "task"},
    {"sim", "reward", "safety"},
    {"env", "rendering", "rollout"},
    {"bridge"},
    {"registration"},
    {"models"},
    {"planning"},
    {"agents"},
    {"experiments"},
    {"cli"},
]


def _layer(module: str) -> int:
    top = module.split(".")[1] if module.startswith("vcskill.") else ""
    for i, layer in enumerate(LAYERS):
        if top in layer:
            return i
    raise AssertionError(f"{module} is in no layer of LAYERS")


def _imports(path: Path) -> set[str]:
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            found.add(node.module)
        elif isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names)
    return {m for m in found if m.startswith("vcskill.")}


def test_imports_run_one_way_and_have_no_cycle():
    """task → sim → env → (bridge → registration) → models → planning → agents → experiments → cli,
    counting lazy imports inside functions too."""
    upward = []
    for path in SRC.rglob("*.py"):
        name = "vcskill." + ".".join(path.relative_to(SRC).with_suffix("").parts)
        if name.endswith(".__init__"):
            name = name[: -len(".__init__")]
        if name == "vcskill":
            continue
        for imported in _imports(path):
            if _layer(imported) > _layer(name):
                upward.append(f"{name} imports {imported}")
    assert not upward, upward


def test_one_episode_loop_in_src():
    """Only ``rollout`` steps an env until the episode ends (`while True` … `env.step`)."""
    loops = []
    for path in SRC.rglob("*.py"):
        text = path.read_text()
        for match in re.finditer(r"while True:", text):
            body = text[match.end(): match.end() + 600]
            if re.search(r"\benv\.step\(", body):
                loops.append(f"{path.relative_to(SRC)}:{text[:match.start()].count(chr(10)) + 1}")
    assert len(loops) == 1 and loops[0].startswith("rollout.py:"), loops


class _Constant:
    def __init__(self, action):
        self.action = np.asarray(action, dtype=np.float32)
        self.resets = 0

    def reset(self):
        self.resets += 1

    def act(self, obs, info):
        return self.action


def test_rollout_endings_and_step_callback():
    env = PegInHoleEnv(TaskConfig(max_steps=5))
    steps = []
    # stay put in free space: a time-out after T steps, every step seen by on_step
    still = _Constant([0, 0, 0, 0, 0, 0])
    outcome = rollout(env, still, Start(1.0, 0.2), on_step=steps.append)
    assert outcome.ending is Ending.TIME_OUT and outcome.steps == 5 == len(steps) and still.resets == 1
    assert [s.t for s in steps] == list(range(5)) and steps[-1].truncated
    assert outcome.angle_deg == 1.0 and outcome.offset_mm == 0.2
    assert outcome.episode_return == pytest.approx(sum(s.reward for s in steps))
    # rise 1 mm a step: the tip passes 10 mm above the mouth and leaves the workspace
    outcome = rollout(PegInHoleEnv(), _Constant([0, 1, 0, 0, 0, 0]), Start(0.0, 0.0))
    assert outcome.ending is Ending.OUT_OF_WORKSPACE and outcome.out_of_workspace and not outcome.success
    # a stiff push from 3° wedges and overloads (docs/task.md)
    push = _Constant(PegInHoleEnv().encode_action([0, -1e-3, 0, 1000.0, 2000.0, 200.0]))
    outcome = rollout(PegInHoleEnv(), push, Start(3.0, 0.0))
    assert outcome.ending is Ending.OVERLOAD and outcome.first_overload_depth_mm is not None
    assert max(outcome.peak_wrench) > 0 and outcome.as_dict()["outcome"] == "overload"


def test_starts_cover_both_signs_as_mirror_pairs():
    task = TaskConfig()
    starts = table2_starts(task, [0, 4, 9], trials=3, seed=7)
    assert len(starts) == 3 * 3 * 2
    for plus, minus in zip(starts[::2], starts[1::2], strict=True):
        assert minus == plus.mirrored() == Start(-plus.angle_deg, -plus.offset_mm)
        assert abs(plus.offset_mm) <= task.hole_offset_range_mm
    assert starts == table2_starts(task, [0, 4, 9], trials=3, seed=7)  # seeded
    with pytest.raises(ValueError, match="magnitudes"):
        table2_starts(task, [-3], 1, 0)
    fixed = evaluation_starts(task, 10)
    assert sorted(s.angle_deg for s in fixed) == pytest.approx(list(np.linspace(-3, 3, 10)))


# --- fixes of the clean-up (each test failed before its fix) -------------------------------------
def test_continue_mode_overload_is_not_terminal_and_gets_no_terminal_reward():
    """Eq. (11) adds r_end in terminal states; in "continue" mode an overload does not end the episode."""
    task = TaskConfig(force_limit_xy_N=4.0, torque_limit_Nm=0.05, start_gap_mm=0.0)
    for mode, ends in (("continue", False), ("recover", True)):
        env = PegInHoleEnv(task, normalized=False, on_overload=mode)
        env.reset(seed=0, options={"angle_deg": 2.0, "offset_mm": 0.0})
        for _ in range(20):
            _, reward, terminated, truncated, info = physical_step(env, dy=-1e-3, k=(4000.0, 4000.0, 200.0))
            if info["overload"]:
                break
        assert info["overload"], "the low limits must overload on contact"
        assert terminated is ends
        assert info["reward_terms"]["end"] == (-1.0 if ends else 0.0)
        assert reward == pytest.approx(sum(info["reward_terms"].values()))


def test_failed_recovery_still_reports_its_lppr_event():
    """A recovery that falls back to a fresh start is logged and reported at the reset."""
    task = TaskConfig(force_limit_xy_N=4.0, torque_limit_Nm=0.05, start_gap_mm=0.0)
    env = LPPREventLog(PegInHoleEnv(task, normalized=False))
    env.reset(seed=0, options={"angle_deg": 2.0})
    for _ in range(20):
        *_, terminated, _, info = physical_step(env, dy=-1e-3, k=(4000.0, 4000.0, 200.0))
        if terminated:
            break
    monkey_fail = env.unwrapped._sim_error
    env.unwrapped._sim_error = lambda result: "forced failure"
    _, info = env.reset()
    env.unwrapped._sim_error = monkey_fail
    assert info["start"] == "fresh" and info["recovery_failed"] and "lppr_event" in info
    assert len(env.events) == 1 and env.events[0]["next"] is None
    physical_step(env)
    assert env.events[0]["next"] is None  # a fresh start's first step is not the recovery's "next"


def test_the_config_names_the_planners_and_eta_modes_that_exist():
    from vcskill.agents import config
    from vcskill.planning import settings

    assert set(config.PLANNERS) == set(settings.PLANNERS) and config.ETA_MODES == settings.ETA_MODES
    assert config.GUIDE_MODELS == settings.GUIDE_MODELS


def test_mge_rejects_unknown_planner_settings():
    from vcskill.agents.mge import make_guide
    from vcskill.planning.settings import EXPLORATION, guide_model

    with pytest.raises(ValueError, match="exploraton"):
        make_guide(TaskConfig(), planner="exploraton")
    with pytest.raises(ValueError, match="eta_mode"):
        guide_model(TaskConfig(), EXPLORATION, eta_mode="sometimes")


def test_render_contact_sheet_is_side_by_side(tmp_path):
    from vcskill.cli import main

    assert main(["render", "--controller", "push", "--angle", "1", "--frames", "3", "--out", str(tmp_path)]) == 0
    from PIL import Image

    frame = np.asarray(Image.open(tmp_path / "step_000.png"))
    sheet = np.asarray(Image.open(tmp_path / "sheet.png"))
    assert sheet.shape[0] == frame.shape[0] and sheet.shape[1] == 3 * frame.shape[1]
    gif = Image.open(tmp_path / "episode.gif")
    assert gif.n_frames == len(list(tmp_path.glob("step_*.png"))) > 3


def test_every_command_prints_its_help(capsys):
    """`vcskill COMMAND --help` renders for every command (a '%' in a help text once broke `train --help`)."""
    from vcskill.cli import COMMANDS, main

    for name in COMMANDS:
        with pytest.raises(SystemExit) as exit_:
            main([name, "--help"])
        assert exit_.value.code == 0 and "usage: vcskill" in capsys.readouterr().out, name
