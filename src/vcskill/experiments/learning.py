"""One learning run of the Fig. 4 / Table II / Fig. 5 sweep: train, then test robustness, then
collect the LPPR events. A sweep job (see ``sweep.py``): ``training_job(params, out_dir)``.

A job killed mid-run continues from the run's latest checkpoint when the sweep is started again
(the agents' resume reproduces the uninterrupted run exactly).
"""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np

from vcskill.agents.config import PRESETS
from vcskill.experiments.robustness import ANGLES_DEG, TABLE2_SEED_OFFSET, table2_trials
from vcskill.rollout import PolicyController

#: Methods of the sweep and how the paper names them.
METHOD_LABELS = {
    "ddpg": "DDPG",
    "imr": "DDPG-ImR",
    "mge": "DDPG-MGE",
    "td3": "TD3",
    "sac": "SAC",
    "mge-td3": "TD3-MGE",
    "mge-sac": "SAC-MGE",
    "imr-td3": "TD3-ImR",
    "imr-sac": "SAC-ImR",
    "mge-no-eta": "DDPG-MGE − η online",
    "mge-paper": "DDPG-MGE, paper preset (literal Algorithm 1)",
    "mge-paper-learner": "DDPG-MGE, the paper's learner with our planner",
    "ddpg-paper": "DDPG, paper preset",
    "imr-paper": "DDPG-ImR, paper preset",
    "td3-paper": "TD3, paper preset",
    "sac-paper": "SAC, paper preset",
    "mge-no-bc": "DDPG-MGE − cloning",
    "mge-no-si": "DDPG-MGE − self-imitation",
    "mge-no-sym": "DDPG-MGE − symmetric actor",
    "mge-noise-0.2": "DDPG-MGE, actor σ 0.2",
    "mge-no-freeze": "DDPG-MGE − actor freeze",
    "mge-full": "DDPG-MGE, full-range preset (±9°, tilt input, upright guide)",
    "mge-robust": "DDPG-MGE, robust preset (the cell inputs and guides on per-episode cells)",
    "mge-cell": "DDPG-MGE, cell preset (tilt and position input, upright and search guides)",
    "ddpg-cell": "DDPG, cell preset (its inputs, tare and plateau freeze; no self-imitation)",
    "td3-cell": "TD3, cell preset (its inputs, tare and plateau freeze; no self-imitation)",
    "mge-9": "DDPG-MGE trained on ±9°",
    "mge-axis": "DDPG-MGE, reference starts on the axis",
    "mge-guide-prior": "DDPG-MGE, guide on the prior (13) alone",
    "mge-guide-fit": "DDPG-MGE, guide on the linear fit (12) alone",
    "mge-guide-niw": "DDPG-MGE, guide on the NIW average",
    "mge-guide-average": "DDPG-MGE, guide on the 50/50 average",
    "mge-no-lppr": "DDPG-MGE − LPPR (an overload restarts fresh)",
}
#: Sweep names that are a method plus TrainConfig changes (nested as in TOML) over the default
#: recipe; presets come from ``vcskill.agents.config.PRESETS``, the one place they are defined.
VARIANTS = {"mge-no-eta": ("mge", {"guide": {"eta": "constant"}}),
            **{f"{m}-paper": (m, PRESETS["paper"]) for m in ("mge", "ddpg", "imr", "td3", "sac")},
            "mge-paper-learner": ("mge", PRESETS["paper-learner"]),
            # the default recipe with one of its departures from the paper turned off (docs/results.md)
            "mge-no-bc": ("mge", {"cloning": {"weight": 0.0}}),
            "mge-no-si": ("mge", {"cloning": {"self_imitation": False}}),
            "mge-no-sym": ("mge", {"learner": {"symmetric_actor": False}}),
            "mge-noise-0.2": ("mge", {"learner": {"actor_noise_scale": 1.0}}),
            "mge-no-freeze": ("mge", {"run": {"freeze_actor": False}}),
            # past the training range (issue 12; docs/results.md)
            "mge-full": ("mge", PRESETS["full-range"]), "mge-9": ("mge", {"task": {"train_angle_range_deg": 9.0}}),
            "mge-robust": ("mge", PRESETS["robust"]),
            # learning on the user's cell; DDPG and TD3 under the same preset: its inputs, tare and freeze
            # act, its guides do not (they have none), and like MGE they clone no own successes
            **{f"{m}-cell": (m, PRESETS["cell"]) for m in ("mge", "ddpg", "td3")},
            "mge-axis": ("mge", {"task": {"start_reference": "axis"}}),
            # the paper's two claims as learning ablations (issue 23; docs/results.md "The paper's
            # claims, as learning results"): they stay even where measured worse, as they measure a claim
            **{f"mge-guide-{m}": ("mge", {"guide": {"model": m}}) for m in ("prior", "fit", "niw", "average")},
            "mge-no-lppr": ("mge", {"on_overload": "restart"})}


def job_config(params: dict):
    """The TrainConfig of a sweep job: its variant over the default recipe, its overrides, no TensorBoard;
    with ``params["cell"]`` (changes to the nominal cell, ``experiments.cells``) the task is exactly that
    cell — a preset's own ranges and per-episode draws replaced, its observation and recipe kept."""
    from vcskill.agents.config import TrainConfig, merge_changes

    method, variant = VARIANTS.get(params["method"], (params["method"], {}))
    run = {"tensorboard": False, "eval_every": params.get("eval_every", 5)}
    if not run["eval_every"]:  # no evaluations: nothing for the freeze and the best policy to act on
        run.update(freeze_actor=False, keep_best_policy=False, plateau_patience=0)
    changes = merge_changes(merge_changes(variant, params.get("overrides", {})),
                            {"method": method, "seed": params["seed"], "episodes": params["episodes"], "run": run})
    config = TrainConfig.from_preset("default", changes)
    if params.get("cell") is not None:
        from vcskill.experiments.cells import cell_task

        config = config.replace(task=cell_task(config.task, params["cell"]))
    return config


def _trainer(params: dict, run_dir: Path):
    from vcskill.agents import checkpoint as ckpt
    from vcskill.agents.training import Trainer, read_run_config
    from vcskill.files import atomic_write_text

    config = job_config(params)
    if run_dir.exists():
        saved, done = None, None
        latest = ckpt.latest_checkpoint(run_dir)
        if latest is not None:
            try:
                saved, done = read_run_config(run_dir), ckpt.load_state(latest)["next_episode"]
            except (FileNotFoundError, ValueError, KeyError):
                saved = None
        if saved is not None and saved.replace(episodes=config.episodes) == config and done <= config.episodes:
            # the same run, interrupted (or extended to more episodes): continue it exactly
            trainer = Trainer.from_checkpoint(config, run_dir)
            atomic_write_text(run_dir / ckpt.CONFIG_FILE, config.to_toml())
            return trainer
        shutil.rmtree(run_dir)  # a different run's leftovers, or nothing to resume from
    run_dir.mkdir(parents=True)
    trainer = Trainer.fresh(config, run_dir)
    atomic_write_text(run_dir / ckpt.CONFIG_FILE, config.to_toml())
    return trainer


def training_job(params: dict, out_dir: Path) -> dict:
    """Train one (method, seed); test it at e_w = 0…9°; return the curves, Table II trials and LPPR events.

    params: method, seed, episodes, eval_every (default 5), angles (Table II |e_w|, default 0…9°),
    overrides (TrainConfig fields, optional).
    """
    import torch

    torch.set_num_threads(1)
    trainer = _trainer(params, Path(out_dir) / "run")
    result = trainer.run(plot=True)
    events = [
        {key: event[key] for key in ("before", "after", "next", "rounds", "inside_after_one", "epsilon")}
        for event in trainer.env.events
    ]
    # Table II: one deterministic mirror pair (+θ, o), (−θ, −o) per angle (docs/task.md)
    angles = params.get("angles", ANGLES_DEG)
    table2 = table2_trials(trainer.env, PolicyController(trainer.deterministic_policy), angles, 1,
                           TABLE2_SEED_OFFSET + int(params["seed"]))
    records = result.records
    return {
        "method": params["method"],
        "seed": params["seed"],
        "returns": [r.episode_return for r in records],
        "lengths": [r.length for r in records],
        "successes": [bool(r.success) for r in records],
        "overloads": [r.overloads for r in records],
        "starts": [r.start for r in records],
        "eval_episodes": [r.episode for r in records if r.eval_success is not None],
        "eval_success": [r.eval_success for r in records if r.eval_success is not None],
        "episodes_to_90_rolling": result.episodes_to_90_rolling,
        "episodes_to_90_eval": result.episodes_to_90_eval,
        "wall_time_s": result.wall_time_s,
        "steps": int(np.sum([r.length for r in records])),
        "table2": table2,
        "lppr_events": events,
        "lppr_count": int(np.sum([r.lppr_events for r in records])),
    }


def _trained_with_todays_recipe(params: dict, out_dir: Path) -> bool:
    """The sweep's cache check for :func:`training_job`: the cached run was trained with the recipe
    :func:`job_config` gives for ``params`` now, so a changed default (or preset) trains it again. A
    field added since a run was saved reads as its default, which was the behaviour before it existed
    — except where a default changed later (``config.upgrade_saved``: the plateau freeze)."""
    from vcskill.agents.training import read_run_config

    try:
        saved = read_run_config(Path(out_dir) / "run")
    except (OSError, ValueError, KeyError):
        return False
    return _as_it_acts(saved) == _as_it_acts(job_config(params))


def _as_it_acts(config):
    """``config`` with a plateau freeze that cannot act (no actor freeze or no best policy) off."""
    run = config.run
    if run.plateau_patience and not (run.freeze_actor and run.keep_best_policy):
        return config.updated({"run": {"plateau_patience": 0}})
    return config


training_job.is_current = _trained_with_todays_recipe
