# Defaults of the main-job demonstration (python -m rmp_torch.demo); every key can be
# overridden on the command line as --key value.
batch: 1024            # random states evaluated in one batched tree call
dtype: float32         # float32 | float64
n_spheres: 4           # sphere obstacles per state (radius 4-10 cm, near the arm)
n_planes: 2            # table below the base, wall in front
control_point_density: 20.0   # spheres per metre of link capsule
seed: 0
repeats: 10            # timed repetitions of the batched call
rollout_seconds: 2.0   # closed-loop MuJoCo reach past a sphere (0 to skip)
