"""Per-batch training metrics from a collected batch ``[N, T]`` (N envs, T agent steps each).

Safety events are counted from the env's running per-episode counters: the events of one agent step are
``("next", "safety", "collision_count") − ("safety", "collision_count")`` (the root entry is the state
before the step, 0 after a reset), so an event is counted once at its onset even when the episode
goes on (termination switched off) and never twice across an auto-reset.  Contact forces are those of
the agent steps that had a collision (``collision_force``: the largest counted contact normal force
over the step's ticks, N).  Collisions by kind (``collisions_obstacle``, … of :data:`rmp_torch.schema.COLLISION_KINDS`)
come the same way from the env's ``("safety", "collision_kind_counts")``, when the batch holds them.
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase

from rmp_torch.schema import COLLISION_KINDS

#: Quantiles of the collision-force distribution logged per batch.
FORCE_QUANTILES = (0.5, 0.9, 0.99)


def _events(batch: TensorDictBase, name: str) -> torch.Tensor:
    after = batch.get(("next", "safety", name))
    before = batch.get(("safety", name))
    return (after - before).clamp_min(0)


def collision_forces(batch: TensorDictBase) -> torch.Tensor:
    """``[K]`` contact normal forces (N) of the ``K`` agent steps of ``batch`` with a collision."""
    hit = batch.get(("next", "safety", "collision"))
    return batch.get(("next", "safety", "collision_force"))[hit].float()


def force_stats(forces: torch.Tensor, prefix: str = "collision_force") -> dict[str, float]:
    """Mean, max and :data:`FORCE_QUANTILES` of ``forces [K]`` (N); zeros when ``K = 0``."""
    if forces.numel() == 0:
        return {f"{prefix}_mean": 0.0, f"{prefix}_max": 0.0, **{f"{prefix}_p{round(q * 100)}": 0.0 for q in FORCE_QUANTILES}}
    quantiles = torch.quantile(forces, torch.tensor(FORCE_QUANTILES, dtype=forces.dtype))
    stats = {f"{prefix}_mean": forces.mean().item(), f"{prefix}_max": forces.max().item()}
    stats.update({f"{prefix}_p{round(q * 100)}": v.item() for q, v in zip(FORCE_QUANTILES, quantiles)})
    return stats


def batch_metrics(batch: TensorDictBase) -> dict[str, float]:
    """Scalars of one collected batch (keys without the ``train/`` prefix).

    * ``reward`` — mean return of the episodes that ended in the batch (absent when none ended);
      ``episode_length`` their mean length (agent steps), ``episodes`` their number;
    * ``step_reward`` — mean reward per agent step;
    * ``collisions``, ``joint_limits`` — safety-event onsets in the batch; ``diverged`` — agent steps
      with a diverged (reset) simulation; ``collisions_{kind}`` — the collision onsets by kind (they add up to
      ``collisions``; only for a batch with ``("safety", "collision_kind_counts")``);
    * ``collision_force_{mean,max,p50,p90,p99}`` — contact forces of the colliding agent steps (N);
    * ``clipped_fraction`` — mean share of joint torques clipped to the actuator limits.
    """
    done = batch.get(("next", "done"))
    out: dict[str, float] = {"episodes": float(done.sum().item())}
    if bool(done.any()):
        out["reward"] = batch.get(("next", "episode_reward"))[done].mean().item()
        out["episode_length"] = batch.get(("next", "step_count"))[done].float().mean().item()
    out["step_reward"] = batch.get(("next", "reward")).mean().item()
    out["collisions"] = float(_events(batch, "collision_count").sum().item())
    out["joint_limits"] = float(_events(batch, "joint_limit_count").sum().item())
    out["diverged"] = float(batch.get(("next", "safety", "diverged")).sum().item())
    if ("safety", "collision_kind_counts") in batch.keys(True, True):
        by_kind = _events(batch, "collision_kind_counts").reshape(-1, len(COLLISION_KINDS)).sum(0)
        out.update({f"collisions_{kind}": float(count) for kind, count in zip(COLLISION_KINDS, by_kind.tolist())})
    out.update(force_stats(collision_forces(batch)))
    clipped = batch.get(("next", "controller", "clipped_fraction"), None)
    if clipped is not None:
        out["clipped_fraction"] = clipped.mean().item()
    return out
