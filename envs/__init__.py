"""MuJoCo tasks with the Jaco 2 as batched TorchRL environments.

* :class:`JacoBatchedEnv` — the base env: N MuJoCo simulations, torque actions, controller state,
  obstacles, safety events, partial resets (``envs/base.py``);
* :class:`TrajFollowEnv` — the VICES trajectory-following task (``envs/traj_follow.py``);
* :mod:`envs.scene` — scene-building helpers (floor, lights, mocap obstacle and marker slots, sensors).
"""

from envs import scene
from envs.base import ArmState, JacoBatchedEnv
from envs.traj_follow import TrajFollowEnv

__all__ = ["ArmState", "JacoBatchedEnv", "TrajFollowEnv", "scene"]
