# RMP-VICES with the metrics learned from PPO's gradient (issue 6 §2/§3, RMP²-style; trainers/structured.py).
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
  init_std: 1.0            # initial std of the Normal over q̈, rad/s² (state-independent, learned).  Untuned: on door
                           # (64 envs, batch 1) std 1 gave approx. KL 88 and clip fraction 0.95 per update (rmp_vices:
                           # 0.02, 0.26); std 3: 0.37, 0.64; std 10: 0.02, 0.22 but ~100 collisions per batch (the
                           # noise is added after the tree, so collision avoidance does not shape it)
  noise: isotropic         # placeholder, set below after the sweep
  metric_scale: 1.0
  tree_options: {}         # build_rmp_vices_tree options over rmp_torch.transforms.DEFAULT_TREE_OPTIONS
