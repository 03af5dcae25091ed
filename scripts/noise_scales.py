"""The actor's exploration noise of trained runs: the state-independent scale of its TanhNormal per action dimension.

    python scripts/noise_scales.py results/b367_moving/door/rmp_vices/seed1 [more runs or checkpoint files ...]

For each run (its ``checkpoints/last.pt``, or a checkpoint file) prints the batch, the scale of every action dimension
(``exp`` of ``AddStateIndependentNormalScale``'s parameter, clamped from below by the run's ``model.scale_lb`` as the
actor samples it) and the dimensions the floor holds.  The VICES action's dimensions are
``Δx Δy Δz Δrx Δry Δrz kx ky kz krx kry krz`` (position and rotation steps, then the stiffness gains).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from trainers.checkpoint import load_checkpoint

SCALE_KEY = "state_independent_scale"
VICES_DIMENSIONS = ("dx", "dy", "dz", "drx", "dry", "drz", "kx", "ky", "kz", "krx", "kry", "krz")


def noise_scales(path: str | Path) -> dict:
    """``{"run", "batch", "scale_lb", "scales": {dimension: scale}, "at_floor": [dimension, ...]}`` of one checkpoint."""
    state = load_checkpoint(path)
    keys = [key for key in state["actor"] if key.endswith(SCALE_KEY)]
    if len(keys) != 1:
        raise ValueError(f"{path}: the actor has {len(keys)} entries named {SCALE_KEY!r}, expected 1 (an MLP actor)")
    raw = state["actor"][keys[0]].double().exp()
    floor = float(state["cfg"]["model"]["scale_lb"])
    scales = raw.clamp_min(floor)
    names = VICES_DIMENSIONS if len(scales) == len(VICES_DIMENSIONS) else tuple(str(i) for i in range(len(scales)))
    return {
        "run": str(path),
        "batch": int(state["batch"]),
        "scale_lb": floor,
        "scales": {name: round(float(value), 4) for name, value in zip(names, scales)},
        "at_floor": [name for name, value in zip(names, raw) if float(value) <= floor],
    }


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", nargs="+", help="run directories or checkpoint files")
    args = parser.parse_args(argv)
    for run in args.runs:
        print(json.dumps(noise_scales(run)))


if __name__ == "__main__":
    main()
