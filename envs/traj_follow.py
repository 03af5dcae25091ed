"""The trajectory-following task under its first module name: :class:`envs.traj_env.TrajFollowEnv` and the
via-point box of :mod:`envs.traj` (the task's maths), so ``envs.traj_follow.TrajFollowEnv`` keeps working."""

from envs.traj import N_VIA, VIA_HIGH, VIA_LOW
from envs.traj_env import TrajFollowEnv

__all__ = ["N_VIA", "TrajFollowEnv", "VIA_HIGH", "VIA_LOW"]
