"""Main-job demonstration: build the Jaco RMP-VICES tree, evaluate it, and close the loop in MuJoCo.

1. Evaluates the full tree (attractors, control points × spheres + planes, joint limits) on a
   batch of random states and obstacle scenes, and prints what it computed and how long it took.
2. Runs a short closed-loop reach in MuJoCo: the tree is re-evaluated at every 2 ms control tick
   on the simulator's current state and turned into torques ``τ = M_q q̈ + bias`` (MuJoCo's mass
   matrix and bias forces), clipped to the actuator limits — once with the full tree and once with
   the attractors only (the task-space behaviour of VICES), with a sphere on the straight path.

    python -m rmp_torch.demo [--batch 1024] [--dtype float32] [--rollout_seconds 2.0] ...

Defaults live in ``configs/demo.yaml``.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import mujoco
import numpy as np
import torch
import yaml

from rmp_torch import build_rmp_vices_tree, robots
from rmp_torch.scenes import random_context

CONFIG = Path(__file__).resolve().parents[1] / "configs" / "demo.yaml"
_DEFAULTS = {
    "batch": 1024,
    "dtype": "float32",
    "n_spheres": 4,
    "n_planes": 2,
    "control_point_density": 20.0,
    "seed": 0,
    "repeats": 10,
    "rollout_seconds": 2.0,
}


def load_config(argv: list[str] | None = None) -> argparse.Namespace:
    defaults = dict(_DEFAULTS)
    if CONFIG.exists():
        defaults.update(yaml.safe_load(CONFIG.read_text()) or {})
    parser = argparse.ArgumentParser(description="RMP-VICES tree demonstration")
    for key, value in defaults.items():
        parser.add_argument(f"--{key}", type=type(value), default=value)
    cfg = parser.parse_args(argv)
    if cfg.dtype not in ("float32", "float64"):
        parser.error(f"--dtype must be float32 or float64, got {cfg.dtype!r}")
    if cfg.batch < 1 or cfg.repeats < 1:
        parser.error("--batch and --repeats must be >= 1")
    return cfg


def batched_evaluation(cfg: argparse.Namespace, robot: robots.SerialRobot) -> None:
    dtype = getattr(torch, cfg.dtype)
    tree = build_rmp_vices_tree(robot)
    q, qd, ctx = random_context(robot, cfg.batch, torch.Generator().manual_seed(cfg.seed), dtype, cfg.n_spheres, cfg.n_planes)
    with torch.no_grad():
        result = tree(q, qd, ctx, keep=True)
        timings: dict[str, float] = {}
        start = time.perf_counter()
        for _ in range(cfg.repeats):
            tree(q, qd, ctx, timings=timings)
        seconds = (time.perf_counter() - start) / cfg.repeats
    qdd = result.qdd
    print(
        f"RMP-VICES tree for {robot.xml_path.name}: {robot.dof} joints, {len(robot.control_points)} control points, "
        f"{cfg.n_spheres} spheres + {cfg.n_planes} planes per state"
    )
    print(f"evaluated {cfg.batch} random states ({cfg.dtype}): q̈ {list(qdd.shape)}, root metric {list(result.metric.shape)}")
    print(
        f"  ‖q̈‖ rad/s²: median {qdd.norm(dim=-1).median():.2f}, max {qdd.norm(dim=-1).max():.2f}; finite: {bool(torch.isfinite(qdd).all())}"
    )
    dist = result.states["sphere_distances"].x[..., 0]
    print(f"  control-point clearance to spheres: min {dist.min():.3f} m, {int((dist < 0).sum())} penetrating pairs")
    for name, (force, metric) in result.leaf_terms.items():
        share = torch.diagonal(metric, dim1=-2, dim2=-1).sum(-1).median()
        print(f"  leaf {name:15s} median ‖f‖ {force.norm(dim=-1).median():10.3f}   median tr(M) {share:10.3f}")
    phases = ", ".join(f"{k} {v / cfg.repeats * 1e3:.2f} ms" for k, v in timings.items())
    print(f"time per batched call: {seconds * 1e3:.2f} ms = {seconds / cfg.batch * 1e6:.2f} µs per state ({phases})")


def reach_rollout(robot: robots.SerialRobot, full_tree: bool, seconds: float) -> dict[str, float]:
    """Closed-loop reach from the home posture to a goal 0.3 m away with a sphere on the straight EE path."""
    model = robot.model
    data = mujoco.MjData(model)
    data.qpos[:] = robot.home
    mujoco.mj_forward(model, data)
    start = data.site(robot.ee_site).xpos.copy()
    goal = start + np.array([0.0, 0.3, 0.05])
    sphere = 0.5 * (start + goal)
    tree = build_rmp_vices_tree(robot, spheres=full_tree, planes=False, joint_limits=full_tree)
    f64 = torch.float64
    ctx = {
        "goal_position": torch.as_tensor(goal, dtype=f64)[None],
        "goal_rotation": torch.as_tensor(data.site(robot.ee_site).xmat.reshape(3, 3).copy(), dtype=f64)[None],
        "stiffness_position": torch.full((1, 3), 150.0, dtype=f64),
        "stiffness_rotation": torch.full((1, 3), 150.0, dtype=f64),
        "sphere_centers": torch.as_tensor(sphere, dtype=f64)[None, None],
        "sphere_radii": torch.full((1, 1), 0.05, dtype=f64),
        "sphere_mask": torch.ones(1, 1, dtype=f64),
    }
    limits = robot.torque_limits
    mass = np.zeros((model.nv, model.nv))
    cp = robot.control_points
    cp_bodies = np.array([model.body(robot.link_names[k]).id for k in cp.link_index])
    clearance = np.inf
    for _ in range(int(seconds / model.opt.timestep)):
        q = torch.as_tensor(data.qpos.copy(), dtype=f64)[None]
        qd = torch.as_tensor(data.qvel.copy(), dtype=f64)[None]
        with torch.no_grad():
            result = tree(q, qd, ctx)
        mujoco.mj_fullM(model, data, mass)
        tau = mass @ result.qdd[0].numpy() + data.qfrc_bias
        data.ctrl[:] = np.clip(tau, -limits, limits)
        mujoco.mj_step(model, data)
        centres = data.xpos[cp_bodies] + np.einsum("pij,pj->pi", data.xmat[cp_bodies].reshape(-1, 3, 3), cp.local_centers)
        clearance = min(clearance, float((np.linalg.norm(centres - sphere, axis=1) - 0.05 - cp.radii).min()))
    return {"final_error_m": float(np.linalg.norm(data.site(robot.ee_site).xpos - goal)), "min_clearance_m": clearance}


def main(argv: list[str] | None = None) -> None:
    cfg = load_config(argv)
    torch.manual_seed(cfg.seed)
    robot = robots.jaco2(cfg.control_point_density)
    batched_evaluation(cfg, robot)
    if cfg.rollout_seconds > 0:
        print(f"\nclosed-loop MuJoCo reach ({cfg.rollout_seconds:.1f} s at 500 Hz, sphere r = 5 cm on the straight path):")
        for full, label in ((False, "attractors only (VICES task space)"), (True, "full RMP-VICES tree")):
            start = time.perf_counter()
            out = reach_rollout(robot, full, cfg.rollout_seconds)
            print(
                f"  {label:36s} final EE error {out['final_error_m'] * 100:6.2f} cm, min control-point clearance "
                f"{out['min_clearance_m'] * 100:6.2f} cm  ({time.perf_counter() - start:.1f} s wall)"
            )


if __name__ == "__main__":
    main()
