"""The per-episode training log: records, CSV (rewritten atomically), learning-curve metrics and PNG.

The CSV holds only quantities that are a function of the config and seed (no wall times), so a
resumed run writes byte-for-byte the log of an uninterrupted one.
"""

from __future__ import annotations

import csv
import dataclasses
import io
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from vcskill.files import atomic_write_text, atomic_write_with


@dataclass
class EpisodeRecord:
    """One training episode."""

    episode: int
    """1-based."""
    episode_return: float
    length: int
    """Env steps."""
    success: bool
    overloads: int
    """Steps that ended in an overload."""
    lppr_events: int
    """LPPR actions: the recovery at this episode's reset + steps flagged ``lppr_active``."""
    action_source: str
    """'mpc' (MGE's guide acted: its first I episodes, or a guided replay) or 'actor'."""
    mpc_steps: int
    """Executed actions chosen by the MPC."""
    actor_steps: int
    """Executed actions chosen by the learner's policy."""
    stored: int
    """Transitions added to the replay buffer (and R_fitting)."""
    skipped: int
    """Transitions not stored: LPPR acted (or the simulation failed)."""
    synthetic: int
    """Imagined transitions added (ImR)."""
    start: str
    """'fresh' or 'recovered' (the LPPR recovery of the previous overload, §II.C)."""
    out_of_workspace: bool
    total_steps: int
    """Env steps since the start of training."""
    eval_success: float | None = None
    """Deterministic success rate on the fixed starts after this episode (None: not evaluated)."""
    eval_return: float | None = None
    """Mean return of that evaluation."""
    cell: dict | None = None
    """The episode's start and cell as its reset drew them (tilt, hidden offset, hole axis, sensor bias,
    stiffness error, randomized fields; ``PegInHoleEnv`` reset ``info["cell"]``): cells.csv, not episodes.csv."""


FIELDS = [f.name for f in dataclasses.fields(EpisodeRecord) if f.name != "cell"]
"""The columns of episodes.csv."""


def _cell(value) -> str:
    if value is None:
        return ""
    if isinstance(value, bool):
        return "1" if value else "0"
    if isinstance(value, float):
        return repr(value)
    return str(value)


def records_to_csv(records: list[EpisodeRecord]) -> str:
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(FIELDS)
    for record in records:
        writer.writerow([_cell(getattr(record, name)) for name in FIELDS])
    return buffer.getvalue()


def write_csv(path: str | Path, records: list[EpisodeRecord]) -> None:
    atomic_write_text(path, records_to_csv(records))


_VECTOR_NAMES = {3: ("x", "y", "w"), 6: ("x", "y", "z", "rx", "ry", "rz"), 2: ("x", "z")}
"""Column suffixes of a vector in cells.csv by its length: a planar or spatial per-DOF vector, a spatial
hole offset (x, z)."""


def cells_to_csv(records: list[EpisodeRecord]) -> str:
    """cells.csv: one row per episode with the start and the cell it met; vectors one column per DOF."""
    rows = []
    for record in records:
        row = {"episode": record.episode, "start": record.start}
        for key, value in (record.cell or {}).items():
            if isinstance(value, (list, tuple)):
                row.update({f"{key}_{dof}": v for dof, v in zip(_VECTOR_NAMES[len(value)], value, strict=True)})
            else:
                row[key] = value
        rows.append(row)
    columns = list(dict.fromkeys(key for row in rows for key in row))
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(columns)
    for row in rows:
        writer.writerow([_cell(row.get(name)) for name in columns])
    return buffer.getvalue()


def read_csv(path: str | Path) -> list[dict[str, str]]:
    with open(path, newline="") as handle:
        return list(csv.DictReader(handle))


def rolling_success(records: list[EpisodeRecord], window: int = 10) -> np.ndarray:
    """Mean training success over the last ``window`` episodes (fewer at the start), per episode."""
    success = np.array([float(r.success) for r in records])
    out = np.empty(len(success))
    for i in range(len(success)):
        out[i] = success[max(0, i + 1 - window): i + 1].mean()
    return out


def episodes_to_rolling_success(records: list[EpisodeRecord], threshold: float = 0.9, window: int = 10) -> int | None:
    """First episode (1-based) whose full window of ``window`` episodes reaches ``threshold`` success."""
    rolling = rolling_success(records, window)
    for i in range(window - 1, len(records)):
        if rolling[i] >= threshold - 1e-12:
            return records[i].episode
    return None


def episodes_to_eval_success(records: list[EpisodeRecord], threshold: float = 0.9) -> int | None:
    """First episode after which the deterministic evaluation reached ``threshold``."""
    for record in records:
        if record.eval_success is not None and record.eval_success >= threshold - 1e-12:
            return record.episode
    return None


def plot_learning_curve(path: str | Path, records: list[EpisodeRecord], title: str,
                        mge_episodes: int = 0, window: int = 10) -> None:
    """PNG: return per episode (+ rolling mean), rolling success and deterministic evaluations."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    episodes = np.array([r.episode for r in records])
    returns = np.array([r.episode_return for r in records])
    rolling_return = np.array([returns[max(0, i + 1 - window): i + 1].mean() for i in range(len(returns))])
    fig, (ax_r, ax_s) = plt.subplots(2, 1, figsize=(7, 6), sharex=True)
    ax_r.plot(episodes, returns, ".", color="0.6", label="episode return")
    ax_r.plot(episodes, rolling_return, "-", color="C0", label=f"rolling mean ({window})")
    ax_r.set_ylabel("return")
    ax_r.set_title(title)
    ax_s.plot(episodes, rolling_success(records, window), "-", color="C1", label=f"training success ({window})")
    evaluated = [r for r in records if r.eval_success is not None]
    if evaluated:
        ax_s.plot([r.episode for r in evaluated], [r.eval_success for r in evaluated], "o-", color="C2",
                  label="deterministic evaluation")
    ax_s.set_ylim(-0.05, 1.05)
    ax_s.set_ylabel("success rate")
    ax_s.set_xlabel("episode")
    for ax in (ax_r, ax_s):
        if mge_episodes:
            ax.axvspan(0.5, mge_episodes + 0.5, color="C3", alpha=0.08, label="MPC explores (MGE)")
        ax.grid(alpha=0.3)
        ax.legend(loc="best", fontsize=8)
    fig.tight_layout()
    atomic_write_with(path, lambda tmp: fig.savefig(tmp, format="png", dpi=100), suffix=".png")
    plt.close(fig)


def finite_or_none(value: float | None) -> float | None:
    return None if value is None or not math.isfinite(value) else float(value)
