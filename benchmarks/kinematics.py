"""Analytic Jacobians / J̇q̇ vs forward-mode AD, for the Jaco's EE and all control points.

Both start from the same pytorch-kinematics FK.  The analytic path is
:func:`rmp_torch.kinematics.points_on_links` (cross products of joint axes and levers, prefix sums
for J̇q̇).  The forward-mode path differentiates ``q ↦ points(q)`` with ``torch.func.jvp``: one JVP
per joint gives the Jacobian columns, and a JVP of a JVP along ``q̇`` gives ``J̇q̇`` (the second
directional derivative).  Same batch, same run; the answers are compared too.

    python benchmarks/kinematics.py [--quick]

Last line: JSON with ``analytic_us_per_env_b1024``, ``forward_ad_us_per_env_b1024``,
``ad_over_analytic_b1024`` and the max differences.
"""

from __future__ import annotations

import argparse
import json

import torch
from timing import time_call
from torch.func import jvp

from rmp_torch import robots
from rmp_torch.kinematics import SerialKinematics, points_on_links
from rmp_torch.scenes import random_joint_state


def make_paths(kin: SerialKinematics, q: torch.Tensor, qd: torch.Tensor, link_index: torch.Tensor, local: torch.Tensor):
    """The two ways to get ``(J [B, P, 3, n], J̇q̇ [B, P, 3])`` for points on links."""

    def analytic() -> tuple[torch.Tensor, torch.Tensor]:
        pts = points_on_links(kin(q, qd), link_index, local)
        return pts.jacobian, pts.jdot_qdot

    def positions(qq: torch.Tensor) -> torch.Tensor:
        rotation, position = kin.link_transforms(qq)
        return position[:, link_index] + torch.einsum("bpij,pj->bpi", rotation[:, link_index], local)

    def forward_ad() -> tuple[torch.Tensor, torch.Tensor]:
        eye = torch.eye(q.shape[-1], dtype=q.dtype)
        columns = [jvp(positions, (q,), (eye[j].expand_as(q),))[1] for j in range(q.shape[-1])]
        _, jdqd = jvp(lambda z: jvp(positions, (z,), (qd,))[1], (q,), (qd,))
        return torch.stack(columns, dim=-1), jdqd

    return analytic, forward_ad


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true")
    args = parser.parse_args()
    robot = robots.jaco2()
    kin = SerialKinematics(robot)
    cp = robot.control_points
    link_index = torch.cat([torch.as_tensor(cp.link_index), torch.tensor([robot.ee_link_index])])
    local = torch.cat([torch.as_tensor(cp.local_centers), torch.as_tensor(robot.ee_offset)[None]])
    results: dict[str, float] = {"n_points": int(link_index.shape[0])}
    torch.set_grad_enabled(False)
    for batch in [64, 1024] if args.quick else [64, 1024, 4096]:
        q, qd = random_joint_state(robot, batch, torch.Generator().manual_seed(0), torch.float32)
        local32 = local.float()

        analytic, forward_ad = make_paths(kin, q, qd, link_index, local32)

        repeats = 5 if args.quick else 20
        t_an = time_call(analytic, repeats, warmup=1)
        t_ad = time_call(forward_ad, repeats, warmup=1)
        j_an, c_an = analytic()
        j_ad, c_ad = forward_ad()
        results[f"analytic_us_per_env_b{batch}"] = round(t_an / batch * 1e6, 3)
        results[f"forward_ad_us_per_env_b{batch}"] = round(t_ad / batch * 1e6, 3)
        results[f"ad_over_analytic_b{batch}"] = round(t_ad / t_an, 2)
        results[f"max_abs_diff_jacobian_b{batch}"] = float((j_an - j_ad).abs().max())
        results[f"max_abs_diff_jdot_qdot_b{batch}"] = float((c_an - c_ad).abs().max())
        print(f"B={batch:5d}: analytic {t_an * 1e3:8.3f} ms, forward-mode AD {t_ad * 1e3:8.3f} ms  (x{t_ad / t_an:.2f})")
    print(json.dumps(results))


if __name__ == "__main__":
    main()
