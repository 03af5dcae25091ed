# Evaluation protocol of the paper (rmp-vices evaluate): per checkpoint, `episodes` episodes of its task
# with 2 random spheres of radius 5 cm (eval_obstacles=True), deterministic policy.  The scenes depend
# only on `seed`, so every controller meets the same scenes.
checkpoint: null           # a checkpoint file (.pt) or a run directory (its checkpoints/last.pt)
results_dir: results       # --all: every run found under this directory
all: false
out_dir: null              # where tables, figures and the result cache (out_dir/cache) go; default: the run's (or {results_dir}'s) evaluation/
episodes: 100              # paper: 100 episodes per task
episode_steps: null        # agent steps per episode (default: the checkpoint's env.episode_steps)
num_envs: 100              # episodes run side by side (100: the paper's 100 episodes in one round; the round lasts as long
                           # as its longest episode, and per-env cost falls with N on 2 cores: benchmarks/train.py)
seed: 12345                # scene seed (same scenes for every controller)
# torch intra-op threads of a fresh evaluation (null: torch's default, one per core).  Pass 1 beside a training: alone
# on 2 cores 1 and 2 threads roll a door checkpoint out at the same rate (100 envs), beside a busy core 2 threads run
# at half the rate and beside a 2-worker training at 1/24 (benchmarks/evaluate.py, BENCHMARKS.md).  A count given here
# is part of the result cache's key (it changes the floating-point rounding, so the episodes differ in detail); null
# reads the shipped caches
torch_threads: null
split_collisions: false    # Table I: also the collisions per 100 episodes by kind (obstacle, environment, task_object, self)
gif: false                 # also write a short rollout gif per controller (needs OpenGL; skipped cleanly without)
gif_steps: 60
# The obstacle scene (envs.scene_spec.SceneSpec); the defaults are the paper's: 2 static spheres of radius 5 cm in
# each task's own sampling volume, with its own clearances.  A scene other than the paper's is cached apart.
scene:
  spheres: 2               # sphere slots per env
  radius: 0.05             # m, or a range [low, high]: each slot's radius drawn once (radius_seed) when the model is built
  radius_seed: 0
  volume: null             # [[x0, y0, z0], [x1, y1, z1]] box of the centres, m (door, block: world; traj: base frame); null: the task's
  clearance: null          # m between a sphere and the task's keep-out volumes (table, arm at home, other spheres, door); null: the task's
  motion: static           # static | constant | sinusoidal
  speed: 0.05              # m/s (constant)
  amplitude: 0.05          # m (sinusoidal: c0 + amplitude · sin(2π · frequency · t) · direction)
  frequency: 0.5           # Hz (sinusoidal)
  direction: null          # [x, y, z] of the motion; null: a random direction per sphere and episode
  max_speed: 0.5           # m/s: the bound on a moving sphere's speed
