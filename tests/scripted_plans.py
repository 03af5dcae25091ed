"""The scripted door and block plans shared by ``test_door_block.py`` (raw MuJoCo, a Jacobian-transpose
controller) and ``test_door_through_tree.py`` (the same plans as VICES actions through the controllers).

World frame, metres; the end-effector targets only (the callers keep the EE orientation).
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence

import numpy as np

from envs import block as B
from envs import door as D

#: Hook point in the door frame (x out of the panel's back, y along it): between panel and grip, 7.2 cm on the
#: hinge side of the stem; the hand's side at grip height (:data:`HOOK_Z`).
HOOK = np.array([-0.08, D.HANDLE_OFFSET - 0.072])
HOOK_Z = D.HANDLE_Z - 0.07


def hook_on_arc(theta: float, pull: float = 0.04) -> np.ndarray:
    """``[3]`` world point of the hook with the door swung to ``theta`` rad, aimed ``pull`` m past the grip
    (towards the robot) so that the hand presses on it."""
    c, s = np.cos(theta), np.sin(theta)
    v = HOOK - [pull, 0.0]
    hinge = np.asarray(D.HINGE_XY)
    return np.array([hinge[0] + c * v[0] - s * v[1], hinge[1] + s * v[0] + c * v[1], HOOK_Z])


def block_push_line(start: np.ndarray, goal: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(stance, end)`` ``[3]`` each: behind the block on the line to the goal, and where the push stops; the
    hand's rounded tip 2 cm above the table, its side at the block's upper half."""
    u = (goal - start) / np.linalg.norm(goal - start)
    stance = start - u * (B.BLOCK_HALF + 0.045 + 0.02)
    end = goal - u * (B.BLOCK_HALF + 0.045 - 0.01)
    stance[2] = end[2] = B.BLOCK_Z + 0.005
    return stance, end


def smooth_step_targets(start: np.ndarray, waypoints: Sequence[np.ndarray], durations: Sequence[float], dt: float) -> Iterator[np.ndarray]:
    """One target per ``dt`` s along straight segments ``start → waypoints[0] → …``, each timed by the smooth step
    ``3s² − 2s³`` over its duration (s)."""
    for a, b, duration in zip([start, *waypoints[:-1]], waypoints, durations, strict=True):
        n = int(round(duration / dt))
        for i in range(n):
            s = (i + 1) / n
            yield a + (b - a) * (3 * s * s - 2 * s**3)
