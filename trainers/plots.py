"""Figures of the evaluation (matplotlib, Agg backend, PNG).

* :func:`plot_collision_forces` — paper Fig. 4: histogram of the contact forces of the colliding agent
  steps in the evaluation episodes, one panel per task, one colour per controller.
* :func:`plot_training_curves` — paper Fig. 5: per-batch episode reward, collisions and joint-limit events
  against agent frames, mean ± std over seeds, read from the runs' CSV logs (``train/reward``,
  ``train/collisions``, ``train/joint_limits``).
"""

from __future__ import annotations

from collections import defaultdict
from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # files only; never needs a display

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from trainers.config import split_variant_label, variant_label  # noqa: E402
from trainers.logs import read_scalar  # noqa: E402

COLORS = {"vices": "tab:red", "rmp_vices": "tab:blue", "rmp_vices_metric_action": "tab:green", "rmp_vices_metric_grad": "tab:purple"}
LABELS = {
    "vices": "VICES",
    "rmp_vices": "RMP-VICES",
    "rmp_vices_metric_action": "RMP-VICES + metric action",
    "rmp_vices_metric_grad": "RMP-VICES + metric (PPO gradient)",
    "traj": "trajectory following",
    "door": "door opening",
    "block": "block pushing",
}
TASK_ORDER = ("traj", "door", "block")
#: (log scalar, axis label) of the training-curve rows.
CURVES = (
    ("train/reward", "episode reward"),
    ("train/collisions", "collisions / batch"),
    ("train/joint_limits", "joint-limit events / batch"),
)


def _label(key: str) -> str:
    """A plot group ``controller``, ``controller [tree variant]``, each optionally ``@budget``
    (trainers.evaluate.budget_keys) → legend text."""
    label, _, budget = key.partition("@")
    controller, variant = split_variant_label(label)
    return variant_label(LABELS.get(controller, controller), variant) + (f", {budget} frames" if budget else "")


def _frames_of(budget: str) -> float:
    return float(budget[:-1]) * (1e6 if budget.endswith("M") else 1e3) if budget else 0.0


def _style(key: str, keys) -> dict[str, object]:
    """Colour by controller; the budgets of one controller solid, dashed, dotted from the smallest up."""
    controller, _, budget = key.partition("@")
    budgets = sorted({k.partition("@")[2] for k in keys if k.partition("@")[0] == controller}, key=_frames_of)
    # a tree variant (``rmp_vices [..]``) has no fixed colour: matplotlib's cycle gives it its own
    return {"color": COLORS.get(controller), "linestyle": ("-", "--", ":", "-.")[budgets.index(budget) % 4]}


def _tasks(tasks) -> list[str]:
    present = set(tasks)
    return [t for t in TASK_ORDER if t in present] + sorted(present - set(TASK_ORDER))


def plot_collision_forces(results, path: Path, keys: list[str] | None = None) -> Path:
    """Fig. 4 from :class:`trainers.evaluate.EvalResult` s (``forces`` in N); ``keys``: each result's group
    (default its controller; :func:`trainers.evaluate.budget_keys` separates budgets)."""
    keys = keys or [r.controller for r in results]
    tasks = _tasks(r.task for r in results)
    fig, axes = plt.subplots(1, len(tasks), figsize=(4.5 * len(tasks), 3.4), squeeze=False)
    for ax, task in zip(axes[0], tasks):
        by_controller: dict[str, list[np.ndarray]] = defaultdict(list)
        for r, key in zip(results, keys):
            if r.task == task:
                by_controller[key].append(r.forces)
        forces = {c: np.concatenate(f) for c, f in by_controller.items()}
        top = max([f.max() for f in forces.values() if f.size] + [1.0])
        bins = np.linspace(0.0, top, 21)
        for controller, f in sorted(forces.items()):
            label = f"{_label(controller)} ({f.size} collisions)"
            ax.hist(f, bins=bins, alpha=0.6, color=COLORS.get(controller.partition("@")[0]), label=label)
        ax.set_title(LABELS.get(task, task))
        ax.set_xlabel("collision force (N)")
        ax.set_ylabel("colliding agent steps")
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def _mean_std(curves: list[tuple[np.ndarray, np.ndarray]]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Mean and std over seeds on the first curve's frames (others interpolated; a seed without data is skipped)."""
    curves = [c for c in curves if c[0].size]
    grid = max((c[0] for c in curves), key=len)
    values = np.stack([np.interp(grid, steps, v) for steps, v in curves])
    return grid, values.mean(0), values.std(0)


def plot_training_curves(runs, path: Path) -> Path:
    """Fig. 5 from ``runs``: ``(task, group, seed, run_dir)`` tuples (one per seed; group: a controller, or
    ``controller@budget`` from :func:`trainers.evaluate.budget_keys`)."""
    tasks = _tasks(task for task, *_ in runs)
    fig, axes = plt.subplots(len(CURVES), len(tasks), figsize=(6.0 * len(tasks), 2.8 * len(CURVES)), squeeze=False, sharex="col")
    for col, task in enumerate(tasks):
        controllers = sorted({c for t, c, *_ in runs if t == task})
        for row, (name, label) in enumerate(CURVES):
            ax = axes[row][col]
            for controller in controllers:
                dirs = [d for t, c, _, d in runs if t == task and c == controller]
                curves = [read_scalar(d, name) for d in dirs]
                if not any(c[0].size for c in curves):
                    continue
                frames, mean, std = _mean_std(curves)
                n = sum(c[0].size > 0 for c in curves)
                marker = "o" if frames.size < 30 else None  # short runs: a line of 1-2 points is invisible
                style = _style(controller, controllers)
                ax.plot(frames, mean, marker=marker, label=f"{_label(controller)} ({n} seeds)", **style)
                ax.fill_between(frames, mean - std, mean + std, color=style["color"], alpha=0.25)
            ax.set_ylabel(label)
            if row == 0:
                ax.set_title(LABELS.get(task, task))
            if row == len(CURVES) - 1:
                ax.set_xlabel("agent frames")
                # one legend per column, under it: every row of a column has the same series, and a legend
                # inside the axes hides the curves once there are many budgets and trees (evaluate --all)
                if ax.get_legend_handles_labels()[0]:
                    ax.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.3), ncol=1, frameon=False)
    fig.tight_layout()
    fig.savefig(path, dpi=120, bbox_inches="tight")
    plt.close(fig)
    return path
