"""Evaluate a trained RMP-VICES checkpoint with different tree options at deployment (no retraining).

The RMP tree is modular: its safety leaves can be changed under a trained policy.  This runs the paper's
evaluation protocol (``trainers.evaluate.evaluate_checkpoint``: 100 episodes, 2 random spheres, the same
scenes as ``rmp-vices evaluate``) on ``--checkpoint`` with ``--tree-options`` merged (per top-level option) over
the tree the run was trained with (its pinned ``controller.kwargs.tree_options``, or
``trainers.config.LEGACY_TREE_OPTIONS`` for a run saved before pinning).  ``posture`` set to ``"home"`` in a
``damping`` option is replaced by the robot's home posture.

    python scripts/eval_tree_variant.py --checkpoint results/b160_nu_b0/door/rmp_vices/seed0 \\
        --tree-options '{"damping": {"damping": 6.32, "stiffness": 10, "weight": 0.1, "posture": "home"}}'

Prints one JSON line: the variant, reward mean / std, collisions and joint-limit events (per the episodes run).
"""

from __future__ import annotations

import argparse
import json
import os

os.environ.setdefault("RL_WARNINGS", "0")

from rmp_torch.robots import jaco2  # noqa: E402
from trainers.config import ConfigError  # noqa: E402
from trainers.evaluate import evaluate_checkpoint  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--checkpoint", required=True, help="a run directory or checkpoint file of an rmp_vices run")
    parser.add_argument("--tree-options", required=True, help="JSON: build_rmp_vices_tree options over the run's own")
    parser.add_argument("--episodes", type=int, default=100)
    parser.add_argument("--num-envs", type=int, default=100)
    parser.add_argument("--seed", type=int, default=12345, help="scene seed (rmp-vices evaluate's default)")
    args = parser.parse_args()
    options = json.loads(args.tree_options)
    damping = options.get("damping", {})
    if damping.get("posture") == "home":
        damping["posture"] = [float(x) for x in jaco2().home]
    try:
        result = evaluate_checkpoint(args.checkpoint, episodes=args.episodes, num_envs=args.num_envs, seed=args.seed, tree_options=options)
    except ConfigError as error:
        raise SystemExit(f"--tree-options / --checkpoint: {error}") from None
    print(
        json.dumps(
            {
                "checkpoint": args.checkpoint,
                "tree_options": json.loads(args.tree_options),
                "variant": result.variant,
                "episodes": len(result.rewards),
                "reward_mean": round(float(result.rewards.mean()), 1),
                "reward_std": round(float(result.rewards.std()), 1),
                "collisions": int(result.collisions.sum()),
                "joint_limits": int(result.joint_limits.sum()),
                "collision_force_mean": round(float(result.forces.mean()), 2) if result.forces.size else 0.0,
            }
        )
    )


if __name__ == "__main__":
    main()
