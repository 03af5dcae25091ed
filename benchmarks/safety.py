"""Scripted safety demonstration: VICES vs RMP-VICES on the same scenes, no learning.

A scripted command stream drives both controller transforms (``rmp_torch.transforms``, agent rate
20 Hz, controller every control tick, ``--period`` ms): each agent step commands a straight-line ``Δp`` toward the current
target (clipped to the action's ±5 cm) at a fixed stiffness, ``Δr`` toward the target orientation
where the set has one, else 0.  Scene sets (``--scenes`` seeded scenes each, identical for both
controllers):

* ``traj`` / ``door`` / ``block`` — each task's evaluation variant (2 random spheres of radius 5 cm);
  targets: the next via point, the door handle, the block;
* ``reach_through`` — a reach from the start posture to a point in the via-point box with a sphere
  centred on the straight EE path, clear of the arm at the start (trajectory env, its own via points
  ignored);
* ``joint_limit`` — goal poses (position and orientation, MuJoCo FK) of postures with joint 4 at its
  limit or joint 6 0.3 rad past it (joint 2's limits coincide with floor contact for this floor-mounted
  arm, see :func:`joint_limit_goals`): tracking them exactly needs the joint inside the event margin.

Collisions and joint-limit events end an episode (the env defaults, as in the paper), so each scene
counts at most one of each.  ``nan_count`` counts non-finite entries in torques and outputs.

    python benchmarks/safety.py [--quick] [--scenes 100] [--steps 100] [--out DIR | --png PATH]

No figure is written unless asked: ``--out DIR`` writes ``DIR/safety_paths.png``, ``--png PATH`` that file.
The README's picture: ``python benchmarks/safety.py --sets reach_through --scenes 12 --steps 100 --out docs``.

Last line: JSON with ``collision_reduction`` and ``joint_limit_reduction`` (1 − RMP-VICES count /
VICES count, summed over all sets), ``nan_count`` and per-set counts.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from collections.abc import Callable

os.environ.setdefault("RL_WARNINGS", "0")

import mujoco  # noqa: E402
import numpy as np  # noqa: E402
import torch  # noqa: E402
from tensordict import TensorDictBase  # noqa: E402

from envs import BlockEnv, DoorEnv, JacoBatchedEnv, TrajFollowEnv, scene  # noqa: E402
from rmp_torch.transforms import controlled_env  # noqa: E402

SETS = ("traj", "door", "block", "reach_through", "joint_limit")
CONTROLLERS = ("vices", "rmp_vices")
#: joint-limit set: (0-based joint index, rad past its limit) — joint 4 at the limit, joint 6 0.3 past
JOINT_LIMIT_TARGETS = ((3, 0.0), (5, 0.3))
REACH_RADIUS = 0.05  # m, "goal reached" (the trajectory task's threshold)
DOOR_STANDOFF = 0.04  # m, door target in front of the handle


# ---------------------------------------------------------------------------------------------
# scene sets: (env, target function) built identically for both controllers
# ---------------------------------------------------------------------------------------------
def rotvec_between(rot: np.ndarray, goal: np.ndarray) -> np.ndarray:
    """World-frame axis-angle ``r`` with ``Exp(r) rot = goal``, ``[N, 3]`` (rot, goal ``[N, 3, 3]``)."""
    rel = goal @ np.swapaxes(rot, -1, -2)
    cos = np.clip((np.trace(rel, axis1=-2, axis2=-1) - 1.0) / 2.0, -1.0, 1.0)
    angle = np.arccos(cos)
    vee = np.stack([rel[:, 2, 1] - rel[:, 1, 2], rel[:, 0, 2] - rel[:, 2, 0], rel[:, 1, 0] - rel[:, 0, 1]], -1)
    sin = np.sin(angle)
    scale = np.where(sin > 1e-6, angle / (2.0 * np.maximum(sin, 1e-6)), 0.5)
    return vee * scale[:, None]


class SceneSet:
    """A batch of scenes: a base env with ``scenes`` envs and the per-step scripted target."""

    def __init__(self, name: str, env: JacoBatchedEnv, target: Callable[[], np.ndarray], goal_rotation: np.ndarray | None = None):
        self.name, self.env, self.target, self.goal_rotation = name, env, target, goal_rotation

    def reached(self) -> np.ndarray:
        """``[N]`` bool: the task's notion of success for this set, after the run."""
        env = self.env
        if self.name == "traj":
            return env.visited.all(axis=1)
        if self.name == "door":
            return env.hinge_angle > 0.2
        if self.name == "block":
            return np.linalg.norm(env.block_position - env.block_start, axis=1) > 0.05
        return self.min_distance < REACH_RADIUS


def make_set(name: str, scenes: int, seed: int, steps: int, period_ms: int = 10) -> SceneSet:
    """Scene set ``name`` for ``steps`` agent steps at a control period of ``period_ms`` (2 ms MuJoCo steps)."""
    ticks = round(50 / period_ms)
    common = {"num_envs": scenes, "seed": seed, "max_ticks": steps * ticks + 1, "substeps": period_ms // 2, "ticks_per_agent_step": ticks}
    if name == "traj":
        env = TrajFollowEnv(eval_obstacles=True, **common)
        rows = np.arange(scenes)
        return SceneSet(name, env, lambda: env.via_points[rows, np.minimum(env.current, env.via_points.shape[1] - 1)])
    if name == "door":
        env = DoorEnv(eval_obstacles=True, **common)
        # 4 cm in front of the handle along the panel's outward normal (plane slot 1): the hand comes to
        # grasp range instead of being pressed into the grip (where contact, not the controller, moves the wrist)
        return SceneSet(name, env, lambda: env.handle_position + DOOR_STANDOFF * env.plane_normals[:, 1])
    if name == "block":
        env = BlockEnv(eval_obstacles=True, **common)
        return SceneSet(name, env, lambda: env.block_position.copy())
    if name == "reach_through":
        env = TrajFollowEnv(**common)
        goals, centers = reach_through_scenes(env, scenes, seed)
        env.set_spheres(np.arange(scenes), centers, np.tile([1.0, 0.0], (scenes, 1)))
        return SceneSet(name, env, lambda: goals)
    if name == "joint_limit":
        env = TrajFollowEnv(**common)
        goals_p, goals_r = joint_limit_goals(env, scenes, seed)
        return SceneSet(name, env, lambda: goals_p, goals_r)
    raise ValueError(f"unknown set {name!r}; choose from {SETS}")


def reach_through_scenes(env: TrajFollowEnv, scenes: int, seed: int, clearance: float = 0.05) -> tuple[np.ndarray, np.ndarray]:
    """Goals ``[N, 3]`` in the via-point box ≥ 30 cm from the start EE, and sphere centres ``[N, 2, 3]`` (slot 1
    parked) on the straight start→goal segment, at 50–70 % of the way, with the sphere ≥ ``clearance`` from
    every robot geom at the start posture (``mj_geomDistance``) and ≥ 8 cm from the goal."""
    rng = np.random.default_rng(seed)
    model = env.model
    sphere_geom = model.geom(scene.obstacle_geom_name(0)).id
    robot_geoms = np.flatnonzero(env._robot_geoms)
    fromto = np.zeros(6)
    goals, centers = np.empty((scenes, 3)), np.tile(np.asarray(scene.PARKED_POSITION), (scenes, 2, 1))
    for i in range(scenes):
        data = env.datas[i]
        start = env.arm.ee_position[i].copy()
        placed = False
        while not placed:
            goal = env._to_world(rng.uniform(env.via_low, env.via_high)[None])[0]
            if np.linalg.norm(goal - start) < 0.3:
                continue
            for fraction in (0.5, 0.6, 0.7):
                center = start + fraction * (goal - start)
                if np.linalg.norm(goal - center) - scene.OBSTACLE_RADIUS < 0.08:
                    continue
                data.mocap_pos[env._sphere_mocap[0]] = center
                mujoco.mj_kinematics(model, data)
                gaps = [mujoco.mj_geomDistance(model, data, int(g), sphere_geom, 1.0, fromto) for g in robot_geoms]
                if min(gaps) >= clearance:
                    goals[i], centers[i, 0], placed = goal, center, True
                    break
        data.mocap_pos[env._sphere_mocap[0]] = scene.PARKED_POSITION
        mujoco.mj_forward(model, data)
    return goals, centers


def joint_limit_goals(env: JacoBatchedEnv, scenes: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """EE goal poses (MuJoCo FK) of postures ``home + U(±1 rad)`` with joint 4 at its nearer limit or joint 6
    0.3 rad past it (alternating), rejected while the posture (limits ignored) touches anything.

    Joint 2 is not used: with the base on the floor, its limits are where link 3 meets the floor (every
    such posture sampled collides), so a joint-2 event cannot happen before a collision.  Joint 4 past
    its limit folds the forearm into the upper arm, so its goal postures sit *at* the limit (inside the
    0.1 rad event margin); joint 6 (the wrist) has room beyond its limits.
    """
    robot, model = env.robot, env.model
    rng = np.random.default_rng(seed + 7)
    data = mujoco.MjData(model)
    site = model.site(robot.ee_site).id
    lower, upper = robot.joint_lower, robot.joint_upper
    home = np.asarray(robot.home)
    goals_p, goals_r = np.empty((scenes, 3)), np.empty((scenes, 3, 3))
    for i in range(scenes):
        j, past = JOINT_LIMIT_TARGETS[i % len(JOINT_LIMIT_TARGETS)]
        while True:
            q = home + rng.uniform(-1.0, 1.0, robot.dof)
            q[j] = lower[j] - past if rng.random() < 0.5 else upper[j] + past
            data.qpos[:] = env.datas[i].qpos
            data.qpos[: robot.dof] = q
            mujoco.mj_forward(model, data)
            touching = any(env._robot_geoms[c.geom1] or env._robot_geoms[c.geom2] for c in data.contact[: data.ncon])
            if not touching and data.site_xpos[site][2] > 0.1:
                break
        goals_p[i] = data.site_xpos[site]
        goals_r[i] = data.site_xmat[site].reshape(3, 3)
    return goals_p, goals_r


# ---------------------------------------------------------------------------------------------
# the scripted run
# ---------------------------------------------------------------------------------------------
def scripted_action(scene_set: SceneSet, stiffness: float) -> torch.Tensor:
    """``[N, 12]`` VICES action: Δp toward the target (±5 cm), Δr toward the goal rotation (±0.2 rad), fixed gains."""
    env = scene_set.env
    ee = env.arm.ee_position
    action = np.zeros((env.num_envs, 12))
    action[:, 0:3] = np.clip((scene_set.target() - ee) / 0.05, -1.0, 1.0)
    if scene_set.goal_rotation is not None:
        action[:, 3:6] = np.clip(rotvec_between(env.arm.ee_rotation, scene_set.goal_rotation) / 0.2, -1.0, 1.0)
    action[:, 6:12] = stiffness
    return torch.as_tensor(action, dtype=env.float_dtype)


def run_set(
    scene_set: SceneSet, controller: str, steps: int, stiffness: float, record_path: bool = False, tree_options: dict | None = None
) -> dict:
    """Run one scene set under one controller; per-scene outcome counts (each scene ends at its first event).

    ``tree_options``: ``build_rmp_vices_tree`` options over the defaults for RMP-VICES (``--tree-options``)."""
    base = scene_set.env
    env = controlled_env(base, controller, **({"tree_options": tree_options} if controller == "rmp_vices" and tree_options else {}))
    n = base.num_envs
    td: TensorDictBase = base.current_state()
    active = torch.ones(n, dtype=torch.bool)
    collisions = np.zeros(n, dtype=np.int64)
    joint_limits = np.zeros(n, dtype=np.int64)
    max_force = np.zeros(n)
    clipped = []
    nan_count = 0
    scene_set.min_distance = np.full(n, np.inf)
    path = []
    start = time.perf_counter()
    for _ in range(steps):
        action = scripted_action(scene_set, stiffness)
        td = td.set("action", action).set("_step", active.clone())
        out = env.step(td)["next"]
        rows = active.numpy()
        safety = out["safety"]
        collisions[rows] = safety["collision_count"][rows, 0].numpy()
        joint_limits[rows] = safety["joint_limit_count"][rows, 0].numpy()
        max_force[rows] = safety["max_collision_force"][rows, 0].double().numpy()
        nan_count += int((~torch.isfinite(out["robot", "q"])).sum() + (~torch.isfinite(out["reward"])).sum())
        nan_count += int(safety["diverged"].sum())
        clipped.append(float(out["controller", "clipped_fraction"][rows].mean()) if rows.any() else 0.0)
        dist = np.linalg.norm(base.arm.ee_position - scene_set.target(), axis=1)
        scene_set.min_distance[rows] = np.minimum(scene_set.min_distance[rows], dist[rows])
        if record_path:
            path.append(base.arm.ee_position.copy())
        active &= ~out["done"].reshape(n)
        td = out.exclude("reward", "done", "terminated", "truncated")
        if not bool(active.any()):
            break
    seconds = time.perf_counter() - start
    return {
        "collisions": int((collisions > 0).sum()),
        "joint_limit_events": int((joint_limits > 0).sum()),
        "collision_force_mean": float(max_force[collisions > 0].mean()) if (collisions > 0).any() else 0.0,
        "collision_force_max": float(max_force.max()),
        "reached": int(scene_set.reached().sum()),
        "nan_count": nan_count,
        "clipped_fraction": float(np.mean(clipped)),
        "seconds": round(seconds, 2),
        "path": np.array(path) if record_path else None,  # [steps, N, 3] (frozen after an env's episode ends)
        "collided": collisions > 0,
        "contacts": [contact_names(base, i) for i in range(n)] if record_path else None,
    }


def contact_names(env: JacoBatchedEnv, i: int) -> list[str]:
    """``"geom1–geom2"`` of env ``i``'s current contacts that involve the robot (after its episode ended)."""
    d, m = env.datas[i], env.model
    pairs = {
        tuple(sorted((m.geom(int(c.geom1)).name, m.geom(int(c.geom2)).name)))
        for c in d.contact[: d.ncon]
        if env._robot_geoms[c.geom1] or env._robot_geoms[c.geom2]
    }
    return [f"{a}–{b}" for a, b in sorted(pairs)]


def plot_paths(paths: dict[str, np.ndarray], scene_set: SceneSet, row: int, png: str, contacts: dict[str, list[str]], dt: float) -> None:
    """EE paths of both controllers in one reach-through scene (top and side views, with the sphere) and the
    EE's distance to the sphere's surface over time, the end of a collided episode marked with its contact."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    center = scene_set.env.sphere_centers[row, 0]
    goal = scene_set.target()[row]
    styles = {"vices": ("tab:orange", "VICES"), "rmp_vices": ("tab:blue", "RMP-VICES")}
    fig, axes = plt.subplots(1, 3, figsize=(14, 4.6), gridspec_kw={"width_ratios": [1, 1, 1.6]})
    for ax, (i, j), label in zip(axes[:2], [(0, 1), (0, 2)], ["top view (x–y)", "side view (x–z)"]):
        ax.add_patch(plt.Circle((center[i], center[j]), scene.OBSTACLE_RADIUS, color="tab:red", alpha=0.35, label="sphere (r 5 cm)"))
        for name, (color, text) in styles.items():
            p = paths[name]
            ax.plot(p[:, i], p[:, j], color=color, lw=2, label=text)
            ax.plot(p[-1, i], p[-1, j], "o", color=color)
        ax.plot(*paths["vices"][0, [i, j]], "ks", label="start")
        ax.plot(goal[i], goal[j], "k*", ms=12, label="goal")
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_xlabel("xyz"[i] + " (m)")
        ax.set_ylabel("xyz"[j] + " (m)")
        ax.set_title(label)
    axes[0].legend(loc="best", fontsize=8)
    ax = axes[2]
    for name, (color, text) in styles.items():
        p = paths[name]
        ended = np.flatnonzero(np.any(np.diff(p, axis=0) != 0, axis=1))
        last = int(ended[-1]) + 2 if len(ended) else len(p)
        t = dt * np.arange(1, last + 1)
        clearance = np.linalg.norm(p[:last] - center, axis=1) - scene.OBSTACLE_RADIUS
        ax.plot(t, clearance, color=color, lw=2, label=text)
        if contacts.get(name):
            ax.annotate(
                "episode ends: " + ", ".join(contacts[name]),
                (t[-1], clearance[-1]),
                xytext=(t[-1] + 0.3, clearance[-1] + 0.05),
                fontsize=8,
                arrowprops={"arrowstyle": "->", "color": color},
                color=color,
            )
    ax.axhline(0.0, color="tab:red", lw=1)
    ax.set_xlabel("time (s)")
    ax.set_ylabel("EE distance to the sphere surface (m)")
    ax.set_title("clearance (the hand's own geometry extends ~8 cm behind the EE point)", fontsize=9)
    ax.legend(loc="best", fontsize=8)
    fig.suptitle("Scripted straight-line reach through a sphere: the same command stream under both controllers")
    fig.tight_layout()
    os.makedirs(os.path.dirname(png) or ".", exist_ok=True)
    fig.savefig(png, dpi=110)
    plt.close(fig)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quick", action="store_true", help="12 scenes, 30 agent steps per set (< 60 s)")
    parser.add_argument("--scenes", type=int, default=100)
    parser.add_argument("--steps", type=int, default=100, help="agent steps (20 Hz) per scene")
    parser.add_argument("--stiffness", type=float, default=0.0, help="stiffness action in [-1, 1] (0 -> 155 1/s^2)")
    parser.add_argument("--sets", default=",".join(SETS))
    parser.add_argument("--seed", type=int, default=2026)
    parser.add_argument("--period", type=int, default=10, choices=(2, 4, 10), help="control period, ms (default: the env's 10 ms)")
    parser.add_argument("--out", default="", help="write the EE-path picture to DIR/safety_paths.png (default: no picture)")
    parser.add_argument("--png", default="", help="write the EE-path picture to this file (overrides --out; default: none)")
    parser.add_argument("--tree-options", default="", help="JSON: RMP-VICES tree options over the defaults")
    args = parser.parse_args()
    png = args.png or (os.path.join(args.out, "safety_paths.png") if args.out else "")
    tree_options = json.loads(args.tree_options) if args.tree_options else None
    if args.quick:
        args.scenes, args.steps = 12, 30
    torch.set_num_threads(1)
    sets = args.sets.split(",")
    results: dict[str, dict[str, dict]] = {}
    paths: dict[str, np.ndarray] = {}
    picture_set = None
    for k, name in enumerate(sets):
        results[name] = {}
        for controller in CONTROLLERS:
            scene_set = make_set(name, args.scenes, args.seed + 101 * k, args.steps, args.period)
            record = name == "reach_through" and bool(png)
            res = run_set(scene_set, controller, args.steps, args.stiffness, record_path=record, tree_options=tree_options)
            if record:
                paths[controller] = res["path"]
                paths[controller + "_collided"] = res["collided"]
                paths[controller + "_contacts"] = res["contacts"]
                picture_set = scene_set
            res.pop("path")
            res.pop("collided")
            res.pop("contacts")
            results[name][controller] = res
            print(f"{name:14s} {controller:10s} " + " ".join(f"{key}={value}" for key, value in res.items()), flush=True)
    if picture_set is not None and "vices" in paths and "rmp_vices" in paths:
        # the first scene where VICES collides and RMP-VICES does not (else scene 0)
        contrast = np.flatnonzero(paths["vices_collided"] & ~paths["rmp_vices_collided"])
        row = int(contrast[0]) if len(contrast) else 0
        contacts = {k: paths[k + "_contacts"][row] if paths[k + "_collided"][row] else [] for k in ("vices", "rmp_vices")}
        agent_dt = picture_set.env.ticks_per_agent_step * picture_set.env.substeps * float(picture_set.env.model.opt.timestep)
        plot_paths({k: paths[k][:, row] for k in ("vices", "rmp_vices")}, picture_set, row, png, contacts, agent_dt)
        print(f"wrote {png} (reach-through scene {row})")

    def total(controller: str, key: str) -> int:
        return sum(results[name][controller][key] for name in sets)

    def reduction(key: str) -> float | None:
        base = total("vices", key)
        return None if base == 0 else round(1.0 - total("rmp_vices", key) / base, 4)

    summary = {
        "collision_reduction": reduction("collisions"),
        "joint_limit_reduction": reduction("joint_limit_events"),
        "nan_count": total("vices", "nan_count") + total("rmp_vices", "nan_count"),
        "vices_collisions": total("vices", "collisions"),
        "rmp_vices_collisions": total("rmp_vices", "collisions"),
        "vices_joint_limit_events": total("vices", "joint_limit_events"),
        "rmp_vices_joint_limit_events": total("rmp_vices", "joint_limit_events"),
        "vices_reached": total("vices", "reached"),
        "rmp_vices_reached": total("rmp_vices", "reached"),
        "scenes_per_set": args.scenes,
        "control_period_ms": args.period,
        "steps": args.steps,
        "per_set": {name: {c: {k: v for k, v in r.items() if k != "seconds"} for c, r in results[name].items()} for name in sets},
        "machine": platform.processor() or platform.machine(),
    }
    print(json.dumps(summary))


if __name__ == "__main__":
    main()
