"""The training / evaluation env of a config: task env → controller → agent rate → observation normalisation.

``make_env(cfg, num_envs, seed)`` builds, for ``cfg.task``, ``cfg.controller`` and the arm ``cfg.robot``::

    TransformedEnv(TaskEnv(N, robot, max_ticks = episode_steps · ticks, ticks_per_agent_step = ticks, seed),
                   Compose(Controller, AgentRateTransform(ticks),           # rmp_torch.transforms.controlled_env
                           FiniteVecNorm("observation"), ClipTransform(±clip),  # the MuJoCo PPO recipe's obs norm
                           RewardSum(), StepCounter()))

``Controller`` is ``controller.kind``'s transform: ``VICESTransform``, ``RMPVICESTransform`` or, for
``inverse_dynamics`` (controller ``rmp_vices_metric_grad``), ``rmp_torch.transforms.InverseDynamicsTransform``
(the agent's action is a joint acceleration, held over the agent step by ``AgentRateTransform``).

One env step is one **agent** step (``ticks`` control ticks of 2 ms · ``substeps``); ``"observation"`` is
normalised (running mean / std, clipped), ``"episode_reward"`` is the running return of the episode.
Only ``"observation"``: the ``("robot", …)`` and ``("obstacles", …)`` entries stay raw (SI units, world frame),
which the structured actor's RMP tree reads.
The normalisation statistics are state of the env: :func:`obs_norm` finds the transform so the trainer can
checkpoint it (``state_dict``) and the evaluation can load and freeze it.
"""

from __future__ import annotations

import os
import warnings

os.environ.setdefault("RL_WARNINGS", "0")  # torchrl's C++ extension does not load on torch 2.13 (docs/modelling.md, Tool notes)

import torch  # noqa: E402
from omegaconf import DictConfig, OmegaConf  # noqa: E402
from tensordict import TensorDictBase  # noqa: E402
from torchrl.envs import ClipTransform, RewardSum, StepCounter, TransformedEnv, VecNormV2  # noqa: E402

import envs  # noqa: E402
from envs.scene_spec import SceneSpec  # noqa: E402
from rmp_torch.robots import robot_by_name  # noqa: E402
from rmp_torch.transforms import InverseDynamicsTransform, controlled_env  # noqa: E402
from trainers.config import INVERSE_DYNAMICS, controller_kind, pin_tree_options, robot_name  # noqa: E402


class FiniteVecNorm(VecNormV2):
    """``VecNormV2`` whose scale stays finite when an observation component is constant.

    TorchRL 0.15 keeps running float32 moments ``loc = E[x]`` and ``var = E[x²]`` and scales by
    ``sqrt(var − loc²)``, clamped below at ``eps``.  For a constant component the difference is a rounding error,
    and when it rounds below zero the square root is NaN (the clamp keeps NaN), so every normalised observation
    and then every action is NaN.  It happened at batch 262 of a door run whose door never opened: the handle
    position (observation 13–15) is constant then (``results/b367_hand/door/rmp_vices/seed1``, RESULTS.md).
    Here the second moment is floored at ``loc²`` first, so such a component gets the ``eps`` scale.
    Components whose moments are consistent normalise exactly as ``VecNormV2``'s (``tests/test_trainer.py``).
    """

    def _norm(self, data: TensorDictBase, loc: TensorDictBase, var: TensorDictBase, count: TensorDictBase) -> TensorDictBase:
        var = var.apply(lambda second, mean: torch.maximum(second, mean.pow(2)), loc)
        return super()._norm(data, loc, var, count)


def make_env(
    cfg: DictConfig,
    num_envs: int,
    seed: int,
    *,
    eval_obstacles: bool = False,
    episode_steps: int | None = None,
    scene: SceneSpec | None = None,
    backend: str | None = None,
) -> TransformedEnv:
    """The agent-rate env of ``cfg`` (see the module docstring) with ``num_envs`` simulations seeded by ``seed``.

    ``eval_obstacles`` selects the evaluation scenes (random spheres; the paper's: 2 of radius 5 cm); ``episode_steps``
    overrides ``cfg.env.episode_steps`` (agent steps per episode); ``scene`` (:class:`envs.scene_spec.SceneSpec`) sets
    the obstacle spheres (default: the task's ``env_kwargs``, else :data:`envs.scene_spec.PAPER_SCENE`); ``backend``
    overrides ``cfg.env.backend`` (``"mujoco"``: the task's C env; ``"warp"``: its MuJoCo Warp twin on
    ``cfg.env.sim_device``, else ``cfg.device``; both have the same specs, so a spec-only env may take the C one).
    """
    ticks = int(cfg.env.ticks)
    steps = int(episode_steps if episode_steps is not None else cfg.env.episode_steps)
    env_class = getattr(envs, cfg.task.env_class)
    env_kwargs = OmegaConf.to_container(cfg.task.env_kwargs, resolve=True)
    if scene is not None:
        env_kwargs["scene"] = scene
    if (backend or cfg.env.get("backend", "mujoco")) == "warp":
        env_class = warp_env_class(cfg.task.env_class)
        env_kwargs["device"] = cfg.env.get("sim_device", None) or cfg.get("device", "cpu")
    base = env_class(
        num_envs,
        eval_obstacles=eval_obstacles,
        substeps=int(cfg.env.substeps),
        max_ticks=steps * ticks,
        ticks_per_agent_step=ticks,
        seed=int(seed),
        robot=robot_by_name(robot_name(cfg)),
        **env_kwargs,
    )
    cfg = pin_tree_options(cfg)  # the task's tree options under the controller's (a no-op for a pinned run config)
    kind, kwargs = controller_kind(cfg), OmegaConf.to_container(cfg.controller.kwargs, resolve=True)
    if kind == INVERSE_DYNAMICS:  # not one of controlled_env's names: pass the transform itself
        env = controlled_env(base, InverseDynamicsTransform(base.robot, **kwargs), ticks=ticks)
    else:
        if kind == "rmp_vices" and cfg.env.get("compile_tree", False):  # old configs have no such key: eager
            kwargs.setdefault("compile_tree", True)
        env = controlled_env(base, kind, ticks=ticks, **kwargs)
    # One set of statistics for all N envs (reduce_batch_dims), so a checkpoint's statistics fit an eval env of
    # any size; torchrl calls batched containers "experimental" here, the update is the exact batched one.
    warnings.filterwarnings("ignore", message="Support of (VecNormV2|FiniteVecNorm) for containers with non-empty batch-size")
    env.append_transform(
        FiniteVecNorm(in_keys=["observation"], decay=float(cfg.obs_norm.decay), eps=float(cfg.obs_norm.eps), reduce_batch_dims=True)
    )
    env.append_transform(ClipTransform(in_keys=["observation"], low=-float(cfg.obs_norm.clip), high=float(cfg.obs_norm.clip)))
    env.append_transform(RewardSum())
    env.append_transform(StepCounter())
    return env


def warp_env_class(env_class: str) -> type:
    """The MuJoCo Warp twin of C env class ``env_class`` (imported here: the ``warp`` extra is optional)."""
    try:
        from envs.warp_block import WarpBlockEnv
        from envs.warp_door import WarpDoorEnv
        from envs.warp_traj import WarpTrajFollowEnv
    except ImportError as err:
        raise ImportError("'env.backend=warp' needs MuJoCo Warp: pip install -e \".[warp]\"") from err
    twins = {"TrajFollowEnv": WarpTrajFollowEnv, "DoorEnv": WarpDoorEnv, "BlockEnv": WarpBlockEnv}
    if env_class not in twins:
        raise ValueError(f"'env.backend=warp' has no twin of {env_class!r}; it runs {sorted(twins)}")
    return twins[env_class]


def obs_norm(env: TransformedEnv) -> VecNormV2:
    """The env's observation-normalisation transform."""
    for transform in env.transform:
        if isinstance(transform, VecNormV2):
            return transform
    raise LookupError("the env has no VecNormV2 transform (was it built by trainers.environment.make_env?)")
