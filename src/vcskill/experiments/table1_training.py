"""Table I on training data: the local models evaluated on the transitions of actual training runs.

The paper's Table I database was "collected from the actual system in previous experiments"
(§III.C), i.e. from training. Here the tuples are the stored transitions of one MGE and one DDPG
run (110 episodes each by default): exactly what R_DDPG and R_fitting receive in Algorithm 1 —
no step taken while LPPR acted (eq. 20) and no failed simulation step. They are read from the
replay buffer after every episode (the last ``record.stored`` rows; ``Trainer.run_episode`` adds
only those), so episode boundaries are exact and the buffer's capacity does not matter. Each
model then runs online within each episode and is reset between episodes (``online_residuals``),
as on the exploring controller's data.

Runs are cached as ``<cache>/<method>-seed<S>-ep<M>.npz`` so that the evaluation can be repeated
without training again. Contact modes (for the breakdown) come from the state alone, see
:func:`contact_modes`.
"""

from __future__ import annotations

import hashlib
import json
import tempfile
from collections.abc import Callable
from pathlib import Path

import numpy as np

from vcskill.experiments.table1 import (
    PAPER_MODELS,
    Episode,
    component_markdown,
    format_cell,
    markdown_table,
    model_factories,
    online_residuals,
    source_markdown,
    summarize,
    winning_rates,
    write_csv,
)
from vcskill.files import atomic_write_text
from vcskill.models import ClampingEstimator
from vcskill.task import TaskConfig

BLOCKS = {"e": slice(0, 3), "f": slice(3, 6), "Δf": slice(6, 9), "Δx": slice(9, 12), "ξ": slice(12, 13)}
MODES = ("free space", "contact", "inserted")
#: |f_i|/f^Lmt_i above which a transition counts as in contact (1 N of 40 N, 0.125 N·m of 5 N·m).
CONTACT_THRESHOLD = 0.025
CACHE_VERSION = 1


def split_episodes(obs: np.ndarray, actions: np.ndarray, next_obs: np.ndarray, counts, sources) -> list[Episode]:
    """Cut consecutive transitions (N, ·) into episodes of ``counts`` rows each (sum = N)."""
    counts = [int(c) for c in counts]
    if sum(counts) != len(obs):
        raise ValueError(f"counts: sum {sum(counts)} ≠ {len(obs)} transitions")
    bounds = np.cumsum([0, *counts])
    return [Episode(obs[lo:hi].astype(float), actions[lo:hi].astype(float), next_obs[lo:hi].astype(float), src)
            for lo, hi, src in zip(bounds[:-1], bounds[1:], sources, strict=True) if hi > lo]


def _cache_path(cache: Path, method: str, seed: int, episodes: int, overrides: dict) -> Path:
    tag = ""
    if overrides:
        tag = "-" + hashlib.sha1(json.dumps(overrides, sort_keys=True, default=repr).encode()).hexdigest()[:8]
    return cache / f"{method}-seed{seed}-ep{episodes}{tag}.npz"


def collect_training_run(method: str, seed: int, episodes: int = 110, cache: Path | None = None,
                         overrides: dict | None = None, on_episode: Callable | None = None) -> list[Episode]:
    """The stored (non-LPPR) transitions of one training run, one :class:`Episode` per episode.

    ``Episode.controller`` is ``"<method>:mpc"`` for MGE's MPC-guided episodes, else
    ``"<method>:actor"``. Trains with ``vcskill.agents.training.train`` (torch threads 1, no
    TensorBoard, no plots) unless ``cache`` holds the run. ``overrides``: TrainConfig fields, nested as in TOML.
    (``task`` may be a TaskConfig). ``on_episode(record)``: called with each EpisodeRecord while
    training (not when the run comes from the cache).
    """
    overrides = dict(overrides or {})
    path = _cache_path(Path(cache), method, seed, episodes, overrides) if cache is not None else None
    if path is not None and path.is_file():
        data = np.load(path, allow_pickle=False)
        if int(data["version"]) == CACHE_VERSION:
            return split_episodes(data["obs"], data["actions"], data["next_obs"], data["counts"],
                                  [str(s) for s in data["sources"]])
    import torch

    from vcskill.agents.config import TrainConfig, merge_changes
    from vcskill.agents.training import train

    torch.set_num_threads(1)
    changes = {key: value for key, value in overrides.items() if not isinstance(value, TaskConfig)}
    # the paper's Table I data came from its own training runs: the paper's learner (with our
    # exploration planner, as when Table I was measured: the bare planner barely moves the peg)
    config = TrainConfig.from_preset("paper-learner", merge_changes(
        {"run": {"tensorboard": False, "checkpoint_every": episodes + 1}},
        merge_changes(changes, {"method": method, "seed": seed, "episodes": episodes})))
    if isinstance(overrides.get("task"), TaskConfig):
        config = config.replace(task=overrides["task"])
    chunks: list[dict] = []
    counts, sources = [], []

    def keep(trainer, record) -> None:
        # Trainer.run_episode added exactly record.stored transitions (LPPR / sim-error steps skipped)
        stored = trainer.model.replay_buffer.real_transitions()
        k = int(record.stored)
        if k > len(stored["obs"]):
            raise RuntimeError("an episode stored more transitions than the replay buffer holds")
        chunks.append({key: stored[key][len(stored[key]) - k:] for key in ("obs", "actions", "next_obs")})
        counts.append(k)
        sources.append(f"{method}:{record.action_source}")
        if on_episode is not None:
            on_episode(record)

    with tempfile.TemporaryDirectory(prefix="vcskill-table1-") as tmp:
        train(config, Path(tmp) / "run", callback=keep, plot=False)
    obs, actions, next_obs = (np.concatenate([c[key] for c in chunks]).astype(float)
                              for key in ("obs", "actions", "next_obs"))
    if path is not None:
        path.parent.mkdir(parents=True, exist_ok=True)
        np.savez_compressed(path, version=CACHE_VERSION, obs=obs, actions=actions, next_obs=next_obs,
                            counts=np.array(counts), sources=np.array(sources))
    return split_episodes(obs, actions, next_obs, counts, sources)


def contact_modes(s: np.ndarray, s_next: np.ndarray, threshold: float = CONTACT_THRESHOLD) -> np.ndarray:
    """Mode of each normalized transition (N,): 'inserted' if ξ_{t+1} > 0 (the tip is in the hole),
    else 'contact' if any |f_i| at t or t+1 exceeds ``threshold`` (normalized), else 'free space'."""
    s, s_next = np.atleast_2d(s), np.atleast_2d(s_next)
    force = np.maximum(np.abs(s[:, 3:6]).max(axis=1), np.abs(s_next[:, 3:6]).max(axis=1))
    return np.where(s_next[:, 12] > 0, "inserted", np.where(force > threshold, "contact", "free space"))


def online_eta(episodes: list[Episode], task: TaskConfig, eta0=None, window: int = 5,
               strength: float = 1.0) -> np.ndarray:
    """η̂ (N, 3) in force at each tuple's prediction (estimated from the earlier tuples of its episode)."""
    estimator = ClampingEstimator(task, eta0=eta0, window=window, strength=strength)
    out = []
    for episode in episodes:
        estimator.reset()
        for s, a, s_next in zip(episode.s, episode.a, episode.s_next, strict=True):
            out.append(estimator.eta.copy())
            estimator.update(s, a, s_next)
    return np.array(out)


def realized_ratio(episodes: list[Episode], task: TaskConfig) -> tuple[np.ndarray, np.ndarray]:
    """(u, Δx') (N, 3) in SI units: commanded and realized motion of every tuple (eq. 13)."""
    s = np.concatenate([e.s for e in episodes])
    a = np.concatenate([e.a for e in episodes])
    s_next = np.concatenate([e.s_next for e in episodes])
    return ClampingEstimator.commanded_realized(task, s, a, s_next)


def mode_markdown(errors: np.ndarray, residuals: np.ndarray, names: list[str], modes: np.ndarray) -> str:
    """Per contact mode: mean error and 4-way winning rate of every model, then per-block errors."""
    present = [m for m in MODES if np.any(modes == m)]
    paper_cols = [names.index(m) for m in PAPER_MODELS]
    lines = ["**Mean error (winning rate among the four paper models) by contact mode**", "",
             "| model | " + " | ".join(f"{m} ({int(np.sum(modes == m))})" for m in present) + " |",
             "|---|" + "---|" * len(present)]
    win = {m: winning_rates(errors[modes == m][:, paper_cols]) for m in present}
    for j, name in enumerate(names):
        cells = []
        for m in present:
            w = f" ({win[m][paper_cols.index(j)]:.3f})" if j in paper_cols else ""
            cells.append(f"{errors[modes == m, j].mean():.4f}{w}")
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    text = "\n".join(lines) + "\n"
    for m in present:
        text += "\n" + component_markdown(residuals[modes == m], names).replace(
            "**Mean error per block of the state (normalized units)**",
            f"**Mean error per block of the state — {m} ({int(np.sum(modes == m))} tuples)**")
    return text


def dof_markdown(residuals: np.ndarray, names: list[str]) -> str:
    """Mean |error| of e and Δx per DOF (normalized): which direction dominates the error."""
    cols = {"e_x": 0, "e_y": 1, "e_w": 2, "Δx_x": 9, "Δx_y": 10, "Δx_w": 11}
    lines = ["**Mean |error| of e and Δx per DOF (normalized units)**", "",
             "| model | " + " | ".join(cols) + " |", "|---|" + "---|" * len(cols)]
    for j, name in enumerate(names):
        lines.append(f"| {name} | " + " | ".join(f"{np.abs(residuals[:, j, c]).mean():.4f}" for c in cols.values())
                     + " |")
    return "\n".join(lines) + "\n"


def eta_markdown(eta_hat: np.ndarray, modes: np.ndarray, u: np.ndarray, dx: np.ndarray) -> str:
    """η̂ by contact mode (mean per DOF) beside the pooled realized/commanded ratio 1 − Σ uΔx/Σ u²."""
    lines = ["**η̂ online by contact mode** (mean of the estimate in force per tuple; in brackets the "
             "pooled clamping of the mode's own tuples, 1 − Σ u·Δx / Σ u²)", "",
             "| mode | tuples | η̂_x | η̂_y | η̂_w |", "|---|---|---|---|---|"]
    for m in ("all", *MODES):
        sel = np.ones(len(modes), bool) if m == "all" else modes == m
        if not sel.any():
            continue
        pooled = 1 - (u[sel] * dx[sel]).sum(axis=0) / np.maximum((u[sel] ** 2).sum(axis=0), 1e-300)
        cells = " | ".join(f"{eta_hat[sel, i].mean():.3f} ({pooled[i]:.3f})" for i in range(3))
        lines.append(f"| {m} | {int(sel.sum())} | {cells} |")
    return "\n".join(lines) + "\n"


def target_line(rows: list[dict]) -> str:
    """KLMF's mean error against the best other paper model's, and its winning rate (issue target)."""
    by = {r["model"]: r for r in rows}
    klmf = by["Kalman filter"]
    best_other = min((by[m] for m in PAPER_MODELS if m != "Kalman filter"), key=lambda r: r["mean_error"])
    ratio = klmf["mean_error"] / best_other["mean_error"]
    return (f"KLMF mean error / best other paper model ({best_other['model']}): {ratio:.3f} "
            f"(target ≤ 0.75); KLMF winning rate {klmf['winning_rate']:.3f} (target ≥ 0.85).")


def evaluate(episodes: list[Episode], task: TaskConfig, factories: dict[str, Callable] | None = None) -> dict:
    """Residuals, errors, table rows, contact modes and η̂ of ``episodes``."""
    factories = factories or model_factories(task)
    names = list(factories)
    residuals, steps = online_residuals(episodes, factories)
    errors = np.linalg.norm(residuals, axis=2)
    s = np.concatenate([e.s for e in episodes])
    s_next = np.concatenate([e.s_next for e in episodes])
    u, dx = realized_ratio(episodes, task)
    return {"names": names, "residuals": residuals, "errors": errors, "steps": steps,
            "rows": summarize(errors, names), "rows_full": summarize(errors[steps >= 5], names),
            "modes": contact_modes(s, s_next), "eta_hat": online_eta(episodes, task), "u": u, "dx": dx}


def run_table1_training(out: Path, methods=("mge", "ddpg"), seed: int = 0, episodes: int = 110,
                        cache: Path | None = None, task: TaskConfig | None = None) -> dict:
    """Train (or load) the runs, evaluate, write table1_training.csv / .md and the npz of errors."""
    task = task or TaskConfig()
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    cache = Path(cache) if cache is not None else out / "runs"
    data: list[Episode] = []
    for method in methods:
        data += collect_training_run(method, seed, episodes, cache=cache)
    result = evaluate(data, task)
    names, errors, residuals, modes = result["names"], result["errors"], result["residuals"], result["modes"]
    full = result["steps"] >= 5
    write_csv(out / "table1_training.csv", result["rows"])
    np.savez_compressed(out / "table1_training_errors.npz", errors=errors, steps=result["steps"],
                        names=np.array(names), modes=modes, eta_hat=result["eta_hat"])
    text = [
        f"# Table I on training data ({len(errors)} tuples, {len(data)} episodes: "
        f"{', '.join(methods)} × {episodes} episodes, training seed {seed}; LPPR steps excluded)\n",
        markdown_table(result["rows"], "All tuples"),
        target_line(result["rows"]) + "\n",
        markdown_table(result["rows_full"], f"Tuples with a full fitting buffer (step ≥ n = 5; {int(full.sum())})"),
        component_markdown(residuals, names),
        dof_markdown(residuals, names),
        mode_markdown(errors, residuals, names, modes),
        source_markdown(errors, names, data, "**Mean error by source of the tuples**"),
        eta_markdown(result["eta_hat"], modes, result["u"], result["dx"]),
    ]
    atomic_write_text(out / "table1_training.md", "\n".join(text))
    return {k: result[k] for k in ("rows", "rows_full", "names")} | {"n_tuples": len(errors), "episodes": len(data),
                                                                      "text": "\n".join(text)}


def format_rows(rows: list[dict]) -> str:
    """One line per model: winning rate, mean error, std (for quick printing)."""
    return "\n".join(f"{r['model']:<28} {format_cell(r['winning_rate'], 3):>6} {r['mean_error']:.4f} "
                     f"{r['error_std']:.4f}" for r in rows)
