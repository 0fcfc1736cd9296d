"""Sweep runner: one job per (method, seed); local process pool by default, Ray for clusters.

A job names an importable function ``"package.module:function"`` that takes
``(params: dict, out_dir: Path)`` and returns a JSON-serializable dict. Finished jobs are cached
on disk (``<root>/<key>/result.json``, written atomically with the job's parameters), so an
interrupted sweep resumes where it stopped and a finished one is not recomputed (a training run
only while it was trained with today's recipe: ``learning.training_job.is_current``). A job that
raises is recorded as failed (with its traceback) and retried on the next run; the other jobs
go on.
"""

from __future__ import annotations

import importlib
import json
import os
import traceback
from collections.abc import Iterable
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, field
from multiprocessing import get_context
from pathlib import Path

from vcskill.files import atomic_write_text


@dataclass(frozen=True)
class Job:
    key: str
    """Unique, filesystem-safe name, e.g. ``"mge/seed-3"``."""
    fn: str
    """``"module:function"`` to call as ``function(params, out_dir)``."""
    params: dict = field(default_factory=dict)
    cost: float = 1.0
    """Expected run time (any unit): jobs start longest first, so a sweep does not end on a long tail."""


def default_workers() -> int:
    return max(1, os.cpu_count() or 1)


def _atomic_write_json(path: Path, payload: dict) -> None:
    atomic_write_text(path, json.dumps(payload, indent=1, sort_keys=True, default=float))


def _resolve(fn: str):
    module_name, _, attr = fn.partition(":")
    if not attr:
        raise ValueError(f"job function must be 'module:function', got {fn!r}")
    return getattr(importlib.import_module(module_name), attr)


def execute_job(job: Job, root: str) -> dict:
    """Run one job in this process and cache its outcome. Used by every backend."""
    out_dir = Path(root) / job.key
    out_dir.mkdir(parents=True, exist_ok=True)
    try:
        result = _resolve(job.fn)(dict(job.params), out_dir)
        record = {"key": job.key, "params": job.params, "status": "done", "result": result}
        _atomic_write_json(out_dir / "result.json", record)
    except Exception:  # a failed job must not take the sweep down
        record = {"key": job.key, "params": job.params, "status": "failed", "error": traceback.format_exc()}
        _atomic_write_json(out_dir / "failed.json", record)
    return record


def cached(job: Job, root: Path) -> dict | None:
    """The cached record of a finished job with the same parameters, or None; a job function with an
    ``is_current(params, out_dir)`` attribute also decides whether its cached outcome still holds."""
    path = root / job.key / "result.json"
    if not path.exists():
        return None
    try:
        record = json.loads(path.read_text())
    except json.JSONDecodeError:
        return None
    same = json.dumps(record.get("params"), sort_keys=True) == json.dumps(job.params, sort_keys=True, default=float)
    if not (same and record.get("status") == "done"):
        return None
    is_current = getattr(_resolve(job.fn), "is_current", None)
    return record if is_current is None or is_current(dict(job.params), path.parent) else None


def run_sweep(
    jobs: Iterable[Job], root: Path, *, workers: int | None = None, ray_address: str | None = None,
    show_progress: bool = True, description: str = "jobs",
) -> dict[str, dict]:
    """Run every job not yet cached under ``root``; return ``{key: record}`` for all jobs."""
    from tqdm import tqdm

    jobs = list(jobs)
    keys = [j.key for j in jobs]
    if len(set(keys)) != len(keys):
        raise ValueError("job keys must be unique")
    root = Path(root)
    root.mkdir(parents=True, exist_ok=True)
    records = {job.key: rec for job in jobs if (rec := cached(job, root)) is not None}
    todo = sorted((job for job in jobs if job.key not in records), key=lambda job: -job.cost)  # LPT order
    workers = workers or default_workers()
    if workers < 1:
        raise ValueError(f"workers must be at least 1, got {workers}")
    with tqdm(total=len(jobs), initial=len(records), desc=description, disable=not show_progress,
              unit="job") as bar:
        if ray_address is not None:
            results = _run_ray(todo, root, ray_address, bar)
        elif workers == 1 or len(todo) <= 1:
            results = []
            for job in todo:
                results.append(execute_job(job, str(root)))
                bar.update(1)
        else:
            results = _run_pool(todo, root, workers, bar)
    for record in results:
        records[record["key"]] = record
    return {key: records[key] for key in keys}


def _run_pool(jobs: list[Job], root: Path, workers: int, bar) -> list[dict]:
    # spawn, not fork: a forked PyTorch/OpenMP runtime can deadlock
    results = []
    with ProcessPoolExecutor(max_workers=workers, mp_context=get_context("spawn")) as pool:
        futures = [pool.submit(execute_job, job, str(root)) for job in jobs]
        for future in as_completed(futures):
            results.append(future.result())
            bar.update(1)
    return results


def _run_ray(jobs: list[Job], root: Path, address: str, bar) -> list[dict]:
    try:
        import ray
    except ImportError:
        raise ValueError("--ray needs the optional extra: pip install 'vcskill[ray]'") from None
    if not ray.is_initialized():
        if address == "local":
            ray.init(num_cpus=default_workers(), include_dashboard=False, log_to_driver=False)
        else:
            ray.init(address=address, include_dashboard=False, log_to_driver=False)
    remote = ray.remote(num_cpus=1)(execute_job)
    pending = {remote.remote(job, str(root)): job for job in jobs}
    results = []
    while pending:
        done, _ = ray.wait(list(pending), num_returns=1)
        for ref in done:
            results.append(ray.get(ref))
            pending.pop(ref)
            bar.update(1)
    return results


class _RandomController:
    def __init__(self, rng):
        self.rng = rng

    def reset(self) -> None:
        pass

    def act(self, obs, info):
        return self.rng.uniform(-1, 1, 6)


def rollout_job(params: dict, out_dir: Path) -> dict:
    """A small deterministic job on the real simulator (seeded random actions), for checking backends:
    every backend must return the same numbers for the same params."""
    import numpy as np

    from vcskill.env import PegInHoleEnv
    from vcskill.rollout import rollout

    env = PegInHoleEnv()
    controller = _RandomController(np.random.default_rng(params["seed"]))
    steps, done, total = int(params.get("steps", 20)), 0, 0.0
    last = {}
    while done < steps:
        outcome = rollout(env, controller, seed=params["seed"] if done == 0 else None, max_steps=steps - done,
                          on_step=lambda step: last.update(obs=step.next_obs))
        done += outcome.steps
        total += outcome.episode_return
    return {"return": total, "final_obs": [float(x) for x in last["obs"]], "pid": os.getpid()}
