"""Table I: one-step prediction accuracy of the local models (paper §III.C, DESIGN.md protocol).

Transitions are collected from the simulator along trajectories of an exploring controller
(a mix of the noisy recovery heuristic, noisy constant-stiffness pushes with a random stiffness,
and random actions). Each model runs online through every episode, predicting s' from (s, a)
having seen only the earlier transitions of that episode, then being fed the true transition.
Errors are ‖ŝ' − s'‖₂ in normalized units; the winning rate is the share of tuples on which a
model has the lowest error of the four paper models (ties split the credit).
"""

from __future__ import annotations

import csv
import io
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from vcskill.env import PegInHoleEnv
from vcskill.experiments.baselines import PurePushController, RecoveryHeuristic
from vcskill.files import atomic_write_text, atomic_write_with
from vcskill.models import (
    KalmanLocalModel,
    LinearGaussianFit,
    NIWLocalModel,
    OnlineEtaPrior,
    SpringPrior,
    WeightedAverageModel,
)
from vcskill.rollout import Step, rollout
from vcskill.safety import overridden
from vcskill.task import TaskConfig

#: The paper's Table I: winning rate, mean error, error std.
PAPER_TABLE1 = {
    "Prior": (0.008, 0.1882, 0.1051),
    "Linear": (0.015, 0.2537, 0.2399),
    "Average": (0.131, 0.1772, 0.1357),
    "Kalman filter": (0.846, 0.1513, 0.1014),
}
PAPER_MODELS = tuple(PAPER_TABLE1)
EXPLORATION_NOISE = 0.2  # σ on the normalized action: 10 % of the range, as in training (§IV.B)


@dataclass
class Episode:
    """One episode of normalized transitions: s (T, 13), a (T, 6), s' (T, 13)."""

    s: np.ndarray
    a: np.ndarray
    s_next: np.ndarray
    controller: str


def model_factories(task: TaskConfig, n: int = 5, eta=None) -> dict[str, Callable]:
    """The four paper models plus the plain 50/50 average, with the fitting buffer n and η."""
    return {
        "Prior": lambda: SpringPrior(task, eta=eta, n=n),
        "Linear": lambda: LinearGaussianFit(n=n, task=task),
        "Average": lambda: NIWLocalModel(task, n=n, eta=eta),
        "Kalman filter": lambda: KalmanLocalModel(task, n=n, eta=eta),
        "50/50 average": lambda: WeightedAverageModel(task, n=n, eta=eta, weight=0.5),
        # KLMF variants that read the paper literally, to show what our two choices buy
        "KLMF, P = F P Fᵀ": lambda: KalmanLocalModel(task, n=n, eta=eta, p_mode="propagated"),
        "KLMF, R of (12)": lambda: KalmanLocalModel(task, n=n, eta=eta, r_mode="conditional"),
        # the variant the exploration planner uses: the fit corrects the prior (docs/models.md)
        "KLMF, residual fit": lambda: KalmanLocalModel(task, n=n, eta=eta, residual_fit=True),
        # η of the prior (13) estimated online from R_fitting (vcskill.models.eta), η0 = eta
        "Prior, η online": lambda: OnlineEtaPrior(task, eta=eta, n=n),
        "KLMF, η online": lambda: KalmanLocalModel(task, n=n, eta=eta, eta_online=True),
    }


class ExploringController:
    """Table I's exploring controller. Each episode it draws one of: the recovery heuristic (planar tasks
    only; it reads the planar pose), a constant push with a random stiffness per DOF and a random step,
    or uniformly random actions; the scripted ones get N(0, σ²) noise on the normalized action
    (σ = EXPLORATION_NOISE)."""

    STIFFNESS_RANGE = ((200.0, 500.0, 1.0), (4000.0, 4000.0, 200.0))
    """(low, high) of the push's stiffness per planar DOF kind (x, y, w) [N/m, N/m, N·m/rad]."""

    def __init__(self, task: TaskConfig, rng: np.random.Generator):
        self.task, self.rng = task, rng
        self.kind = "random"
        self.scripted = None

    def reset(self) -> None:
        rng = self.rng
        if self.task.dofs == "planar":
            self.kind = str(rng.choice(["heuristic", "push", "random"], p=[0.4, 0.4, 0.2]))
        else:
            self.kind = str(rng.choice(["push", "random"], p=[0.8, 0.2]))
        if self.kind == "heuristic":
            self.scripted = RecoveryHeuristic(self.task)
        else:
            low, high = (self.task.per_dof(bound) for bound in self.STIFFNESS_RANGE)
            stiffness = rng.uniform(low, high)
            self.scripted = PurePushController(self.task, stiffness=tuple(stiffness),
                                               step_mm=float(rng.uniform(0.2, 1.0)))

    def act(self, obs: np.ndarray, info: dict) -> np.ndarray:
        n = self.task.act_dim
        if self.kind == "random":
            action = self.rng.uniform(-1, 1, n)
        else:
            action = self.scripted.act(obs, info) + self.rng.normal(0, EXPLORATION_NOISE, n)
        return np.clip(action, -1, 1)


def collect_episodes(task: TaskConfig, n_tuples: int, seed: int, progress=None) -> list[Episode]:
    """Roll out the exploring controller until ``n_tuples`` transitions are collected (LPPR
    steps and failed simulation steps are not transitions of the learner, Algorithm 1)."""
    env = PegInHoleEnv(task)
    controller = ExploringController(task, np.random.default_rng(seed))
    episodes: list[Episode] = []
    total, first = 0, True
    while total < n_tuples:
        kept: list[Step] = []
        rollout(env, controller, seed=seed if first else None, on_step=kept.append)
        kept = [k for k in kept if not overridden(k.info) and k.info["sim_error"] is None]
        first = False
        kept = kept[:n_tuples - total]
        if kept:
            episodes.append(Episode(np.array([k.obs for k in kept], float), np.array([k.action for k in kept], float),
                                    np.array([k.next_obs for k in kept], float), controller.kind))
            total += len(kept)
            if progress is not None:
                progress.update(len(kept))
    return episodes


def online_residuals(episodes: list[Episode], factories: dict[str, Callable]) -> tuple[np.ndarray, np.ndarray]:
    """Residuals ŝ' − s' (N, M, 13) of each model, run online; and the step index within the episode (N,)."""
    residuals, steps = [], []
    models = {name: make() for name, make in factories.items()}
    for episode in episodes:
        for model in models.values():
            model.reset()
        for t, (s, a, s_next) in enumerate(zip(episode.s, episode.a, episode.s_next, strict=True)):
            row = []
            for model in models.values():
                mean, _ = model.predict(s, a)
                row.append(mean - s_next)
                model.update(s, a, s_next)
            residuals.append(row)
            steps.append(t)
    return np.array(residuals), np.array(steps)


def online_errors(episodes: list[Episode], factories: dict[str, Callable]) -> tuple[np.ndarray, np.ndarray]:
    """Prediction errors ‖ŝ' − s'‖₂ (N, M) of each model, run online; and the step index (N,)."""
    residuals, steps = online_residuals(episodes, factories)
    return np.linalg.norm(residuals, axis=2), steps


def source_markdown(errors: np.ndarray, names: list[str], episodes: list[Episode], title: str,
                    order: tuple[str, ...] | None = None) -> str:
    """Mean error of each model by the controller that produced the tuples (``Episode.controller``),
    in ``order`` (default: sorted)."""
    kinds = np.concatenate([[e.controller] * len(e.s) for e in episodes])
    present = [k for k in order if np.any(kinds == k)] if order else sorted(set(kinds))
    lines = [title, "", "| model | " + " | ".join(f"{k} ({int(np.sum(kinds == k))})" for k in present) + " |",
             "|---|" + "---|" * len(present)]
    for j, name in enumerate(names):
        lines.append(f"| {name} | " + " | ".join(f"{errors[kinds == k, j].mean():.4f}" for k in present) + " |")
    return "\n".join(lines) + "\n"


def controller_markdown(errors: np.ndarray, names: list[str], episodes: list[Episode]) -> str:
    """Mean error by the exploring controller that produced the tuples: where each model is good."""
    return source_markdown(errors, names, episodes, "**Mean error by exploring controller** (push: constant "
                           "stiffness, mostly in contact; heuristic: lift, rotate in free space, push; random: "
                           "uniform actions)", order=("heuristic", "push", "random"))


def component_markdown(residuals: np.ndarray, names: list[str], task: TaskConfig | None = None) -> str:
    """Mean error norm of each block of eq. (8) (sized by ``task``; planar by default): which part of the
    state a model gets wrong."""
    slices = (task or TaskConfig()).obs_slices
    blocks = {"e": slices["e"], "f": slices["f"], "Δf": slices["df"], "Δx": slices["dx"], "ξ": slices["xi"]}
    lines = ["**Mean error per block of the state (normalized units)**", "",
             "| model | " + " | ".join(blocks) + " |", "|---|" + "---|" * len(blocks)]
    for j, name in enumerate(names):
        cells = " | ".join(f"{np.linalg.norm(residuals[:, j, sl], axis=1).mean():.4f}" for sl in blocks.values())
        lines.append(f"| {name} | {cells} |")
    return "\n".join(lines) + "\n"


def winning_rates(errors: np.ndarray) -> np.ndarray:
    """Share of rows on which each column has the lowest error; exact ties split the credit."""
    best = errors.min(axis=1, keepdims=True)
    winners = np.isclose(errors, best, rtol=1e-12, atol=1e-15)
    return (winners / winners.sum(axis=1, keepdims=True)).mean(axis=0)


def summarize(errors: np.ndarray, names: list[str], paper_table: dict = PAPER_TABLE1) -> list[dict]:
    """Table rows: the four paper models compete for the winning rate; extra rows get it 5-way;
    ``paper_table``'s numbers beside them (empty for a task the paper has no Table I of)."""
    paper_cols = [names.index(m) for m in PAPER_MODELS]
    win4 = winning_rates(errors[:, paper_cols])
    win_all = winning_rates(errors)
    rows = []
    for j, name in enumerate(names):
        paper = paper_table.get(name, (None, None, None))
        rows.append({
            "model": name,
            "winning_rate": float(win4[paper_cols.index(j)]) if j in paper_cols else None,
            "winning_rate_all": float(win_all[j]),
            "mean_error": float(errors[:, j].mean()),
            "error_std": float(errors[:, j].std()),
            "median_error": float(np.median(errors[:, j])),
            "paper_winning_rate": paper[0],
            "paper_mean_error": paper[1],
            "paper_error_std": paper[2],
        })
    return rows


def format_cell(value, digits: int = 4) -> str:
    """A table cell: the number with ``digits`` decimals, or "–" where there is none (None, NaN)."""
    missing = value is None or (isinstance(value, float) and np.isnan(value))
    return "–" if missing else f"{value:.{digits}f}"


def markdown_table(rows: list[dict], title: str) -> str:
    lines = [
        f"**{title}**", "",
        "| model | winning rate (ours) | mean error (ours) | error std (ours) "
        "| winning rate (paper) | mean error (paper) | error std (paper) |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        cells = [format_cell(r["winning_rate"], 3), format_cell(r["mean_error"]), format_cell(r["error_std"]),
                 format_cell(r["paper_winning_rate"], 3), format_cell(r["paper_mean_error"]),
                 format_cell(r["paper_error_std"])]
        lines.append(f"| {r['model']} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def write_csv(path: Path, rows: list[dict]) -> None:
    """Rows of dicts as a CSV file, written atomically."""
    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, fieldnames=list(rows[0]))
    writer.writeheader()
    writer.writerows(rows)
    atomic_write_text(path, buffer.getvalue())


def plot_errors(errors: np.ndarray, names: list[str], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (left, right) = plt.subplots(1, 2, figsize=(11, 4))
    top = np.percentile(errors, 99)
    bins = np.linspace(0, top, 60)
    for j, name in enumerate(names):
        left.hist(np.clip(errors[:, j], 0, top), bins=bins, histtype="step", lw=1.5, label=name)
    left.set_xlabel("‖ŝ' − s'‖₂ (normalized units)")
    left.set_ylabel("tuples")
    left.set_title("one-step prediction error")
    left.legend(fontsize=8)
    right.boxplot([errors[:, j] for j in range(len(names))], showfliers=False)
    right.set_xticks(range(1, len(names) + 1), names, rotation=20, fontsize=8)
    right.set_title("error distribution (whiskers 1.5 IQR, outliers hidden)")
    fig.tight_layout()
    atomic_write_with(path, lambda tmp: fig.savefig(tmp, dpi=110, format="png"))
    plt.close(fig)


def run_table1(
    out: Path, n_tuples: int = 1000, seed: int = 0, task: TaskConfig | None = None,
    ablation: bool = True, tuning_seed_offset: int = 1000, show_progress: bool = True,
) -> dict:
    """Collect, evaluate, write table1.csv / table1.md / table1_errors.png (+ the n × η ablation)."""
    from tqdm import tqdm

    task = task or TaskConfig()
    out.mkdir(parents=True, exist_ok=True)
    with tqdm(total=n_tuples, desc="table1: collecting tuples", disable=not show_progress, unit="tuple") as bar:
        episodes = collect_episodes(task, n_tuples, seed, progress=bar)
    factories = model_factories(task)
    names = list(factories)
    residuals, steps = online_residuals(episodes, factories)
    errors = np.linalg.norm(residuals, axis=2)
    paper_table = PAPER_TABLE1 if task.dofs == "planar" else {}  # the paper's Table I is planar
    rows = summarize(errors, names, paper_table)
    full = steps >= 5
    rows_full = summarize(errors[full], names, paper_table)
    write_csv(out / "table1.csv", rows)
    np.savez_compressed(out / "table1_errors.npz", errors=errors, steps=steps, names=np.array(names))
    plot_errors(errors, names, out / "table1_errors.png")
    text = [
        f"# Table I — prediction performance ({len(errors)} tuples, {len(episodes)} episodes, seed {seed})\n",
        markdown_table(rows, "All tuples"),
        markdown_table(rows_full, f"Tuples with a full fitting buffer (step ≥ n = 5 in its episode; {full.sum()})"),
        "Winning rate: among the four paper models (ties split the credit). The rows below them are extra: "
        "a plain 50/50 average, KLMF with eq. (14)'s propagated P or eq. (12)'s R, KLMF fitted to the "
        "prior's residual, and the prior / KLMF with η estimated online from R_fitting (docs/models.md)."
        + ("" if paper_table else f" The paper's Table I is planar: it has no numbers for this {task.dofs} task.")
        + "\n",
        component_markdown(residuals, names, task),
        controller_markdown(errors, names, episodes),
    ]
    result = {"rows": rows, "rows_full_buffer": rows_full, "n_tuples": len(errors), "episodes": len(episodes)}
    if ablation:
        ablation_rows = run_ablation(task, n_tuples, seed + tuning_seed_offset, show_progress)
        write_csv(out / "table1_ablation.csv", ablation_rows)
        text.append(ablation_markdown(ablation_rows, seed + tuning_seed_offset))
        result["ablation"] = ablation_rows
    atomic_write_text(out / "table1.md", "\n".join(text))
    return result


def run_ablation(task: TaskConfig, n_tuples: int, seed: int, show_progress: bool = True,
                 ns=(3, 5, 10, 20), etas=(0.9, 0.99, 1.0)) -> list[dict]:
    """Mean error and winning rate of every model over n × η, on a separate (tuning) seed."""
    from tqdm import tqdm

    episodes = collect_episodes(task, n_tuples, seed)
    rows = []
    for n in tqdm(ns, desc="table1: ablation n × η", disable=not show_progress):
        for eta in etas:
            factories = model_factories(task, n=n, eta=(eta, eta, eta))
            names = list(factories)
            errors, _ = online_errors(episodes, factories)
            for r in summarize(errors, names):
                rows.append({"n": n, "eta": eta, "model": r["model"], "winning_rate": r["winning_rate"],
                             "mean_error": r["mean_error"], "error_std": r["error_std"]})
    return rows


def ablation_markdown(rows: list[dict], seed: int) -> str:
    lines = [
        f"**Ablation over the fitting buffer n and the clamping probability η (tuning seed {seed})**",
        "",
        "| n | η | Prior | Linear | Average | Kalman filter | 50/50 average | Kalman winning rate |",
        "|---|---|---|---|---|---|---|---|",
    ]
    keys = sorted({(r["n"], r["eta"]) for r in rows})
    for n, eta in keys:
        cell = {r["model"]: r for r in rows if r["n"] == n and r["eta"] == eta}
        errs = " | ".join(format_cell(cell[m]["mean_error"]) for m in (*PAPER_MODELS, "50/50 average"))
        lines.append(f"| {n} | {eta} | {errs} | {format_cell(cell['Kalman filter']['winning_rate'], 3)} |")
    return "\n".join(lines) + "\n\nCells: mean error (normalized units).\n"
