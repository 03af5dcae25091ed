"""Control-rate study: VICES and RMP-VICES at control periods of 2, 4 and 10 ms, highest stiffness.

The MuJoCo step stays 2 ms; a control period of ``p`` ms is ``substeps = p / 2`` MuJoCo steps per
control tick at constant torque, and ``ticks = round(50 / p)`` ticks per 20 Hz agent step (4 ms ⇒ 12
ticks, a 48 ms agent step).  For ``--scenes`` goal poses in the trajectory task's via-point box (the
goal orientation = the start orientation), a scripted stream commands ``Δp`` toward the goal (clipped to
±5 cm per agent step) at stiffness 300 (the top of the action range) for ``--steps`` agent steps.

Reported per controller and period: final position error (mean / max, cm), the time to first get
within 1 cm (s, mean over scenes that did), the EE speed over the last 0.5 s (m/s: ringing or drift),
the maximal joint speed (rad/s), clipped-torque fraction, diverged envs and seconds per agent step.

    python benchmarks/control_rate.py [--quick] [--scenes 32] [--steps 60]

Last line: JSON with ``{kind}_p{period}ms_{metric}`` entries.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time

os.environ.setdefault("RL_WARNINGS", "0")

import numpy as np  # noqa: E402
import torch  # noqa: E402

from envs import TrajFollowEnv  # noqa: E402
from rmp_torch.transforms import controlled_env  # noqa: E402

PERIODS_MS = (2, 4, 10)
KINDS = ("vices", "rmp_vices")


def study(kind: str, period_ms: int, scenes: int, steps: int, seed: int) -> dict[str, float]:
    substeps = period_ms // 2
    ticks = round(50 / period_ms)
    base = TrajFollowEnv(
        num_envs=scenes, seed=seed, substeps=substeps, max_ticks=10**9, terminate_on_collision=False, terminate_on_joint_limit=False
    )
    rng = np.random.default_rng(seed)
    goals = base._to_world(rng.uniform(base.via_low, base.via_high, size=(scenes, 3)))
    env = controlled_env(base, kind, ticks=ticks)
    td = base.current_state()
    agent_dt = ticks * period_ms / 1000.0
    first_within = np.full(scenes, np.nan)
    speeds, max_qd, clipped, diverged = [], 0.0, [], 0
    start = time.perf_counter()
    for step in range(steps):
        action = np.zeros((scenes, 12))
        action[:, 0:3] = np.clip((goals - base.arm.ee_position) / 0.05, -1.0, 1.0)
        action[:, 6:12] = 1.0  # stiffness 300 (position and orientation)
        td = env.step(td.set("action", torch.as_tensor(action, dtype=torch.float32)))["next"]
        err = np.linalg.norm(base.arm.ee_position - goals, axis=1)
        newly = np.isnan(first_within) & (err < 0.01)
        first_within[newly] = (step + 1) * agent_dt
        max_qd = max(max_qd, float(np.abs(base.arm.qd).max()))
        clipped.append(float(td["controller", "clipped_fraction"].mean()))
        diverged += int(td["safety", "diverged"].sum())
        if (steps - step) * agent_dt <= 0.5:
            speeds.append(np.linalg.norm(base.arm.ee_linvel, axis=1))
        td = td.exclude("reward", "done", "terminated", "truncated")
    seconds = (time.perf_counter() - start) / steps
    err = np.linalg.norm(base.arm.ee_position - goals, axis=1)
    reached = ~np.isnan(first_within)
    return {
        "final_error_cm_mean": round(100 * float(err.mean()), 3),
        "final_error_cm_max": round(100 * float(err.max()), 3),
        "time_to_1cm_s": round(float(first_within[reached].mean()), 3) if reached.any() else None,
        "reached_1cm": int(reached.sum()),
        "end_speed_mps": round(float(np.mean(speeds)), 4),
        "max_joint_speed": round(max_qd, 3),
        "clipped_fraction": round(float(np.mean(clipped)), 5),
        "diverged": diverged,
        "s_per_agent_step": round(seconds, 4),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quick", action="store_true", help="8 scenes, 30 agent steps (< 60 s)")
    parser.add_argument("--scenes", type=int, default=32)
    parser.add_argument("--steps", type=int, default=60)
    parser.add_argument("--seed", type=int, default=7)
    args = parser.parse_args()
    if args.quick:
        args.scenes, args.steps = 8, 30
    torch.set_num_threads(1)
    out: dict[str, object] = {}
    for kind in KINDS:
        for period in PERIODS_MS:
            res = study(kind, period, args.scenes, args.steps, args.seed)
            print(f"{kind:10s} {period:3d} ms  " + "  ".join(f"{k}={v}" for k, v in res.items()), flush=True)
            out.update({f"{kind}_p{period}ms_{k}": v for k, v in res.items()})
    out.update({"scenes": args.scenes, "steps": args.steps, "machine": platform.processor() or platform.machine()})
    print(json.dumps(out))


if __name__ == "__main__":
    main()
