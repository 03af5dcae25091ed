# Door opening (paper §IV-A-2, VICES door task): envs.DoorEnv.
name: door
env_class: DoorEnv
env_kwargs: {}
