"""TorchRL PPO training and evaluation of VICES / RMP-VICES agents (the ``rmp-vices`` command).

* :mod:`trainers.config` — hydra configs (``configs/``) composed without run dirs, and their validation;
* :mod:`trainers.environment` — the agent-rate env of a config (task env, controller, observation norm);
* :mod:`trainers.models` — PPO actor (TanhNormal, or the structured actor of :mod:`trainers.structured`) and critic, 2 × 64 tanh;
* :mod:`trainers.ppo` — the training loop (``Collector``, ``GAE``, ``ClipPPOLoss``), checkpoints, exact resume;
* :mod:`trainers.metrics` — per-batch reward and safety metrics; :mod:`trainers.logs` — loggers and CSV logs;
* :mod:`trainers.evaluate` — the paper's evaluation protocol and Table I; :mod:`trainers.plots` — Fig. 4 and 5;
* :mod:`trainers.cli` — ``rmp-vices train …`` / ``rmp-vices evaluate …`` (also ``python -m trainers``).
"""

# First, before torchrl can import mujoco: importing envs picks a headless OpenGL backend (MUJOCO_GL, envs/render.py),
# which mujoco reads once at its import; rollout gifs need it.
import envs  # noqa: F401
