"""Training checkpoints: everything an exact resume needs, written atomically.

A checkpoint (``torch.save`` of a dict) holds the config, the batch index and frame / update counters,
the actor, critic and optimiser states, the observation-normalisation statistics (with collector workers: each
worker's, ``obs_norm_workers``, and their merge, ``obs_norm``) and the torch, numpy and Python RNG states.  The
env's own state is *not* saved: checkpoints are taken at segment boundaries, where the trainer rebuilds (or, with
workers, re-seeds), and resets the envs anyway (trainers/ppo.py).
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
#: Entries every checkpoint holds (what resume and evaluation read).
REQUIRED_KEYS = ("cfg", "batch", "frames", "updates", "actor", "critic", "optim", "obs_norm", "rng")


class CheckpointError(ValueError):
    """A file that is not a readable checkpoint of this trainer; the message names the file and what is wrong."""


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
    remove_partial_writes(directory)
    for target in (path, directory / LAST):
        tmp = target.with_suffix(".tmp")
        torch.save(state, tmp)
        os.replace(tmp, target)  # a run killed while saving never leaves a truncated checkpoint
    for old in sorted(directory.glob("batch_*.pt"))[:-keep]:
        old.unlink()
    return path


def remove_partial_writes(directory: Path) -> list[Path]:
    """Delete the ``*.tmp`` files a run killed while saving left in ``directory``; returns them."""
    leftovers = sorted(Path(directory).glob("*.tmp")) if Path(directory).is_dir() else []
    for tmp in leftovers:
        tmp.unlink()
    return leftovers


def resumable_checkpoints(directory: Path) -> list[Path]:
    """The checkpoints of a run directory's ``checkpoints/``, newest first: ``last.pt``, then the numbered ones."""
    directory = Path(directory)
    numbered = sorted(directory.glob("batch_*.pt"), reverse=True)
    return [p for p in [directory / LAST, *numbered] if p.is_file()]


def checkpoint_location(path: str | os.PathLike) -> tuple[Path, Path]:
    """``(checkpoint file, run directory)`` of what a user names: a file, a run directory or its ``checkpoints/``.

    A file inside a ``checkpoints/`` directory belongs to the run above it; any other file is a run of its own whose
    directory is the file's (so ``ev/a/model.pt`` and ``ev/b/model.pt`` never share evaluation outputs)."""
    path = Path(path)
    if path.is_dir():
        if (path / "checkpoints" / LAST).is_file() or path.name != "checkpoints":
            return path / "checkpoints" / LAST, path
        return path / LAST, path.parent
    return path, path.parent.parent if path.parent.name == "checkpoints" else path.parent


def file_digest(path: str | os.PathLike) -> str:
    """SHA-256 of a file's bytes (hex): what an evaluation cache is keyed on."""
    import hashlib

    digest = hashlib.sha256()
    with open(path, "rb") as stream:
        for block in iter(lambda: stream.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def load_checkpoint(path: str | os.PathLike) -> dict[str, Any]:
    """A checkpoint file, or ``{run_dir}/checkpoints/last.pt`` / ``{dir}/last.pt`` for a directory."""
    path = Path(path)
    if path.is_dir():  # a run directory or its checkpoints/
        path = checkpoint_location(path)[0]
    if not path.is_file():
        raise FileNotFoundError(f"no checkpoint at {path}")
    if path.stat().st_size == 0:
        raise CheckpointError(f"{path}: the file is empty (a write that never finished?)")
    try:
        # our own files: they hold numpy RNG state and an OmegaConf-free config dict, not just tensors
        state = torch.load(path, map_location="cpu", weights_only=False)
    except Exception as err:  # noqa: BLE001 -- unpickling garbage raises anything from EOFError to OSError
        raise CheckpointError(f"{path}: not a readable torch checkpoint ({type(err).__name__}: {err})") from err
    if not isinstance(state, dict):
        raise CheckpointError(f"{path}: holds a {type(state).__name__}, not a checkpoint dict")
    if state.get("version") != CHECKPOINT_VERSION:
        raise CheckpointError(f"{path}: checkpoint version {state.get('version')!r}, expected {CHECKPOINT_VERSION}")
    missing = [key for key in REQUIRED_KEYS if key not in state]
    if missing:
        raise CheckpointError(f"{path}: lacks the entries {missing}")
    return state
