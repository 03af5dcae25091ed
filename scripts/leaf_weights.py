"""Which leaves of an RMP-VICES tree carry its weight along a checkpoint's evaluation episodes, and how much they brake.

For each checkpoint, runs the evaluation protocol's episodes (env, episode seeds, deterministic
policy; :mod:`protocol_rollout`) and, on the last control tick of every agent step, evaluates the run's tree once more
with its terms kept (the same state and held command the controller used; a VICES run has no tree and gets the joint
margins alone).  Per agent step it records

* per leaf, the trace of the leaf's metric pulled back to the joints (``tr M_i``,
  :func:`rmp_torch.tree_diagnostics.leaf_traces`: the leaves' relative weight in the root solve);
* ``joint_<j>_to_limit``: per limited joint (1-based), its distance to the nearer limit, rad (and the share of steps
  inside the default joint-limit leaf's 0.15 rad soft band);
* ``joint_<j>_in_self_motion``: per limited joint, its share of the arm's unit self-motion direction at the hand's
  pose (the last right-singular vector of the hand's 6-D Jacobian; near 0: a null-space posture term cannot move it);
* ``<leaf>_outweighs_attractor``: per safety leaf, the share of the phase's steps where its trace exceeds the position
  attractor's;
* ``ee_follow``: how much of the end-effector acceleration the task leaves alone would give the full tree keeps
  (:func:`rmp_torch.tree_diagnostics.hand_follow`; 1: the safety leaves do not brake the hand, 0: they cancel its
  command), and ``ee_follow_without_<leaf>``: the same with one safety leaf left out (what that leaf's braking costs).

A task-specific phase splits the agent steps: for block pushing, *stuck* steps (the hand within 6 cm of the block,
the block more than the goal tolerance from the goal and moving slower than 5 mm/s) against *pushing* steps (the
block moving towards the goal faster than that); for door opening, *at the handle* (the end effector within 6 cm of
the handle, the door open less than 0.1 rad) against *opening* (the door open more); for trajectory following all steps
are one phase.  Prints per checkpoint the
phases' step counts, per leaf the median trace and the share of steps it outweighs the attractor, and the median
``ee_follow``.

    python scripts/leaf_weights.py results/b367_block_cutoff/block/rmp_vices/seed0 --episodes 20

Last line: one JSON object with those numbers per checkpoint.
"""

from __future__ import annotations

import numpy as np
import torch
from protocol_rollout import protocol_rollout, report_checkpoints

from envs.block import GOAL_TOLERANCE
from envs.safety import joint_limit_distances
from envs.scene_spec import PAPER_SCENE, SceneSpec
from rmp_torch.control import RMPVICESController
from rmp_torch.schema import tree_context
from rmp_torch.tree_config import DEFAULT_TREE_OPTIONS
from rmp_torch.tree_diagnostics import TASK_LEAVES, hand_follow, leaf_traces

#: The block's phases (module docstring): the hand near the block (m) and the block's speed (m/s).
NEAR_BLOCK, STILL = 0.06, 0.005
#: The default joint-limit leaf's soft band inside each limit, rad.
SOFT_BAND = DEFAULT_TREE_OPTIONS["joint_limit"]["margin"]
#: The door's phases: the end effector near the handle (m) and the hinge angle that counts as open (rad).
NEAR_HANDLE, OPEN = 0.06, 0.1


class _TreeProbe:
    """Wraps :meth:`RMPVICESController.torques` for the probe's lifetime: the same torques, and the latest call's tree,
    state and held command kept for :meth:`measure`."""

    def __init__(self) -> None:
        self._latest: tuple | None = None
        self._original = RMPVICESController.torques

    def __enter__(self) -> _TreeProbe:
        probe, original = self, self._original

        def torques(controller: RMPVICESController, state, command):  # noqa: ANN001 - the wrapped method's own
            # copies: the env rewrites its state buffers in place on the next tick
            probe._latest = (controller, {k: v.clone() for k, v in state.items()}, {k: v.clone() for k, v in command.items()})
            return original(controller, state, command)

        RMPVICESController.torques = torques
        return self

    def __exit__(self, *exc: object) -> None:
        RMPVICESController.torques = self._original

    def measure(self) -> dict[str, np.ndarray]:
        """Per leaf ``tr M_i [B]``, ``ee_follow [B]`` and, per safety leaf, ``ee_follow_without_<leaf> [B]`` at the
        latest control tick (module docstring); empty before the first."""
        if self._latest is None:
            return {}
        controller, state, command = self._latest
        tree = controller.tree
        with torch.no_grad():
            result = tree(state["q"], state["qd"], tree_context(state, command), keep=True)
        out = {name: trace.numpy() for name, trace in leaf_traces(result).items()}
        out["ee_follow"] = hand_follow(tree, result).numpy()
        for name in result.leaf_terms:
            if name not in TASK_LEAVES:
                out[f"ee_follow_without_{name}"] = hand_follow(tree, result, without=[name]).numpy()
        # the arm's self-motion at this hand pose: the unit joint direction the hand's 6-D Jacobian leaves free
        hand = torch.cat([result.states["ee_position"].J[:, 0], result.states["ee_rotation"].J[:, 0]], dim=1)  # [B, 6, n]
        free = torch.linalg.svd(hand).Vh[:, -1]  # [B, n], the smallest singular value's direction
        for j in np.flatnonzero(controller.robot.limited):
            out[f"joint_{j + 1}_in_self_motion"] = free[:, j].abs().numpy()
        return out


def _joint_margins(base) -> dict[str, np.ndarray]:  # noqa: ANN001 - a task env
    """Per limited joint (1-based), ``[E]`` its distance to the nearer limit, rad, from the env's own state."""
    distances = joint_limit_distances(base.arm.q, base.robot)
    return {f"joint_{j + 1}_to_limit": distances[:, k] for k, j in enumerate(np.flatnonzero(base.robot.limited))}


def _block_phases(base, last_block: np.ndarray, running: np.ndarray) -> dict[str, np.ndarray]:  # noqa: ANN001
    """The block task's *stuck* and *pushing* masks ``[E]`` of one agent step (module docstring)."""
    h2c, c2g = base.distances()
    dt = base.ticks_per_agent_step * base.model.opt.timestep
    velocity = (base.block_position - last_block) / dt
    to_goal = base.goal_position - base.block_position
    towards = np.einsum("ni,ni->n", velocity, to_goal) / np.maximum(np.linalg.norm(to_goal, axis=1), 1e-9)
    speed = np.linalg.norm(velocity, axis=1)
    stuck = running & (h2c < NEAR_BLOCK) & (c2g > GOAL_TOLERANCE) & (speed < STILL)
    pushing = running & (towards > STILL)
    return {"stuck": stuck, "pushing": pushing}


def _door_phases(base, running: np.ndarray) -> dict[str, np.ndarray]:  # noqa: ANN001
    """The door task's *at the handle* (the end effector within 6 cm of the handle site, the door open less than
    0.1 rad) and *opening* (the door open 0.1 rad or more) masks ``[E]`` of one agent step."""
    near = base.handle_distance() < NEAR_HANDLE
    shut = np.abs(base.hinge_angle) < OPEN
    return {"at_handle": running & near & shut, "opening": running & ~shut}


def _is_safety_leaf(name: str) -> bool:
    """A recorded entry that is a safety leaf's trace (not a task leaf's, a follow ratio or a joint measure)."""
    return name not in TASK_LEAVES and not name.startswith("ee_follow") and not name.endswith(("_to_limit", "_in_self_motion"))


def leaf_weights(path: str, episodes: int, scene: SceneSpec = PAPER_SCENE, seed: int = 12345) -> dict[str, object]:
    """Per phase: the number of agent steps, per leaf the median trace, and the median ``ee_follow``."""
    samples: dict[str, dict[str, list[np.ndarray]]] = {}
    with _TreeProbe() as probe:
        last_block = None
        for t, base, running in protocol_rollout(path, episodes, seed, scene):
            is_block = hasattr(base, "block_position")
            if t >= 0:
                measured = {**probe.measure(), **_joint_margins(base)}
                if is_block:
                    phases = _block_phases(base, last_block, running)
                elif hasattr(base, "hinge_angle"):
                    phases = _door_phases(base, running)
                else:
                    phases = {"all": running}
                for phase, mask in phases.items():
                    bucket = samples.setdefault(phase, {})
                    for name, value in measured.items():
                        bucket.setdefault(name, []).append(value[mask])
            if is_block:
                last_block = base.block_position.copy()
    summary: dict[str, object] = {}
    for phase, bucket in samples.items():
        values = {name: np.concatenate(chunks) for name, chunks in bucket.items()}
        steps = len(next(iter(values.values())))
        medians = {name: round(float(np.median(v)), 4) if steps else None for name, v in values.items()}
        attractor = values.get("ee_attractor")  # absent for a run without the tree (VICES)
        outweighs = {
            f"{name}_outweighs_attractor": round(float((v > attractor).mean()), 4) if steps else None
            for name, v in values.items()
            if attractor is not None and _is_safety_leaf(name)
        }
        in_band = {
            f"{name}_in_soft_band": round(float((v < SOFT_BAND).mean()), 4) if steps else None
            for name, v in values.items()
            if name.endswith("_to_limit")
        }
        summary[phase] = {"steps": steps, **medians, **outweighs, **in_band}
    return summary


if __name__ == "__main__":
    report_checkpoints(__doc__.splitlines()[0], leaf_weights, 20)
