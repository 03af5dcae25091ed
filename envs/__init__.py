"""MuJoCo tasks with the Jaco 2 as batched TorchRL environments.

* :class:`JacoBatchedEnv` — the base env: N MuJoCo simulations, torque actions, controller state,
  obstacles, partial resets, the batched stepping and reset loop (``envs/base.py``), with its parts:
  the per-tick state gather (``envs/gather.py``), the safety-event monitor (``envs/safety.py``) and
  the output TensorDict layout and specs (``envs/layout.py``);
* one module of pure scene / reward / observation maths and one env module per task:
  :class:`TrajFollowEnv` — trajectory following (``envs/traj.py``, ``envs/traj_env.py``; also importable
  from ``envs/traj_follow.py``); :class:`DoorEnv` — door opening (``envs/door.py``, ``envs/door_env.py``);
  :class:`BlockEnv` — block pushing (``envs/block.py``, ``envs/block_env.py``);
* :mod:`envs.workcell` — the table-top work cell the door and block tasks share (table, obstacle slots,
  obstacle keep-out and rejection sampling, geometry);
* :mod:`envs.scene` — scene-building helpers (floor, lights, mocap obstacle and marker slots, sensors).
"""

from envs import gym_envs, scene  # noqa: F401  (importing gym_envs registers the gymnasium ids)
from envs.base import ArmState, JacoBatchedEnv
from envs.block_env import BlockEnv
from envs.door_env import DoorEnv
from envs.traj_env import TrajFollowEnv

__all__ = ["ArmState", "BlockEnv", "DoorEnv", "JacoBatchedEnv", "TrajFollowEnv", "scene"]
