# PPO training of a VICES / RMP-VICES agent (rmp-vices train; trainers/config.py composes this file).
# Every key can be overridden on the command line, hydra style:
#   rmp-vices train task=door controller=rmp_vices seed=3 collector.batches=20 env.num_envs=32
#
# PPO numbers: TorchRL's MuJoCo PPO recipe (pytorch/rl, sota-implementations/ppo/config_mujoco.yaml ->
# torchrl/trainers/agents/config_mujoco.yaml, ppo_mujoco.py and utils_mujoco.py), except where the
# RMP-VICES paper (Shaw et al., §IV) fixes a value: 2 x 64 tanh layers, 1024 agent steps per episode,
# 4096 frames per batch, 367 batches (1.6 M frames).  ClipPPOLoss's library defaults differ from the
# recipe (entropy 0.01 vs 0, critic 1.0 vs 0.25, smooth_l1 vs l2; docs/modelling.md, Tool notes): the recipe's
# values are stated explicitly below and passed explicitly by trainers/ppo.py.
defaults:
  - task: traj
  - controller: rmp_vices
  - _self_

seed: 0
# the arm (rmp_torch.robots.ROBOTS): jaco2 (the paper's Kinova Jaco 2) | panda (Franka Emika Panda) | ur5e (Universal
# Robots UR5e); the task's scene, samplers and controller all take the env's arm
robot: jaco2
# torch intra-op threads (null: torch's default, one per core).  1 by default: the batch is small (16 envs, mini-batches
# of 64) and on a shared 2-core machine an OpenMP parallel region stalls whenever the other core is busy — measured
# here with a neighbour holding one core: torch.tanh on [64, 64] took 7-10 ms with 2 threads, 2.6 µs with 1.
torch_threads: 1
# where the learner (policy, value net, GAE, the PPO update) runs: cpu | cuda | cuda:1 ...; the envs and the collector
# workers stay on the CPU (their policy is a CPU copy synced before every batch)
device: cpu

env:
  num_envs: 64             # simulations in one batched env.  Fastest of 16/32/64 on 2 cores (benchmarks/train.py, 1 batch,
                           # traj + RMP-VICES): 101 / 203 / 287 frames/s; 128 / 256 gave 280 / 366 but cut each env's
                           # rollout to 32 / 16 agent steps per batch.  64 envs: 64 steps per env per batch.
  episode_steps: 1024      # agent steps per episode (paper); max_ticks = episode_steps * ticks
  ticks: 5                 # control ticks per agent step: 20 Hz policy at the 10 ms control period
  substeps: 5              # MuJoCo steps (2 ms) per control tick: 10 ms, the env default chosen by
                           # benchmarks/control_rate.py (BENCHMARKS.md); VICES's 500 Hz is substeps=1, ticks=25
  backend: mujoco          # the simulator: mujoco (MuJoCo C, N MjData stepped on the CPU) | warp (MuJoCo Warp, the worlds
                           # and the env's events, rewards and resets as batched kernels / torch ops on env.sim_device;
                           # the .[warp] extra; training scenes; collection in the trainer's process, collector.workers 0 or auto)
  sim_device: null         # backend=warp: warp's device (cpu, cuda:0, ...); null: the learner's 'device'
  compile_tree: true       # rmp_vices / rmp_vices_metric_action: the env's RMP tree through torch.compile
                           # (RMPVICESTransform(compile_tree=True)): ~1.4x the eager collection rate at 64 envs,
                           # ~5-30 s to compile per env size (BENCHMARKS.md); a compile failure falls back to eager

collector:
  frames_per_batch: 4096   # agent steps per PPO batch, all envs together (paper: 4096 steps per epoch)
  batches: 367             # training budget in batches (paper: 367 epochs, 1.6 M frames)
  total_frames: null       # alternative budget in frames (a multiple of frames_per_batch); overrides batches
  workers: auto            # collector processes, each with env.num_envs / workers envs and one torch thread
                           # (trainers/collectors.py); 0: collection in the trainer's process (one core).  auto: one per
                           # core, at most env.num_envs / 16 (BENCHMARKS.md: 2 workers on 2 cores, ~2x the 1-process rate)
  backend: local           # local: TorchRL MultiSyncCollector (processes on this machine) | ray: TorchRL RayCollector
  ray_address: null        # backend=ray: null starts a local Ray instance; "auto" or "host:6379" joins a running cluster
  ray_memory_gb: 2.0       # backend=ray: memory Ray reserves per worker (1 CPU each)

model:
  hidden: [64, 64]         # paper: two hidden layers of 64 tanh units (actor and critic)
  actor_init_gain: 1.0     # recipe: orthogonal init, gain 1.0 (actor) / 0.01 (critic), zero biases
  critic_init_gain: 0.01
  scale_lb: 1.0e-8         # recipe: AddStateIndependentNormalScale(scale_lb=1e-8)

obs_norm:                  # recipe: VecNorm(decay=0.99999, eps=1e-2) then ClipTransform(-10, 10)
  decay: 0.99999
  eps: 0.01
  clip: 10.0

optim:
  lr: 3.0e-4               # recipe
  eps: 1.0e-5              # recipe: Adam(eps=1e-5)
  weight_decay: 0.0        # recipe
  anneal_lr: true          # recipe: linear decay to 0 over all network updates
  max_grad_norm: null      # recipe: no gradient clipping (set a float to clip)

loss:
  gamma: 0.99              # recipe
  gae_lambda: 0.95         # recipe
  mini_batch_size: 64      # recipe
  ppo_epochs: 10           # recipe
  clip_epsilon: 0.2        # recipe
  anneal_clip_epsilon: false   # recipe
  critic_coef: 0.25        # recipe (ClipPPOLoss default 1.0)
  entropy_coef: 0.0        # recipe (ClipPPOLoss default 0.01); 0 also switches the MC entropy estimate off
  loss_critic_type: l2     # recipe (ClipPPOLoss default smooth_l1)
  normalize_advantage: true    # recipe
  compile_update: true     # the same update with the loss forward + backward through torch.compile and fused Adam
                           # (trainers/update.py; MLP actor only; ~10 s to compile once per process)

checkpoint:
  every: auto              # batches between checkpoints; the envs are re-seeded and reset at these boundaries.
                           # auto: one episode of every env (16 x 4096 / 64 envs = 1024 agent steps: none is cut),
                           # at most 2^18 frames (trainers/config.py checkpoint_every; ~40 s per segment on 2 cores)
  keep: 3                  # numbered checkpoints kept (plus last.pt)

logger:
  backend: csv             # csv | tensorboard | none
  progress: true           # tqdm progress bar with live reward, collisions and joint-limit events

output_dir: results        # runs live in {output_dir}/{task}/{controller}/seed{seed} ({output_dir}/{robot}/... for an arm
                           # other than jaco2)
run_dir: null              # explicit run directory (overrides the layout above)
resume: auto               # auto: continue from {run_dir}/checkpoints/last.pt if it exists | never | always
init_from: null            # a checkpoint (file or run directory) a new run starts from: its actor, critic and observation
                           # statistics (fine-tuning); the optimiser, counters, learning-rate schedule and RNGs start fresh.
                           # Its task, controller, arm and networks must be this run's.  Not read when the run resumes
                           # its own checkpoint (that already holds what the run learned from it)
