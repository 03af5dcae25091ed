# VICES (Martín-Martín et al. 2019): operational-space impedance control (rmp_torch.transforms.VICESTransform).
name: vices
kwargs: {}                 # keyword arguments of the transform (e.g. null_stiffness)
