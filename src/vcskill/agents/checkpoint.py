"""Checkpoints of a training run, written atomically at episode boundaries.

A checkpoint is a folder ``checkpoints/epNNNN/`` with

- ``model.zip``: the SB3 learner — networks, target networks, optimizer states, counters;
- ``replay_buffer.pkl``: the replay buffer R_DDPG with its synthetic part (ImR);
- ``state.pkl``: the loop — next episode, the env (MuJoCo state, its RNG, the pending LPPR
  recovery), the MGE/ImR model and its fitting buffer, the exploration RNGs, the global RNG
  states of numpy, ``random`` and torch, and the episode records so far.

It is written to a temporary folder and renamed into place, then ``checkpoints/LATEST`` (one
line, the folder name) is replaced atomically; older checkpoints are removed afterwards. A
crash at any point leaves the previous checkpoint readable.
"""

from __future__ import annotations

import os
import pickle
import random
import shutil
from pathlib import Path

import numpy as np
import torch as th

from vcskill.files import atomic_write_text

CHECKPOINTS = "checkpoints"
LATEST = "LATEST"
CONFIG_FILE = "config.toml"


def capture_rng() -> dict:
    """The global RNG states SB3 and torch draw from (numpy's replay sampling, torch's noise)."""
    return {"numpy": np.random.get_state(), "python": random.getstate(), "torch": th.get_rng_state()}


def restore_rng(state: dict) -> None:
    np.random.set_state(state["numpy"])
    random.setstate(state["python"])
    th.set_rng_state(state["torch"])


def save_checkpoint(run_dir: str | Path, episode: int, model, state: dict) -> Path:
    """Write the checkpoint after ``episode`` episodes; return its folder."""
    root = Path(run_dir) / CHECKPOINTS
    root.mkdir(parents=True, exist_ok=True)
    name = f"ep{episode:04d}"
    tmp = root / f".{name}.tmp-{os.getpid()}"
    if tmp.exists():
        shutil.rmtree(tmp)
    tmp.mkdir()
    model.save(tmp / "model.zip")
    model.save_replay_buffer(tmp / "replay_buffer.pkl")
    with open(tmp / "state.pkl", "wb") as handle:
        pickle.dump({**state, "rng": capture_rng()}, handle, protocol=pickle.HIGHEST_PROTOCOL)
        handle.flush()
        os.fsync(handle.fileno())
    final = root / name
    if final.exists():
        shutil.rmtree(final)
    os.replace(tmp, final)
    atomic_write_text(root / LATEST, name + "\n")
    for other in root.iterdir():
        if other.is_dir() and other.name != name and other.name.startswith("ep"):
            shutil.rmtree(other, ignore_errors=True)
    return final


def latest_checkpoint(run_dir: str | Path) -> Path | None:
    """The folder LATEST points to, or None if the run has no complete checkpoint."""
    root = Path(run_dir) / CHECKPOINTS
    try:
        name = (root / LATEST).read_text().strip()
    except (FileNotFoundError, NotADirectoryError):
        return None
    folder = root / name
    if not all((folder / f).is_file() for f in ("model.zip", "replay_buffer.pkl", "state.pkl")):
        return None
    return folder


def is_run_dir(path: str | Path) -> bool:
    """A folder written by ``train``: its config and a complete checkpoint."""
    path = Path(path)
    return (path / CONFIG_FILE).is_file() and latest_checkpoint(path) is not None


def load_state(folder: str | Path) -> dict:
    """The loop state of a checkpoint folder (RNG states under ``"rng"``, not yet restored)."""
    with open(Path(folder) / "state.pkl", "rb") as handle:
        return pickle.load(handle)
