"""Training checkpoints: everything an exact resume needs, written atomically.

A checkpoint (``torch.save`` of a dict) holds the config, the batch index and frame / update counters,
the actor, critic and optimiser states, the observation-normalisation statistics and the torch, numpy
and Python RNG states.  The env's own state is *not* saved: checkpoints are taken at segment
boundaries, where the trainer rebuilds, re-seeds and resets the envs anyway (trainers/ppo.py).
"""

from __future__ import annotations

import os
import random
from pathlib import Path
from typing import Any

import numpy as np
import torch

CHECKPOINT_VERSION = 1
LAST = "last.pt"


def rng_state() -> dict[str, Any]:
    """The global torch / numpy / Python RNG states."""
    # the legacy global numpy RNG is saved because libraries may draw from it, not because we do
    return {"torch": torch.get_rng_state(), "numpy": np.random.get_state(), "python": random.getstate()}  # noqa: NPY002


def set_rng_state(state: dict[str, Any]) -> None:
    """Restore what :func:`rng_state` returned."""
    torch.set_rng_state(state["torch"])
    np.random.set_state(state["numpy"])  # noqa: NPY002 (see rng_state)
    random.setstate(state["python"])


def checkpoint_path(directory: Path, batch: int) -> Path:
    """``{directory}/batch_{batch:06d}.pt`` — the state after ``batch`` batches."""
    return Path(directory) / f"batch_{batch:06d}.pt"


def save_checkpoint(state: dict[str, Any], directory: Path, keep: int) -> Path:
    """Write ``state`` as ``batch_{state['batch']}.pt`` and ``last.pt`` (atomically); keep the newest ``keep`` numbered files."""
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    state = {"version": CHECKPOINT_VERSION, **state}
    path = checkpoint_path(directory, int(state["batch"]))
    for target in (path, directory / LAST):
        tmp = target.with_suffix(".tmp")
        torch.save(state, tmp)
        os.replace(tmp, target)  # a run killed while saving never leaves a truncated checkpoint
    for old in sorted(directory.glob("batch_*.pt"))[:-keep]:
        old.unlink()
    return path


def load_checkpoint(path: str | os.PathLike) -> dict[str, Any]:
    """A checkpoint file, or ``{run_dir}/checkpoints/last.pt`` / ``{dir}/last.pt`` for a directory."""
    path = Path(path)
    if path.is_dir():
        candidates = [path / "checkpoints" / LAST, path / LAST]
        path = next((p for p in candidates if p.is_file()), candidates[0])
    if not path.is_file():
        raise FileNotFoundError(f"no checkpoint at {path}")
    # our own files: they hold numpy RNG state and an OmegaConf-free config dict, not just tensors
    state = torch.load(path, map_location="cpu", weights_only=False)
    if state.get("version") != CHECKPOINT_VERSION:
        raise ValueError(f"{path}: checkpoint version {state.get('version')!r}, expected {CHECKPOINT_VERSION}")
    return state
