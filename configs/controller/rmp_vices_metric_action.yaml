# RMP-VICES with the metric in the agent's action (RMP²-style): the 12-D VICES command plus
# Cholesky factors of the position and orientation attractor metrics (6 + 6) and a collision-metric scale
# (1), 25-D in [-1, 1]; all-zero metric parameters are the paper's identity metrics (rmp_torch/metric.py).
name: rmp_vices_metric_action
kind: rmp_vices            # the transform: rmp_torch.transforms.RMPVICESTransform
kwargs:
  learn_metric: true
