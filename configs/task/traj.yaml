# Trajectory following (paper §IV-A-1, VICES path-following task): envs.TrajFollowEnv.
name: traj
env_class: TrajFollowEnv
env_kwargs: {}             # extra keyword arguments of the env (e.g. terminate_on_collision: false for the ablation)
# RMP-tree options for every controller with a tree (none: rmp_torch.transforms.DEFAULT_TREE_OPTIONS; see door.yaml).
tree_options: {}
