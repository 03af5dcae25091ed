"""PPO actor cost with the RMP tree inside the actor (trainers/structured.py) against the plain MLP actor.

What is timed is the actor's share of one PPO mini-batch update: ``actor.get_dist(batch).log_prob(action)``
summed, then ``backward()`` (ClipPPOLoss re-scores the stored actions exactly so), per sample, for

* ``mlp`` — trainers/models.py's actor (2 × 64 tanh MLP → TanhNormal over the 12-D VICES action);
* ``structured`` — the 2 × 64 tanh trunk with VICES and metric heads, the RMP-VICES tree with learned metrics
  (33 control points × 2 spheres + 1 plane, joint limits, joint damping; the TrajFollowEnv scene) → Normal
  over ``q̈``; the gradient flows through the tree into the metric head;
* ``structured_metric_noise`` — the same with the trainer's default exploration for ``rmp_vices_metric_grad``
  (``noise: metric``: a full-covariance Normal shaped by the tree's root metric, ``init_std`` 10).

Batches are synthetic but valid: joint states, EE poses and obstacles from :func:`rmp_torch.scenes.random_context`
(2 spheres, 1 plane, as TrajFollowEnv), a normal observation of the env's size (29), actions sampled from each
actor beforehand.  float32 (the training dtype), 1 torch thread (the trainer's setting on a shared machine);
both actors alternate within each repeat; best and median of the repeats are kept.

    python benchmarks/metric.py [--quick] [--sizes 256,1024,4096] [--repeats 5]

Last line: JSON with ``grad_actor_over_mlp_b{B}`` (structured / mlp time ratio), ``grad_actor_metric_noise_over_mlp_b{B}``,
the same from process CPU time (``_cpu``: robust when other jobs share the cores), ``{kind}_fwd_bwd_us_per_sample_b{B}``
(best; ``_median`` too) and ``sizes``; ``--quick`` (< 60 s) runs B = 4096 only, with 2 repeats (``"quick": true``).
"""

from __future__ import annotations

import argparse
import json
import os
import platform

os.environ.setdefault("RL_WARNINGS", "0")

import torch  # noqa: E402
from omegaconf import OmegaConf  # noqa: E402
from tensordict import TensorDict  # noqa: E402
from timing import Interleaved, wall_and_cpu  # noqa: E402
from torchrl.data import Bounded, Composite, Unbounded  # noqa: E402
from torchrl.envs.utils import ExplorationType, set_exploration_type  # noqa: E402

from rmp_torch.controllers import ee_kinematics  # noqa: E402
from rmp_torch.robots import jaco2  # noqa: E402
from rmp_torch.scenes import random_context  # noqa: E402
from trainers.models import make_actor  # noqa: E402
from trainers.structured import StructuredRMPPolicy, make_structured_actor  # noqa: E402

OBS_SIZE = 29  # TrajFollowEnv's observation
KINDS = ("mlp", "structured", "structured_metric_noise")


def make_batch(robot, batch: int, seed: int = 0) -> TensorDict:
    """``[B]`` tensordict with ``"observation"``, ``("robot", …)`` and ``("obstacles", …)`` (float32)."""
    gen = torch.Generator().manual_seed(seed)
    q, qd, ctx = random_context(robot, batch, gen, torch.float64, n_spheres=2, n_planes=1)
    ee = ee_kinematics(robot, q, qd, ctx["base_position"], ctx["base_rotation"])
    robot_td = {
        "q": q,
        "qd": qd,
        "ee_position": ee["ee_position"],
        "ee_rotation": ee["ee_rotation"],
        "base_position": ctx["base_position"],
        "base_rotation": ctx["base_rotation"],
    }
    obstacles = {k: ctx[k] for k in ("sphere_centers", "sphere_radii", "sphere_mask", "plane_points", "plane_normals", "plane_mask")}
    td = TensorDict(
        {"observation": torch.randn(batch, OBS_SIZE, generator=gen, dtype=torch.float64), "robot": robot_td, "obstacles": obstacles},
        batch_size=[batch],
    )
    return td.float()


def make_actors(robot) -> dict[str, torch.nn.Module]:
    torch.manual_seed(0)
    model_cfg = OmegaConf.create({"hidden": [64, 64], "actor_init_gain": 1.0, "scale_lb": 1e-8})
    mlp = make_actor(OBS_SIZE, Composite(action=Bounded(-1.0, 1.0, shape=(12,))), model_cfg)
    spec = Composite(action=Unbounded(shape=(robot.dof,)))
    structured = make_structured_actor(StructuredRMPPolicy(OBS_SIZE, robot), spec)
    metric_noise = make_structured_actor(StructuredRMPPolicy(OBS_SIZE, robot, noise="metric", init_std=10.0), spec)
    return {"mlp": mlp, "structured": structured, "structured_metric_noise": metric_noise}


def fwd_bwd(actor: torch.nn.Module, td: TensorDict) -> tuple[float, float]:
    """Wall and process-CPU seconds for ``get_dist → log_prob(stored action).sum() → backward`` on ``td``."""
    actor.zero_grad(set_to_none=True)
    return wall_and_cpu(lambda: actor.get_dist(td).log_prob(td["action"]).sum().backward())


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quick", action="store_true", help="B = 4096 only, 2 repeats (< 60 s)")
    parser.add_argument("--sizes", default="256,1024,4096")
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    if args.quick:
        args.sizes, args.repeats = "4096", 2
    torch.set_num_threads(1)
    robot = jaco2()
    actors = make_actors(robot)
    sizes = [int(s) for s in args.sizes.split(",")]
    out: dict[str, object] = {}
    for b in sizes:
        base = make_batch(robot, b)
        batches = {}
        for kind, actor in actors.items():
            with torch.no_grad(), set_exploration_type(ExplorationType.RANDOM):
                batches[kind] = actor(base.clone()).exclude("loc", "scale", "action_log_prob", "rmp_metric")  # stored actions
            fwd_bwd(actor, batches[kind])  # warm-up
        timings = Interleaved(KINDS)
        for _ in range(args.repeats):
            for kind in KINDS:
                timings.add(kind, *fwd_bwd(actors[kind], batches[kind]))
        best, median, best_cpu = timings.best(), timings.median(), timings.best_cpu()
        for kind in KINDS:
            out[f"{kind}_fwd_bwd_us_per_sample_b{b}"] = round(1e6 * best[kind] / b, 2)
            out[f"{kind}_fwd_bwd_us_per_sample_b{b}_median"] = round(1e6 * median[kind] / b, 2)
        out[f"grad_actor_over_mlp_b{b}"] = round(best["structured"] / best["mlp"], 1)
        out[f"grad_actor_metric_noise_over_mlp_b{b}"] = round(best["structured_metric_noise"] / best["mlp"], 1)
        out[f"grad_actor_over_mlp_b{b}_cpu"] = round(best_cpu["structured"] / best_cpu["mlp"], 1)
        out[f"grad_actor_metric_noise_over_mlp_b{b}_cpu"] = round(best_cpu["structured_metric_noise"] / best_cpu["mlp"], 1)
        print(
            f"B={b:5d}  fwd+bwd s  mlp {best['mlp']:.4f}  structured {best['structured']:.4f}  metric noise"
            f" {best['structured_metric_noise']:.4f}  (ratio {out[f'grad_actor_over_mlp_b{b}']},"
            f" {out[f'grad_actor_metric_noise_over_mlp_b{b}']}; CPU {out[f'grad_actor_over_mlp_b{b}_cpu']})",
            flush=True,
        )
    out["sizes"] = sizes
    out["repeats"] = args.repeats
    out["quick"] = bool(args.quick)
    out["dtype"] = "float32"
    out["machine"] = platform.processor() or platform.machine()
    out["torch_threads"] = torch.get_num_threads()
    print(json.dumps(out))


if __name__ == "__main__":
    main()
