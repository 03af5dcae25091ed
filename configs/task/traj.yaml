# Trajectory following (paper §IV-A-1, VICES path-following task): envs.TrajFollowEnv.
name: traj
env_class: TrajFollowEnv
env_kwargs: {}             # extra keyword arguments of the env (e.g. terminate_on_collision: false for the ablation)
