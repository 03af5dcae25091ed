# Block pushing (paper §IV-A-3, eq. 7): envs.BlockEnv.
name: block
env_class: BlockEnv
env_kwargs: {}
# RMP-tree options for every controller with a tree (none: rmp_torch.transforms.DEFAULT_TREE_OPTIONS; see door.yaml).
tree_options: {}
