"""The evaluation protocol's episodes of one checkpoint, step by step, for the diagnostic scripts.

:func:`protocol_rollout` runs a checkpoint's deterministic policy on the protocol's env and episode seeds
(``trainers.evaluate``) and hands each agent step's base env to the caller, which records what it measures;
:func:`report_checkpoints` is the scripts' command line: a summary per checkpoint, then one JSON line.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
from collections.abc import Callable, Iterator
from typing import Any

import numpy as np
import torch
from torchrl.envs.utils import ExplorationType, set_exploration_type

from envs.scene_spec import PAPER_SCENE, SceneSpec
from trainers.checkpoint import load_checkpoint
from trainers.evaluate import load_policy, protocol_env, seed_protocol_episodes


def protocol_rollout(path: str, episodes: int, seed: int = 12345, scene: SceneSpec = PAPER_SCENE) -> Iterator[tuple[int, Any, np.ndarray]]:
    """Yield ``(t, base_env, running)`` once after the reset (``t = -1``) and after every agent step ``t``.

    ``scene``: the evaluation scenes' obstacle spheres (default the protocol's: the paper's 2 spheres of 5 cm); with
    ``SceneSpec(spheres=0)`` the same episodes (start poses, tasks) without obstacles, as in training.

    ``running [E]`` (bool) marks the episodes still alive *during* step ``t`` (an episode that ends at ``t`` is
    running there and not after); an ended episode's env is reset by the next step, so a caller keeps its last
    values.  Stops after the episode length (the run's ``env.episode_steps``) or when every episode has ended.
    """
    state = load_checkpoint(path)
    cfg, actor = load_policy(state)
    steps = int(cfg.env.episode_steps)
    env = protocol_env(cfg, state, episodes, steps, scene=scene)
    base = env.base_env
    seed_protocol_episodes(env, seed, 0)
    try:
        with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
            td = env.reset()
            running = np.ones(episodes, dtype=bool)
            yield -1, base, running.copy()
            for t in range(steps):
                td = env.step(actor(td))
                yield t, base, running.copy()
                running &= ~td.get(("next", "done"))[:, 0].numpy()
                td = td.get("next")
                if not running.any():
                    break
    finally:
        env.close()


def report_checkpoints(
    description: str,
    summarise_checkpoint: Callable[[str, int, SceneSpec], dict],
    default_episodes: int,
    extra: dict | None = None,
) -> None:
    """Parse ``checkpoints… [--episodes N] [--spheres S]``, print ``summarise_checkpoint(path, N, scene)`` per
    checkpoint (``scene``: the protocol's, or its first ``S`` spheres), then one JSON line with ``extra``'s entries,
    the scene's sphere count and all of them."""
    parser = argparse.ArgumentParser(description=description)
    parser.add_argument("checkpoints", nargs="+")
    parser.add_argument("--episodes", type=int, default=default_episodes)
    parser.add_argument(
        "--spheres", type=int, default=PAPER_SCENE.spheres, help="obstacle spheres per scene (0: the scenes as in training)"
    )
    args = parser.parse_args()
    scene = dataclasses.replace(PAPER_SCENE, spheres=args.spheres)
    report: dict[str, object] = {**(extra or {}), "spheres": scene.spheres}
    for path in args.checkpoints:
        summary = summarise_checkpoint(path, args.episodes, scene)
        print(path, summary)
        report[path] = summary
    print(json.dumps(report))
