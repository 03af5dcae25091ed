task:
  name: door
  env_class: DoorEnv
  env_kwargs: {}
  tree_options:
    collision:
      cutoff: 0.2
    contact_plane_collision:
      cutoff: 0.1
    hand_geoms:
    - hand_geom
    moving_planes: true
controller:
  name: vices
  kwargs: {}
seed: 8
robot: jaco2
torch_threads: 1
device: cpu
env:
  num_envs: 64
  episode_steps: 1024
  ticks: 5
  substeps: 5
  backend: mujoco
  sim_device: null
  compile_tree: true
collector:
  frames_per_batch: 4096
  batches: 367
  total_frames: null
  workers: 2
  backend: local
  ray_address: null
  ray_memory_gb: 2.0
model:
  hidden:
  - 64
  - 64
  actor_init_gain: 1.0
  critic_init_gain: 0.01
  scale_lb: 1.0e-08
obs_norm:
  decay: 0.99999
  eps: 0.01
  clip: 10.0
optim:
  lr: 0.0003
  eps: 1.0e-05
  weight_decay: 0.0
  anneal_lr: true
  max_grad_norm: null
loss:
  gamma: 0.99
  gae_lambda: 0.95
  mini_batch_size: 64
  ppo_epochs: 10
  clip_epsilon: 0.2
  anneal_clip_epsilon: false
  critic_coef: 0.25
  entropy_coef: 0.0
  loss_critic_type: l2
  normalize_advantage: true
  compile_update: true
checkpoint:
  every: 16
  keep: 3
logger:
  backend: csv
  progress: true
output_dir: results/b367_workers
run_dir: null
resume: auto
init_from: null
