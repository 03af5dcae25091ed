# Evaluation protocol of the paper (rmp-vices evaluate): per checkpoint, `episodes` episodes of its task
# with 2 random spheres of radius 5 cm (eval_obstacles=True), deterministic policy.  The scenes depend
# only on `seed`, so every controller meets the same scenes.
checkpoint: null           # a checkpoint file (.pt) or a run directory (its checkpoints/last.pt)
results_dir: results       # --all: every run found under this directory
all: false
out_dir: null              # where tables and figures go (default: {results_dir}/evaluation)
episodes: 100              # paper: 100 episodes per task
episode_steps: null        # agent steps per episode (default: the checkpoint's env.episode_steps)
num_envs: 100              # episodes run side by side (100: the paper's 100 episodes in one round; the round lasts as long
                           # as its longest episode, and per-env cost falls with N on 2 cores: benchmarks/train.py)
seed: 12345                # scene seed (same scenes for every controller)
split_collisions: false    # Table I: also the collisions per 100 episodes by kind (obstacle, environment, task_object, self)
gif: false                 # also write a short rollout gif per controller (needs OpenGL; skipped cleanly without)
gif_steps: 60
