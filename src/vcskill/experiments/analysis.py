"""Fig. 4, Table II and Fig. 5 from the records of a learning sweep (``learning.training_job``).

Every function takes ``runs``: {method: [job result dict, one per seed]} and writes CSV, Markdown
and PNG files; the paper's numbers stand beside ours where it reports them.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from vcskill.experiments.learning import METHOD_LABELS
from vcskill.experiments.robustness import ANGLES_DEG, PAPER_TABLE2
from vcskill.experiments.table1 import format_cell as fmt
from vcskill.experiments.table1 import write_csv
from vcskill.files import atomic_write_text, atomic_write_with
from vcskill.task import TaskConfig

MAX_RECOVERIES = TaskConfig().max_recoveries_in_a_row
PAPER_LPPR = {"overloads": 816, "episodes": 1100, "recovered_in_one_step": 1.0, "inside_next_step": 1.0}


def _label(method: str) -> str:
    return METHOD_LABELS.get(method, method)


def _write_csv(path: Path, rows: list[dict]) -> None:
    if rows:
        write_csv(path, rows)


def _save(fig, path: Path) -> None:
    import matplotlib.pyplot as plt

    atomic_write_with(path, lambda tmp: fig.savefig(tmp, dpi=110, format="png"))
    plt.close(fig)


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


# --- Fig. 4 -----------------------------------------------------------------------------------
def fig4(runs: dict[str, list[dict]], out: Path, eval_every: int = 5) -> dict:
    """Mean ± std training return per episode, the std curve, episodes to 90 %, AUC, Mann–Whitney."""
    plt = _pyplot()
    summary_rows = [_fig4_row(method, results) for method, results in runs.items()]
    curves = {method: row.pop("_returns") for method, row in zip(runs, summary_rows, strict=True)}
    _add_mann_whitney(summary_rows, list(runs))
    for row in summary_rows:  # the per-run arrays served the Mann–Whitney tests only
        row.pop("_censored")
        row.pop("_eval_auc")
    _write_csv(out / "fig4_summary.csv", summary_rows)
    _write_csv(out / "fig4_curves.csv", _fig4_curve_rows(curves))
    _plot_fig4(plt, runs, curves, out / "fig4.png")
    text = _fig4_table(summary_rows)
    atomic_write_text(out / "fig4.md",
        "# Fig. 4 — learning speed\n\n![Fig. 4](fig4.png)\n\n" + text
        + f"\n90 % by deterministic evaluation (every {eval_every} episodes, 10 fixed starts from the training range); "
        "rolling: 10-episode window of training success (for MGE it includes the I = 10 MPC episodes). "
        "p: one-sided Mann–Whitney U over runs — MGE needs fewer episodes; MGE has the higher mean evaluation "
        "success.\n"
    )
    return {"rows": summary_rows, "markdown": text}


def _fig4_row(method: str, results: list[dict]) -> dict:
    """One method's row of fig4_summary.csv, plus the per-run arrays the curves and the Mann–Whitney
    tests need (``_returns``, ``_censored``, ``_eval_auc``; ``fig4`` removes them before writing)."""
    returns = np.array([r["returns"] for r in results], dtype=float)  # (runs, episodes)
    to90_eval = [r["episodes_to_90_eval"] for r in results]
    to90_roll = [r["episodes_to_90_rolling"] for r in results]  # computed by the training loop
    reached = [e for e in to90_eval if e is not None]
    n_eps = returns.shape[1]
    # unreached runs count as "more than the budget" for the median and the test
    censored = np.array([e if e is not None else n_eps + 1 for e in to90_eval], dtype=float)
    # a run without evaluations has no eval success: NaN, so the mean over runs is NaN too ("–")
    eval_auc = [np.mean(r["eval_success"]) if r["eval_success"] else np.nan for r in results]
    return {
        "method": _label(method),
        "runs": len(results),
        "reached_90_eval": len(reached),
        "episodes_to_90_eval_median": float(np.median(censored)),
        "episodes_to_90_eval_q25": float(np.percentile(censored, 25)),
        "episodes_to_90_eval_q75": float(np.percentile(censored, 75)),
        "reached_90_rolling": sum(e is not None for e in to90_roll),
        "auc_mean_return": float(returns.mean()),
        "final_eval_success_mean": float(np.mean([r["eval_success"][-1] if r["eval_success"] else np.nan
                                                  for r in results])),
        "eval_success_auc": float(np.mean(eval_auc)),
        "_eval_auc": np.array(eval_auc),
        "training_successes_mean": float(np.mean([sum(r["successes"]) for r in results])),
        # the paper's LPPR claims: how often training overloads, and how many episodes start recovered
        "overloads_per_1000_steps": float(1000 * sum(sum(r["overloads"]) for r in results)
                                          / max(1, sum(r["steps"] for r in results))),
        "recovered_start_share": (float(np.mean([s == "recovered" for r in results for s in r["starts"]]))
                                  if all("starts" in r for r in results) else np.nan),
        "steps_mean": float(np.mean([r["steps"] for r in results])),
        "wall_time_s_mean": float(np.mean([r["wall_time_s"] for r in results])),
        "_censored": censored,
        "_returns": returns,
    }


def _add_mann_whitney(summary_rows: list[dict], methods: list[str]) -> None:
    """The two one-sided tests of every method against MGE (None where there is no MGE, for MGE
    itself, or where the test is undefined: all values equal, or a run without evaluations)."""
    from scipy.stats import mannwhitneyu

    reference = "mge" if "mge" in methods else None
    for row, method in zip(summary_rows, methods, strict=True):
        row["mann_whitney_p_vs_mge"] = None
        row["mann_whitney_p_eval_auc"] = None
        if reference and method != reference:
            mge_row = summary_rows[methods.index(reference)]
            if np.ptp(np.concatenate([row["_censored"], mge_row["_censored"]])) > 0:
                row["mann_whitney_p_vs_mge"] = float(
                    mannwhitneyu(mge_row["_censored"], row["_censored"], alternative="less").pvalue)
            a, b = mge_row["_eval_auc"], row["_eval_auc"]
            if np.all(np.isfinite(a)) and np.all(np.isfinite(b)) and np.ptp(np.concatenate([a, b])) > 0:
                row["mann_whitney_p_eval_auc"] = float(mannwhitneyu(a, b, alternative="greater").pvalue)


def _fig4_curve_rows(curves: dict[str, np.ndarray]) -> list[dict]:
    """fig4_curves.csv: mean and std of the training return over runs, per method and episode."""
    curve_rows = []
    for method, returns in curves.items():
        for e in range(returns.shape[1]):
            curve_rows.append({"method": _label(method), "episode": e + 1, "mean_return": returns[:, e].mean(),
                               "std_return": returns[:, e].std()})
    return curve_rows


def _plot_fig4(plt, runs: dict[str, list[dict]], curves: dict[str, np.ndarray], path: Path) -> None:
    """fig4.png: (a) mean ± std return, (b) its std, (c) the deterministic evaluations."""
    fig, (ax_mean, ax_std, ax_eval) = plt.subplots(1, 3, figsize=(17, 4.4))
    for method, returns in curves.items():
        episodes = np.arange(1, returns.shape[1] + 1)
        mean, std = returns.mean(axis=0), returns.std(axis=0)
        (line,) = ax_mean.plot(episodes, mean, label=_label(method), lw=1.6)
        ax_mean.fill_between(episodes, mean - std, mean + std, color=line.get_color(), alpha=0.15)
        ax_std.plot(episodes, std, label=_label(method), lw=1.6)
        _plot_eval_success(ax_eval, runs[method], _label(method), line.get_color())
    ax_eval.set_title("(c) deterministic success on 10 fixed starts, mean ± std")
    ax_eval.set_xlabel("episode")
    ax_eval.set_ylim(-0.02, 1.02)
    ax_eval.grid(alpha=0.3)
    runs_n = len(next(iter(runs.values())))
    ax_mean.set_title(f"(a) training return, mean ± std over {runs_n} runs")
    ax_std.set_title("(b) standard deviation of the return")
    for ax in (ax_mean, ax_std):
        ax.set_xlabel("episode")
        ax.grid(alpha=0.3)
    ax_mean.set_ylabel("return")
    ax_mean.legend(fontsize=8)
    fig.tight_layout()
    _save(fig, path)


def _plot_eval_success(ax, results: list[dict], label: str, color) -> None:
    """One method's evaluation curve, in its return curve's colour; drawn only when every run that
    evaluated did so at the same episodes (else the mean over runs is not defined per episode)."""
    evals = [r for r in results if r["eval_success"]]
    if evals and all(r["eval_episodes"] == evals[0]["eval_episodes"] for r in evals):
        success = np.array([r["eval_success"] for r in evals], dtype=float)
        m, sd = success.mean(axis=0), success.std(axis=0)
        ax.plot(evals[0]["eval_episodes"], m, color=color, lw=1.6, label=label)
        ax.fill_between(evals[0]["eval_episodes"], np.clip(m - sd, 0, 1), np.clip(m + sd, 0, 1),
                        color=color, alpha=0.12)


def _fig4_table(summary_rows: list[dict]) -> str:
    """The Markdown table of fig4.md (also returned by ``fig4``)."""
    lines = [
        "| method | runs | reached 90 % (eval) | episodes to 90 % (median [IQR]; unreached = budget + 1) "
        "| reached 90 % (rolling) | mean return (AUC / episode) | mean eval success (AUC) | final eval success "
        "| p (MGE faster) | p (MGE higher eval AUC) |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in summary_rows:
        lines.append(
            f"| {r['method']} | {r['runs']} | {r['reached_90_eval']} | {r['episodes_to_90_eval_median']:.0f} "
            f"[{r['episodes_to_90_eval_q25']:.0f}, {r['episodes_to_90_eval_q75']:.0f}] | {r['reached_90_rolling']} "
            f"| {r['auc_mean_return']:.2f} | {fmt(r['eval_success_auc'], 2)} | {fmt(r['final_eval_success_mean'], 2)} "
            f"| {fmt(r['mann_whitney_p_vs_mge'], 3)} | {fmt(r['mann_whitney_p_eval_auc'], 4)} |"
        )
    return "\n".join(lines) + "\n"


# --- Table II ---------------------------------------------------------------------------------
def table2(runs: dict[str, list[dict]], out: Path, baselines: dict[str, list[dict]] | None = None,
           paper: bool = True) -> dict:
    """Success rate per method and |e_w|, ours beside the paper's (``paper``: its Table II is planar,
    so not beside a 3D task's); a heat map."""
    plt = _pyplot()
    rows = []
    for method, results in runs.items():
        trials = [t for r in results for t in r["table2"]]
        rows.append({"method": _label(method), "kind": "learned", **_rates(trials)})
    for name, trials in (baselines or {}).items():
        rows.append({"method": name, "kind": "non-learned", **_rates(trials)})
    for name, values in (PAPER_TABLE2 if paper else {}).items():
        rows.append({"method": f"{name} (paper)", "kind": "paper",
                     **{f"{a}°": v for a, v in zip(ANGLES_DEG, values, strict=True)}})
    _write_csv(out / "table2.csv", rows)
    header = "| method | " + " | ".join(f"{a}°" for a in ANGLES_DEG) + " |"
    lines = [header, "|---|" + "---|" * len(ANGLES_DEG)]
    for r in rows:
        cells = " | ".join(fmt(r.get(f"{a}°"), 1) for a in ANGLES_DEG)
        lines.append(f"| {r['method']} | {cells} |")
    text = "\n".join(lines) + "\n"
    matrix = np.array([[np.nan if r.get(f"{a}°") is None else r[f"{a}°"] for a in ANGLES_DEG] for r in rows])
    fig, ax = plt.subplots(figsize=(8, 0.45 * len(rows) + 1.2))
    im = ax.imshow(matrix, cmap="viridis", vmin=0, vmax=1, aspect="auto")
    ax.set_xticks(range(len(ANGLES_DEG)), [f"{a}°" for a in ANGLES_DEG])
    ax.set_yticks(range(len(rows)), [r["method"] for r in rows], fontsize=8)
    for i in range(matrix.shape[0]):
        for j in range(matrix.shape[1]):
            if not np.isnan(matrix[i, j]):
                ax.text(j, i, f"{matrix[i, j]:.1f}", ha="center", va="center", fontsize=7,
                        color="white" if matrix[i, j] < 0.6 else "black")
    ax.set_xlabel("initial angle error e_w")
    ax.set_title("Table II — success rate")
    fig.colorbar(im, ax=ax, fraction=0.03)
    fig.tight_layout()
    _save(fig, out / "table2.png")
    signs = _sign_table(runs, baselines or {})
    atomic_write_text(out / "table2.md", "# Table II — success rate against the initial angle error\n\n"
                                   "![Table II](table2.png)\n\n" + text + "\n" + signs)
    return {"rows": rows, "markdown": text + "\n" + signs}


def _sign_table(runs: dict[str, list[dict]], baselines: dict[str, list[dict]]) -> str:
    """Success at +θ and at −θ separately (each trial is half of a mirror pair), per method."""
    lines = ["**By sign of the tilt** (+θ / −θ; 0° has both halves of its pairs in each cell)\n",
             "| method | " + " | ".join(f"{a}°" for a in ANGLES_DEG) + " |", "|---|" + "---|" * len(ANGLES_DEG)]
    sources = [(_label(m), [t for r in results for t in r["table2"]]) for m, results in runs.items()]
    for name, trials in sources + list(baselines.items()):
        plus = _rates([t for t in trials if t["angle_deg"] > 0 or (t["angle_deg"] == 0 and t["offset_mm"] >= 0)])
        minus = _rates([t for t in trials if t["angle_deg"] < 0 or (t["angle_deg"] == 0 and t["offset_mm"] < 0)])
        cells = " | ".join(f"{fmt(plus.get(f'{a}°'), 1)} / {fmt(minus.get(f'{a}°'), 1)}" for a in ANGLES_DEG)
        lines.append(f"| {name} | {cells} |")
    return "\n".join(lines) + "\n"


def _rates(trials: list[dict]) -> dict:
    by_angle: dict[int, list[bool]] = {}
    for t in trials:
        by_angle.setdefault(int(round(abs(t["angle_deg"]))), []).append(bool(t["success"]))
    return {f"{a}°": (float(np.mean(by_angle[a])) if a in by_angle else None) for a in ANGLES_DEG}


# --- Fig. 5 -----------------------------------------------------------------------------------
def fig5(runs: dict[str, list[dict]], out: Path, force_limit: np.ndarray, method: str = "mge") -> dict:
    """Every LPPR event of the ``method`` runs: counts, one-step recovery share, 3D plot against the box."""
    plt = _pyplot()
    results = runs.get(method, [])
    events = [e for r in results for e in r["lppr_events"]]
    lim = np.asarray(force_limit, dtype=float)
    counts = _overload_counts(events, lim)
    summary = _fig5_summary(method, results, events, lim, counts)
    _write_csv(out / "fig5_summary.csv", [summary])
    _write_csv(out / "fig5_events.csv", [_fig5_event_row(e) for e in events])
    _plot_fig5(plt, events, lim, out / "fig5.png")
    text = _fig5_table(summary, counts)
    atomic_write_text(out / "fig5.md", f"# Fig. 5 — LPPR events of the {_label(method)} runs\n\n![Fig. 5](fig5.png)\n\n"
                                 + text)
    return {"summary": summary, "markdown": text}


def _overload_counts(events: list[dict], lim: np.ndarray) -> dict[str, int]:
    """How often each DOF and direction ("x+", "w−", ...) was over its limit before an LPPR event;
    an event with several DOFs over counts for each."""
    counts = {}
    for e in events:
        before = np.asarray(e["before"]) / lim
        for i, dof in enumerate(_dof_names(len(lim))):
            if abs(before[i]) > 1:
                key = f"{dof}{'+' if before[i] > 0 else '−'}"
                counts[key] = counts.get(key, 0) + 1
    return counts


def _fig5_summary(method: str, results: list[dict], events: list[dict], lim: np.ndarray,
                  counts: dict[str, int]) -> dict:
    """The one row of fig5_summary.csv: overload rate and the share of events LPPR resolved."""
    steps = sum(r["steps"] for r in results)
    overload_steps = sum(int(np.sum(r["overloads"])) for r in results)
    # each share counts only the events it is defined for: ``next`` is None when a fresh start or the
    # episode's end came before the next step (env.LPPREventLog)
    inside_one = [bool(e["inside_after_one"]) for e in events if e["inside_after_one"] is not None]
    with_next = [e for e in events if e["next"] is not None]
    inside_next = [bool(np.all(np.abs(np.asarray(e["next"])) <= lim)) for e in with_next]
    return {
        "method": _label(method),
        "runs": len(results),
        "episodes": sum(len(r["returns"]) for r in results),
        "steps": steps,
        "overload_steps": overload_steps,
        "per_1000_steps": 1000.0 * overload_steps / steps if steps else float("nan"),
        "lppr_events": len(events),
        "recovered_in_one_step": float(np.mean(inside_one)) if inside_one else float("nan"),
        "inside_at_next_step": float(np.mean(inside_next)) if inside_next else float("nan"),
        "events_with_next_step": len(with_next),
        **{f"overloads_{k}": v for k, v in sorted(counts.items())},
    }


def _dof_names(n: int) -> tuple[str, ...]:
    """The DOFs of an n-vector wrench: planar (x, y, w) or spatial (x, y, z, rx, ry, rz)."""
    return ("x", "y", "w") if n == 3 else ("x", "y", "z", "rx", "ry", "rz")


def _fig5_event_row(e: dict) -> dict:
    """One LPPR event as a row of fig5_events.csv (the next-step wrench empty when there was none)."""
    if len(e["before"]) != 3:  # spatial: one column per DOF
        names = _dof_names(len(e["before"]))
        row = {}
        for key in ("before", "after", "next"):
            row |= {f"{key}_{name}": None if e[key] is None else e[key][i] for i, name in enumerate(names)}
        return row | {"rounds": e["rounds"]}
    return {"before_fx": e["before"][0], "before_fy": e["before"][1], "before_mw": e["before"][2],
            "after_fx": e["after"][0], "after_fy": e["after"][1], "after_mw": e["after"][2],
            "next_fx": None if e["next"] is None else e["next"][0],
            "next_fy": None if e["next"] is None else e["next"][1],
            "next_mw": None if e["next"] is None else e["next"][2], "rounds": e["rounds"]}


def _plot_fig5(plt, events: list[dict], lim: np.ndarray, path: Path) -> None:
    """fig5.png: every event as an arrow in wrench space, (a) overload → after LPPR, (b) → next step (the
    spatial task: in the space of its three forces)."""
    spatial = len(lim) != 3
    if spatial:
        lim = lim[:3]
        events = [{k: (v[:3] if isinstance(v, list) and k in ("before", "after", "next") else v)
                   for k, v in e.items()} for e in events]
    fig = plt.figure(figsize=(12, 5.5))
    for k, (title, start_key, end_key) in enumerate([("(a) LPPR: overload → recovered", "before", "after"),
                                                      ("(b) the next step", "after", "next")]):
        ax = fig.add_subplot(1, 2, k + 1, projection="3d")
        _draw_box(ax, lim)
        for e in events:
            if e[end_key] is None:
                continue
            p, q = np.asarray(e[start_key]), np.asarray(e[end_key])
            ax.quiver(*p, *(q - p), color="tab:blue", lw=0.8, arrow_length_ratio=0.15)
        ax.set_xlabel("f_x [N]")
        ax.set_ylabel("f_y [N]")
        ax.set_zlabel("f_z [N]" if spatial else "m_w [N·m]")
        ax.set_title(title)
    fig.tight_layout()
    _save(fig, path)


def _fig5_table(summary: dict, counts: dict[str, int]) -> str:
    """The Markdown table of fig5.md (also returned by ``fig5``): ours beside the paper's."""
    paper = PAPER_LPPR
    return (
        "| | ours | paper |\n|---|---|---|\n"
        f"| overloads | {summary['overload_steps']} in {summary['episodes']} episodes "
        f"({summary['per_1000_steps']:.1f} per 1000 steps) | {paper['overloads']} in {paper['episodes']} episodes |\n"
        f"| of them recovered by LPPR (the rest: a fresh start — the run's end, or "
        f"{MAX_RECOVERIES} recoveries in a row) | {summary['lppr_events']} | all |\n"
        f"| brought inside the limits in one step | {fmt(summary['recovered_in_one_step'], 3)} | all |\n"
        f"| stayed inside at the next step | {fmt(summary['inside_at_next_step'], 3)} "
        f"(of {summary['events_with_next_step']} with a next step) | all |\n"
        f"| overloads per DOF and direction | {', '.join(f'{k}: {v}' for k, v in sorted(counts.items())) or '–'} "
        "| all but +y |\n"
    )


def _draw_box(ax, lim: np.ndarray) -> None:
    """The legal wrench box [−f^Lmt, f^Lmt] as a wireframe (the paper's yellow cube)."""
    corners = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]) * lim
    for i in range(8):
        for j in range(i + 1, 8):
            if np.sum(corners[i] != corners[j]) == 1:
                ax.plot(*zip(corners[i], corners[j], strict=True), color="goldenrod", lw=1)
