"""MuJoCo tasks with the Jaco 2 as batched TorchRL environments (the environments issue builds them)."""
