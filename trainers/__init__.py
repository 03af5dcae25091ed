"""TorchRL PPO training and evaluation (the training issue builds them)."""
