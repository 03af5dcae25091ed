"""TorchRL loggers of a run and reading their CSV scalars back (training curves).

The CSV logger (``torchrl.record.loggers.CSVLogger``) writes ``{run_dir}/logs/scalars/{name}.csv`` with
rows ``step,value`` (step = agent frames collected so far), appending.  On resume the rows that a
killed run logged after its last checkpoint are dropped (:func:`truncate_csv_logs`) so that the
resumed run's rows replace them and every step appears once.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from torchrl.record.loggers import CSVLogger, Logger

LOG_NAME = "logs"


def make_logger(backend: str | None, run_dir: Path) -> Logger | None:
    """A TorchRL logger writing under ``{run_dir}/logs``: ``csv`` (default), ``tensorboard`` or ``none``."""
    if backend in (None, "none"):
        return None
    if backend == "csv":
        return CSVLogger(exp_name=LOG_NAME, log_dir=str(run_dir))
    if backend == "tensorboard":
        from torchrl.record.loggers import TensorboardLogger

        return TensorboardLogger(exp_name=LOG_NAME, log_dir=str(run_dir))
    raise ValueError(f"'logger.backend' must be csv, tensorboard or none, got {backend!r}")


def scalars_dir(run_dir: Path) -> Path:
    return Path(run_dir) / LOG_NAME / "scalars"


def truncate_csv_logs(run_dir: Path, max_step: int) -> None:
    """Drop the CSV rows with ``step > max_step`` (logged after the checkpoint a run resumes from)."""
    for path in scalars_dir(run_dir).rglob("*.csv"):
        lines = path.read_text().splitlines()
        kept = [line for line in lines if line and int(float(line.split(",", 1)[0])) <= max_step]
        if len(kept) != len(lines):
            path.write_text("".join(f"{line}\n" for line in kept))


def read_scalar(run_dir: Path, name: str) -> tuple[np.ndarray, np.ndarray]:
    """``(steps [K], values [K])`` of scalar ``name`` (e.g. ``"train/reward"``), sorted by step, last value per step."""
    path = scalars_dir(run_dir) / f"{name}.csv"
    if not path.is_file():
        return np.zeros(0), np.zeros(0)
    rows: dict[int, float] = {}
    for line in path.read_text().splitlines():
        if line:
            step, value = line.split(",", 1)
            rows[int(float(step))] = float(value)
    steps = np.array(sorted(rows), dtype=np.int64)
    return steps, np.array([rows[s] for s in steps], dtype=np.float64)
