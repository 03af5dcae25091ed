# RMP-VICES with the metrics learned from PPO's gradient (RMP²-style; trainers/structured.py).
# The RMP tree moves from the env into the actor: the 2 x 64 tanh trunk (model.*) outputs the 12-D VICES command
# and the 13 metric parameters (neutral at 0: the paper's identity metrics), the tree inside the policy resolves
# them with the raw robot state and scene into the mean joint acceleration q̈, and the agent samples q̈ from a
# Normal around it.  The env turns q̈ into torques tau = M q̈ + b at every control tick of the agent step
# (InverseDynamicsTransform + AgentRateTransform).  PPO re-scores the stored q̈ through the tree, so the metric
# head gets the policy gradient (rmp_vices_metric_action only learns the metric as a black-box action).
# Cost: the loss runs the tree forward and backward on every mini-batch (BENCHMARKS.md, "Structured actor").
name: rmp_vices_metric_grad
kind: inverse_dynamics     # the env transform: trainers.structured.InverseDynamicsTransform (action = q̈, rad/s²)
kwargs: {}                 # InverseDynamicsTransform options (action_key, robot_key)
policy:                    # trainers.structured.StructuredRMPPolicy options; hidden, init gain and std bound are model.*
  # Exploration (trainers/structured.py, "Exploration noise"): 'isotropic' adds N(0, σ²I) to the tree's q̈, after the
  # tree, so collision avoidance does not shape it; 'metric' gives the Normal the precision D⁻¹(I + M/m0)D⁻¹ (M the
  # tree's root metric at that state, D = diag(σ)): at most σ in every direction, little along what the leaves weight
  # (obstacles, joint limits, the attractors).  Measured on door (64 envs, 8 batches of 4096 frames, lr annealed over
  # those 8; seed 0 / seed 1): approx. KL and clip fraction of batch 1, and the worst KL over the 8 batches;
  # collisions per batch, mean over the 8:
  #   isotropic σ 3:       KL 0.19 / 4.9,  worst 0.23 / 12;   clip 0.62 / 0.85;  collisions 22 / 21
  #   isotropic σ 10:      KL 0.03,        worst 0.06;        clip 0.25;         collisions 92        (seed 0 only)
  #   metric σ 3, m0 1:    KL 0.67,        worst 8.8;         clip 0.66;         collisions 9         (seed 0 only)
  #   metric σ 6, m0 1:    KL 0.06 / 0.07, worst 0.06 / 4.4;  clip 0.44 / 0.46;  collisions 18 / 13
  #   metric σ 10, m0 0.3: KL 0.05 / 0.14, worst 0.05 / 0.14; clip 0.44 / 0.48;  collisions 16 / 9
  #   metric σ 10, m0 0.5: KL 0.05 / 1.1,  worst 0.05 / 1.1;  clip 0.42 / 0.73;  collisions 19 / 6
  #   metric σ 10, m0 1:   KL 0.04 / 0.04, worst 0.04 / 0.05; clip 0.41 / 0.35;  collisions 26 / 13
  #   metric σ 10, m0 10:  KL 0.03,        worst 0.03;        clip 0.27;         collisions 45        (seed 0 only)
  # (fixed-metric rmp_vices: 0-1 collisions per batch).  Default: metric, σ 10, m0 1: of the settings run on both seeds
  # the only one with approx. KL < 0.1 in every batch (clip fraction 0.41 / 0.35 in batch 1, 0.24 / 0.23 mean), with
  # ~5x fewer collisions than isotropic σ 10; a smaller σ or m0 cuts the collisions further but the KL spikes (the noise
  # gets too narrow, along heavily weighted directions, for how far PPO moves the mean there).  Time per batch ~10-12 s
  # for every setting (2 busy cores): the 7 x 7 Cholesky is negligible next to the tree.
  init_std: 10.0           # σ: initial std of the Normal over q̈, rad/s² (learned, state-independent; 'metric': a bound)
  noise: metric            # isotropic | metric
  metric_scale: 1.0        # m0 of 'metric' (root-metric units): an eigenvalue m0 of M halves the variance (isotropic σ)
  tree_options: {}         # build_rmp_vices_tree options over rmp_torch.transforms.DEFAULT_TREE_OPTIONS
