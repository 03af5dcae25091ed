"""Can the controllers open the door and push the block at all?  Scripted plans issued as VICES actions, through the envs.

``tests/test_door_block.py`` shows with a hand-written Jacobian-transpose controller on the raw MuJoCo
model that the door can be opened (hook the hand between the grip and the panel, then pull along the
hinge arc) and the block pushed (stand behind it, push along the line to the goal).  Here the same plans
go through the controller transforms the agent uses (one VICES action per agent step, maximum
stiffness), so a controller whose extra behaviours forbid the motion fails here instead of showing up
as a low trained reward.  This test shows that the paper's plane dampers (eq. 6
weighs every approaching control point at any distance) keep the hand out of the hook and the door shut
(0.03 rad), and the block nearly still (2.1 cm).  The default tree keeps them (a 5 cm range let trained
policies put the wrist on the table; RESULTS.md, "The plane dampers' range"), so its case is a strict
``xfail``: it documents the limitation and turns red when a tree change lifts it, to be made a plain pass
then.  With the plane dampers cut off at 5 cm both plans succeed.

Oracles: the door's hinge angle and the block's position read from MuJoCo, against the success angle of the
door reward and the block's start.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import pytest
import torch
from scripted_plans import block_push_line, hook_on_arc, smooth_step_targets
from tensordict import TensorDictBase
from torchrl.envs import TransformedEnv
from torchrl.envs.utils import step_mdp

from envs import door as D
from envs import workcell as W
from envs.block_env import BlockEnv
from envs.door_env import DoorEnv
from rmp_torch.controllers import POSITION_SCALE, ROTATION_SCALE
from rmp_torch.leaves import orientation_error
from rmp_torch.transforms import controlled_env

AGENT_DT = 0.05  # s: 5 control ticks of 10 ms (configs/train.yaml)


def door_waypoints() -> tuple[list[np.ndarray], list[float]]:
    """EE targets (m) and durations (s): reach over the hook, drop in, pull along the arc to 1.4 rad, hold."""
    pull = [hook_on_arc(a) for a in np.linspace(0.15, 1.4, 12)]
    targets = [W.BASE_POS + [0.40, -0.02, 0.30], hook_on_arc(0.0, 0.0) + [0, 0, 0.22], hook_on_arc(0.0, 0.0), *pull, pull[-1]]
    return targets, [0.8, 0.8, 0.8, *[0.5] * 12, 3.0]


def block_waypoints(start: np.ndarray, goal: np.ndarray) -> tuple[list[np.ndarray], list[float]]:
    """EE targets (m) and durations (s): over the stance behind the block, down, push to the goal, hold."""
    stance, end = block_push_line(start, goal)
    return [W.BASE_POS + [0.40, -0.02, 0.15], stance + [0, 0, 0.12], stance, end, end], [0.8, 1.0, 1.0, 3.0, 0.5]


def scripted_action(ee: np.ndarray, rot: np.ndarray, target: np.ndarray, target_rot: np.ndarray) -> np.ndarray:
    """The 12-D VICES action towards ``target`` (keeping ``target_rot``) at the highest stiffness."""
    rot_error = orientation_error(torch.as_tensor(rot), torch.as_tensor(target_rot)).numpy()  # VICES / paper eq. 4
    return np.concatenate([np.clip((target - ee) / POSITION_SCALE, -1, 1), np.clip(rot_error / ROTATION_SCALE, -1, 1), np.ones(6)])


def run_plan(
    env: TransformedEnv, td: TensorDictBase, plan: tuple[list[np.ndarray], list[float]], progress: Callable[[], float]
) -> tuple[float, bool, int, int]:
    """Issue the plan's actions (one env); ``(largest progress(), episode ended, collisions, joint-limit events)``."""
    target_rot = td.get(("robot", "ee_rotation"))[0].double().numpy()
    start = td.get(("robot", "ee_position"))[0].double().numpy()
    largest, ended, nxt = -np.inf, False, td
    with torch.no_grad():
        for target in smooth_step_targets(start, *plan, AGENT_DT):
            ee = td.get(("robot", "ee_position"))[0].double().numpy()
            rot = td.get(("robot", "ee_rotation"))[0].double().numpy()
            action = scripted_action(ee, rot, target, target_rot)
            td.set("action", torch.as_tensor(action, dtype=env.base_env.float_dtype)[None])
            td = env.step(td)
            nxt = td.get("next")
            largest = max(largest, progress())
            if bool(nxt.get("done")[0, 0]):  # success or a safety event
                ended = True
                break
            td = step_mdp(td)
    return largest, ended, int(nxt.get(("safety", "collision_count"))[0, 0]), int(nxt.get(("safety", "joint_limit_count"))[0, 0])


def make(env_class: type[DoorEnv] | type[BlockEnv], controller: str, **controller_kwargs) -> tuple[DoorEnv | BlockEnv, TransformedEnv]:
    base = env_class(1, seed=0, reset_noise=0.0, substeps=5, ticks_per_agent_step=5, max_ticks=400 * 5)
    return base, controlled_env(base, controller, ticks=5, **controller_kwargs)


def pull_the_door(controller: str, **controller_kwargs) -> tuple[float, bool, int, int]:
    """The door plan through ``controller``: ``(largest hinge angle rad, success, collisions, joint-limit events)``."""
    base, env = make(DoorEnv, controller, **controller_kwargs)
    largest, ended, *counts = run_plan(env, env.reset(), door_waypoints(), lambda: float(base.hinge_angle[0]))
    success = ended and bool(D.door_success(base.hinge_angle, base.hinge_velocity)[0])  # the episode ends on success
    env.close()
    return largest, success, *counts


def push_the_block(controller: str, **controller_kwargs) -> tuple[float, int, int]:
    """The block plan through ``controller``: ``(block-to-goal distance gained m, collisions, joint-limit events)``."""
    base, env = make(BlockEnv, controller, **controller_kwargs)
    td = env.reset()
    start, goal = base.block_start[0].copy(), base.goal_position[0].copy()
    d0 = float(np.linalg.norm(goal - start))
    gained, _, *counts = run_plan(env, td, block_waypoints(start, goal), lambda: d0 - float(np.linalg.norm(goal - base.block_position[0])))
    env.close()
    return gained, *counts


#: (controller, transform options): VICES, RMP-VICES with the default tree, with the plane dampers cut off at 5 cm,
#: and with the hand free of the door plane
CASES = [
    pytest.param("vices", {}, id="vices"),
    pytest.param(
        "rmp_vices",
        {},
        id="rmp_vices-default",
        marks=pytest.mark.xfail(strict=True, reason="the paper's plane dampers brake the arm near the door and table"),
    ),
    pytest.param("rmp_vices", {"tree_options": {"collision": {"cutoff": 0.05}}}, id="rmp_vices-plane-cutoff"),
    # the hand free of the door plane (the env allows its door contacts) and the planes within 10 cm: 1.14 rad
    # (the 10 cm cutoff alone: 0.71 rad; the hand alone under the paper's planes: 0.06 rad, RESULTS.md)
    pytest.param("rmp_vices", {"tree_options": {"collision": {"cutoff": 0.1}, "hand_geoms": ["hand_geom"]}}, id="rmp_vices-hand-free"),
]


@pytest.mark.parametrize(("controller", "options"), CASES)
def test_scripted_pull_opens_the_door_through_the_controller(controller: str, options: dict) -> None:
    largest, success, collisions, joint_limits = pull_the_door(controller, **options)
    assert (collisions, joint_limits) == (0, 0)
    assert largest >= D.DoorReward().open_angle, f"{controller}: the door opened to {largest:.3f} rad only"
    assert success


@pytest.mark.parametrize(("controller", "options"), CASES)
def test_scripted_push_moves_the_block_through_the_controller(controller: str, options: dict) -> None:
    gained, collisions, joint_limits = push_the_block(controller, **options)
    assert (collisions, joint_limits) == (0, 0)
    assert gained > 0.03, f"{controller}: the block came {gained * 100:.1f} cm closer to the goal only"
