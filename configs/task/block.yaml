# Block pushing (paper §IV-A-3, eq. 7): envs.BlockEnv.
name: block
env_class: BlockEnv
env_kwargs: {}
