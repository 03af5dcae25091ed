"""MuJoCo tasks with the Jaco 2 as batched TorchRL environments.

* :class:`JacoBatchedEnv` — the base env: N MuJoCo simulations, torque actions, controller state,
  obstacles, safety events, partial resets (``envs/base.py``);
* :class:`TrajFollowEnv` — the VICES trajectory-following task (``envs/traj_follow.py``);
* :class:`DoorEnv` — door opening (``envs/door_env.py``, pieces in ``envs/door.py``);
* :class:`BlockEnv` — block pushing (``envs/block_env.py``, pieces in ``envs/block.py``);
* :mod:`envs.scene` — scene-building helpers (floor, lights, mocap obstacle and marker slots, sensors).
"""

from envs import gym_envs, scene  # noqa: F401  (importing gym_envs registers the gymnasium ids)
from envs.base import ArmState, JacoBatchedEnv
from envs.block_env import BlockEnv
from envs.door_env import DoorEnv
from envs.traj_follow import TrajFollowEnv

__all__ = ["ArmState", "BlockEnv", "DoorEnv", "JacoBatchedEnv", "TrajFollowEnv", "scene"]
