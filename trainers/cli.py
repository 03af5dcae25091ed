"""The ``rmp-vices`` command (also ``python -m trainers``): ``train`` and ``evaluate`` sub-commands.

    rmp-vices train task=door controller=rmp_vices seed=3              # configs/train.yaml + overrides
    rmp-vices train task=traj collector.batches=20 env.num_envs=32
    rmp-vices train --print-config task=block                          # show the composed config, run nothing
    rmp-vices evaluate checkpoint=results/door/rmp_vices/seed3         # configs/evaluate.yaml + overrides
    rmp-vices evaluate --all results_dir=results                       # every table and figure from a results dir

Overrides are hydra's (``key=value``, ``group=option``), composed with hydra's compose API: no hydra run
directory is created.  A bad config fails before any work with a message naming the field (exit code 2).
"""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Sequence

os.environ.setdefault("RL_WARNINGS", "0")


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="rmp-vices", description="Train and evaluate VICES / RMP-VICES agents (TorchRL PPO).")
    sub = parser.add_subparsers(dest="command", required=True)
    train = sub.add_parser("train", help="PPO training (configs/train.yaml)")
    train.add_argument("--print-config", action="store_true", help="print the composed config and exit")
    train.add_argument("overrides", nargs="*", help="hydra overrides, e.g. task=door controller=vices seed=3")
    evaluate = sub.add_parser("evaluate", help="the paper's evaluation protocol (configs/evaluate.yaml)")
    evaluate.add_argument("--all", action="store_true", help="evaluate every run under results_dir and rebuild every figure and table")
    evaluate.add_argument("--print-config", action="store_true", help="print the composed config and exit")
    evaluate.add_argument("overrides", nargs="*", help="hydra overrides, e.g. checkpoint=results/traj/vices/seed0 episodes=100")
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point; returns the exit code."""
    args = _parser().parse_args(argv)
    from omegaconf import OmegaConf

    from trainers.checkpoint import CheckpointError
    from trainers.config import ConfigError, compose_config, validate_train_config

    try:
        if args.command == "train":
            cfg = compose_config("train", args.overrides)
            validate_train_config(cfg)
            if args.print_config:
                print(OmegaConf.to_yaml(cfg))
                return 0
            from trainers.ppo import train

            trainer = train(cfg)
            print(f"trained {trainer.state.batch} batches ({trainer.state.frames} frames); checkpoints in {trainer.dir / 'checkpoints'}")
            return 0
        overrides = list(args.overrides) + (["all=true"] if args.all else [])
        cfg = compose_config("evaluate", overrides)
        from trainers.evaluate import run_evaluation, validate_eval_config

        validate_eval_config(cfg)
        if args.print_config:
            print(OmegaConf.to_yaml(cfg))
            return 0
        outputs = run_evaluation(cfg)
        print(outputs["table_md"].read_text())
        for name, path in outputs.items():
            print(f"{name}: {path}")
        return 0
    except ConfigError as err:
        print(f"rmp-vices {args.command}: config error: {err}", file=sys.stderr)
        return 2
    except CheckpointError as err:
        print(f"rmp-vices {args.command}: checkpoint error: {err}", file=sys.stderr)
        return 2
    except RuntimeError as err:
        from trainers.ppo import NonFiniteTrainingError

        if not isinstance(err, NonFiniteTrainingError):
            raise
        print(f"rmp-vices {args.command}: training stopped: {err}", file=sys.stderr)
        return 3


if __name__ == "__main__":
    raise SystemExit(main())
