"""Figures of the evaluation (matplotlib, Agg backend, PNG).

* :func:`plot_collision_forces` — paper Fig. 4: histogram of the contact forces of the colliding agent
  steps in the evaluation episodes, one panel per task, one colour per plot group (controller, tree).
* :func:`plot_training_curves` — paper Fig. 5: per-batch episode reward, reward per agent step, collisions and
  joint-limit events against agent frames, mean ± std over seeds, read from the runs' CSV logs (``train/reward``,
  ``train/step_reward``, ``train/collisions``, ``train/joint_limits``); long runs are smoothed by a moving mean.

``trainers.evaluate.write_figures`` decides which runs go in which figure (the default rows in Fig. 4 and 5, the
other trees and controllers in figures of their own).
"""

from __future__ import annotations

import itertools
import textwrap
from collections import defaultdict
from collections.abc import Mapping
from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # files only; never needs a display

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.ticker import MaxNLocator  # noqa: E402
from omegaconf import OmegaConf  # noqa: E402

from trainers.config import split_variant_label, variant_label  # noqa: E402
from trainers.logs import read_scalar  # noqa: E402

COLORS = {"vices": "tab:red", "rmp_vices": "tab:blue", "rmp_vices_metric_action": "tab:green", "rmp_vices_metric_grad": "tab:purple"}
#: colours of the groups without a fixed one (tree variants), in order: matplotlib's tab20 without its two blues and
#: two reds (VICES' and RMP-VICES'), then black and gold — 18, so a variants figure of up to 18 groups repeats none
OTHER_COLORS = (
    "#ff7f0e", "#2ca02c", "#9467bd", "#8c564b", "#e377c2", "#7f7f7f", "#bcbd22", "#17becf", "black",
    "#ffbb78", "#98df8a", "#c5b0d5", "#c49c94", "#f7b6d2", "#c7c7c7", "#dbdb8d", "#9edae5", "gold",
)  # fmt: skip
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
    ("train/step_reward", "reward per agent step"),
    ("train/collisions", "collisions / batch"),
    ("train/joint_limits", "joint-limit events / batch"),
)
#: Legend entries are wrapped at this many characters (a tree variant's label can run to 150).
LEGEND_WIDTH = 60


def _label(key: str) -> str:
    """A plot group ``controller``, ``controller [tree variant]``, each optionally ``@budget``
    (trainers.evaluate.budget_keys) → legend text."""
    label, _, budget = key.partition("@")
    controller, variant = split_variant_label(label)
    return variant_label(LABELS.get(controller, controller), variant) + (f", {budget} frames" if budget else "")


def _wrap(text: str) -> str:
    return "\n".join(textwrap.wrap(text, LEGEND_WIDTH, subsequent_indent="  ")) or text


def _frames_of(budget: str) -> float:
    return float(budget[:-1]) * (1e6 if budget.endswith("M") else 1e3) if budget else 0.0


def _colors(keys) -> dict[str, str]:
    """A colour per plot group, the same in every panel: the controller's own for a plain controller (any budget),
    else the next of :data:`OTHER_COLORS` (groups sorted; past the 18th they repeat)."""
    colors, others = {}, itertools.cycle(OTHER_COLORS)
    for key in sorted(set(keys)):
        label = key.partition("@")[0]
        colors[key] = COLORS[label] if label in COLORS else next(others)
    return colors


def _style(key: str, keys, colors: Mapping[str, str] | None = None) -> dict[str, object]:
    """Colour by group (:func:`_colors`); the budgets of one group solid, dashed, dotted from the smallest up."""
    label, _, budget = key.partition("@")
    budgets = sorted({k.partition("@")[2] for k in keys if k.partition("@")[0] == label}, key=_frames_of)
    color = (colors or _colors(keys))[key]
    return {"color": color, "linestyle": ("-", "--", ":", "-.")[budgets.index(budget) % 4]}


def _tasks(tasks) -> list[str]:
    present = set(tasks)
    return [t for t in TASK_ORDER if t in present] + sorted(present - set(TASK_ORDER))


def _title(task: str, titles: Mapping[str, str] | None) -> str:
    extra = (titles or {}).get(task, "")
    return LABELS.get(task, task) + (f"\n{extra}" if extra else "")


def plot_collision_forces(results, path: Path, keys: list[str] | None = None, *, titles: Mapping[str, str] | None = None) -> Path:
    """Fig. 4 from :class:`trainers.evaluate.EvalResult` s (``forces`` in N); ``keys``: each result's group
    (default its controller; :func:`trainers.evaluate.budget_keys` separates budgets); ``titles``: a second title
    line per task (e.g. its budget).  Two groups or fewer in a panel are drawn filled, more as outlines; the legend
    sits under its panel."""
    keys = keys or [r.controller for r in results]
    colors = _colors(keys)
    tasks = _tasks(r.task for r in results)
    fig, axes = plt.subplots(1, len(tasks), figsize=(5.0 * len(tasks), 3.6), squeeze=False)
    for ax, task in zip(axes[0], tasks):
        by_group: dict[str, list[np.ndarray]] = defaultdict(list)
        runs: dict[str, int] = defaultdict(int)
        for r, key in zip(results, keys):
            if r.task == task:
                by_group[key].append(r.forces)
                runs[key] += 1
        forces = {c: np.concatenate(f) for c, f in by_group.items()}
        top = max([f.max() for f in forces.values() if f.size] + [1.0])
        bins = np.linspace(0.0, top, 21)
        filled = len(forces) <= 2
        for key, f in sorted(forces.items()):
            label = _wrap(f"{_label(key)} ({f.size} collisions, {runs[key]} run{'s' if runs[key] != 1 else ''})")
            style = {"alpha": 0.6} if filled else {"histtype": "step", "linewidth": 1.6}
            ax.hist(f, bins=bins, color=colors[key], label=label, **style)
        ax.set_title(_title(task, titles), fontsize=10)
        ax.set_xlabel("collision force (N)")
        ax.set_ylabel("colliding agent steps")
        ax.yaxis.set_major_locator(MaxNLocator(integer=True))  # counts: no 0.25 steps on a panel of few collisions
        ax.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.2), frameon=False)
    # no tight_layout: it would shrink the axes to fit a long legend under them; the saved canvas grows instead
    fig.subplots_adjust(wspace=0.28)
    fig.savefig(path, dpi=120, bbox_inches="tight")
    plt.close(fig)
    return path


def _mean_std(curves: list[tuple[np.ndarray, np.ndarray]]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Mean and std over seeds on the first curve's frames (others interpolated; a seed without data is skipped)."""
    curves = [c for c in curves if c[0].size]
    grid = max((c[0] for c in curves), key=len)
    values = np.stack([np.interp(grid, steps, v) for steps, v in curves])
    return grid, values.mean(0), values.std(0)


def smooth(values: np.ndarray, window: int) -> np.ndarray:
    """Moving mean over ``window`` points (centred; shorter at the ends), NaN-free input; ``window <= 1``: unchanged."""
    window = min(window, values.size)
    if window <= 1:
        return values
    kernel = np.ones(window)
    sums = np.convolve(values, kernel, mode="same")
    counts = np.convolve(np.ones_like(values), kernel, mode="same")
    return sums / counts


def smoothing_window(points: int) -> int:
    """The moving-mean window of curves of up to ``points`` values: 1 below 60, else about 1/40 of them (odd)."""
    return 1 if points < 60 else (points // 40) | 1


def episode_steps_of(run_dir: Path) -> int | None:
    """``env.episode_steps`` of a run's ``config.yaml`` (None without one)."""
    path = Path(run_dir) / "config.yaml"
    if not path.is_file():
        return None
    value = OmegaConf.select(OmegaConf.load(path), "env.episode_steps", default=None)
    return None if value is None else int(value)


def no_episode_note(steps: set[int]) -> str:
    """The text of an episode-reward panel whose runs have not finished an episode yet."""
    if len(steps) == 1:
        return f"no episode finished yet\n(episodes are {next(iter(steps))} agent steps)"
    return "no episode finished yet"


def runs_of_seeds(seeds: list[int]) -> str:
    """``"3 seeds"``, or ``"4 runs, 3 seeds"`` where a seed was trained more than once (e.g. also with collector
    workers): a band over 4 runs of 3 seeds is not one over 4 seeds."""
    n, distinct = len(seeds), len(set(seeds))
    seeds_text = f"{distinct} seed{'s' if distinct != 1 else ''}"
    return seeds_text if n == distinct else f"{n} runs, {seeds_text}"


def plot_training_curves(runs, path: Path, *, titles: Mapping[str, str] | None = None) -> Path:
    """Fig. 5 from ``runs``: ``(task, group, seed, run_dir)`` tuples (one per seed; group: a controller, or
    ``controller@budget`` from :func:`trainers.evaluate.budget_keys`).  One column per task, one row per
    :data:`CURVES` entry; a legend under each column; ``titles``: a second title line per task.

    A run logs an episode reward only for batches in which an episode ended, so a short run (the README quickstart:
    6 batches of 64 agent steps per env, episodes of 1024) has none: its panel says so, and the row below shows the
    reward per agent step of every batch."""
    tasks = _tasks(task for task, *_ in runs)
    colors = _colors(c for _, c, *_ in runs)
    fig, axes = plt.subplots(len(CURVES), len(tasks), figsize=(6.0 * len(tasks), 2.6 * len(CURVES)), squeeze=False, sharex="col")
    # one moving-mean window for the whole figure, from its longest log (batches; the episode reward has a value only
    # for the batches in which an episode ended, so its window spans more batches)
    points = [read_scalar(d, name)[0].size for *_, d in runs for name, _ in CURVES]
    window = smoothing_window(max(points, default=0))
    for col, task in enumerate(tasks):
        groups = sorted({c for t, c, *_ in runs if t == task})
        for row, (name, label) in enumerate(CURVES):
            ax = axes[row][col]
            for group in groups:
                members = [(seed, d) for t, c, seed, d in runs if t == task and c == group]
                curves = [read_scalar(d, name) for _, d in members]
                if not any(c[0].size for c in curves):
                    continue
                seeds = [seed for (seed, _), c in zip(members, curves) if c[0].size]
                curves = [(steps, smooth(values, window)) for steps, values in curves]
                frames, mean, std = _mean_std(curves)
                marker = "o" if frames.size < 30 else None  # short runs: a line of 1-2 points is invisible
                style = _style(group, groups, colors)
                ax.plot(frames, mean, marker=marker, label=_wrap(f"{_label(group)} ({runs_of_seeds(seeds)})"), **style)
                ax.fill_between(frames, mean - std, mean + std, color=style["color"], alpha=0.25 if len(groups) <= 3 else 0.1)
            if name == "train/reward" and not ax.lines:
                steps = {s for t, _, _, d in runs if t == task and (s := episode_steps_of(d)) is not None}
                ax.text(0.5, 0.5, no_episode_note(steps), ha="center", va="center", transform=ax.transAxes, fontsize=9, color="0.3")
            ax.set_ylabel(label)
            if row == 0:
                ax.set_title(_title(task, titles), fontsize=10)
            if row == len(CURVES) - 1:
                ax.set_xlabel("agent frames")
    # one legend per column, under it: every row of a column has the same series (the first row that has them all)
    legends = []
    for col in range(len(tasks)):
        column = [axes[row][col] for row in range(len(CURVES))]
        ax = max(column, key=lambda a: len(a.get_legend_handles_labels()[0]))
        handles, labels = ax.get_legend_handles_labels()
        if handles:
            legend = column[-1].legend(handles, labels, fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.35), frameon=False)
            # outside tight_layout: a long legend (one entry per variant) would otherwise squeeze the panels above it;
            # the saved canvas grows to hold it instead (bbox_extra_artists)
            legend.set_in_layout(False)
            legends.append(legend)
    note = "mean ± std over seeds" + (f"; moving mean over {window} logged values" if window > 1 else "")
    fig.suptitle(note, fontsize=8, y=1.0, color="0.3")
    fig.tight_layout()
    fig.savefig(path, dpi=120, bbox_inches="tight", bbox_extra_artists=legends)
    plt.close(fig)
    return path
