# RMP-VICES (paper §III): the RMP tree with collision and joint-limit leaves (rmp_torch.transforms.RMPVICESTransform).
name: rmp_vices
kwargs: {}                 # keyword arguments of the transform (e.g. tree_options)
