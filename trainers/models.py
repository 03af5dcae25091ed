"""PPO actor and critic: MLPs of ``cfg.model.hidden`` tanh units (paper: 2 × 64) on the normalised observation.

As in TorchRL's MuJoCo PPO recipe (pytorch/rl, sota-implementations/ppo/utils_mujoco.py): orthogonal
weights (gain 1.0 for the actor, 0.01 for the critic), zero biases, a state-independent log-std
(``AddStateIndependentNormalScale``) and a ``TanhNormal`` on the action spec's box ([−1, 1]^12 for the
VICES action) with ``tanh_loc=False``.  The deterministic action (evaluation) is the TanhNormal's
``deterministic_sample`` — ``tanh`` of the Gaussian's mean — since the TanhNormal has no analytic mode.

:func:`build_actor` picks the actor of a config: this MLP actor, or for ``controller.kind: inverse_dynamics``
(``rmp_vices_metric_grad``) the structured actor of trainers/structured.py — the same 2 × 64 tanh trunk
(``model.hidden``, ``model.actor_init_gain``, ``model.scale_lb``) feeding the RMP-VICES tree inside the policy,
a Normal over the joint acceleration; its other options are ``controller.policy``.  The deterministic action
is then the Normal's mean, the tree's ``q̈``.
"""

from __future__ import annotations

import torch
from omegaconf import DictConfig, OmegaConf
from tensordict.nn import AddStateIndependentNormalScale, TensorDictModule
from torchrl.data import Composite
from torchrl.envs import EnvBase, ExplorationType
from torchrl.modules import MLP, ProbabilisticActor, TanhNormal, ValueOperator

from trainers.config import INVERSE_DYNAMICS, controller_kind, pin_tree_options
from trainers.structured import StructuredRMPPolicy, make_structured_actor


def _mlp(in_features: int, out_features: int, hidden: list[int], gain: float) -> MLP:
    mlp = MLP(in_features=in_features, out_features=out_features, num_cells=list(hidden), activation_class=torch.nn.Tanh)
    for layer in mlp.modules():
        if isinstance(layer, torch.nn.Linear):
            torch.nn.init.orthogonal_(layer.weight, gain)
            layer.bias.data.zero_()
    return mlp


def make_actor(obs_size: int, action_spec: Composite, model_cfg: DictConfig) -> ProbabilisticActor:
    """Stochastic policy ``"observation" [*B, obs_size]`` → ``"action" [*B, A]`` (+ ``loc``, ``scale``, ``action_log_prob``).

    ``action_spec`` is the env's ``full_action_spec_unbatched`` (a Composite with a Bounded ``"action"``).
    """
    box = action_spec["action"]
    size = box.shape[-1]
    net = torch.nn.Sequential(
        _mlp(obs_size, size, model_cfg.hidden, float(model_cfg.actor_init_gain)),
        AddStateIndependentNormalScale(size, scale_lb=float(model_cfg.scale_lb)),
    )
    return ProbabilisticActor(
        TensorDictModule(net, in_keys=["observation"], out_keys=["loc", "scale"]),
        in_keys=["loc", "scale"],
        spec=action_spec,
        distribution_class=TanhNormal,
        distribution_kwargs={"low": box.space.low, "high": box.space.high, "tanh_loc": False},
        return_log_prob=True,
        default_interaction_type=ExplorationType.RANDOM,
    )


def make_critic(obs_size: int, model_cfg: DictConfig) -> ValueOperator:
    """State value ``"observation" [*B, obs_size]`` → ``"state_value" [*B, 1]``."""
    return ValueOperator(_mlp(obs_size, 1, model_cfg.hidden, float(model_cfg.critic_init_gain)), in_keys=["observation"])


def build_actor(cfg: DictConfig, env: EnvBase) -> ProbabilisticActor:
    """The actor of a train config for ``env`` (an env of :func:`trainers.environment.make_env` for ``cfg``; only its
    specs and ``base_env.robot`` are read): :func:`make_actor`, or the structured actor for ``inverse_dynamics``.

    Both write ``"loc"``, ``"scale"``, ``"action"`` and ``"action_log_prob"``; their ``in_keys`` are what a PPO batch
    must keep (``["observation"]``, or :data:`trainers.structured.POLICY_IN_KEYS`).
    """
    obs_size = int(env.observation_spec["observation"].shape[-1])
    action_spec = env.full_action_spec_unbatched
    if controller_kind(cfg) != INVERSE_DYNAMICS:
        return make_actor(obs_size, action_spec, cfg.model)
    cfg = pin_tree_options(cfg)  # the task's tree options under the policy's (a no-op for a pinned run config)
    options = OmegaConf.to_container(cfg.controller.get("policy", None) or {}, resolve=True)
    policy = StructuredRMPPolicy(
        obs_size,
        env.base_env.robot,  # the env's own robot: the tree's kinematics must be the simulated arm's
        hidden=list(cfg.model.hidden),
        init_gain=float(cfg.model.actor_init_gain),
        scale_lb=float(cfg.model.scale_lb),
        **options,
    )
    return make_structured_actor(policy, action_spec)
