"""Random robot states and obstacle scenes for the RMP-VICES tree (demo, benchmarks, tests).

Everything is drawn from an explicit ``torch.Generator`` so the same seed gives the same scene.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor

from rmp_torch.controllers import STIFFNESS_RANGE
from rmp_torch.kinematics import SerialKinematics, points_on_links
from rmp_torch.robots.serial_robot import SerialRobot
from rmp_torch.vec import axis_angle_to_matrix


def random_rotation(batch: int, generator: torch.Generator, dtype: torch.dtype = torch.float32) -> Tensor:
    """``[B, 3, 3]`` uniformly random rotations (QR of a Gaussian matrix, sign-fixed to det +1)."""
    a = torch.randn(batch, 3, 3, generator=generator, dtype=torch.float64)
    qmat, rmat = torch.linalg.qr(a)
    qmat = qmat * torch.sign(torch.diagonal(rmat, dim1=-2, dim2=-1))[:, None, :]
    qmat = torch.where(torch.linalg.det(qmat)[:, None, None] < 0, -qmat, qmat)
    return qmat.to(dtype)


def random_joint_state(
    robot: SerialRobot, batch: int, generator: torch.Generator, dtype: torch.dtype = torch.float32, speed: float = 0.5
) -> tuple[Tensor, Tensor]:
    """``q, q̇ [B, n]``: limited joints uniform inside their range (5 % margin), continuous ones in
    ``[0, 2π)``, velocities ``N(0, speed²)`` rad/s."""
    lower = torch.as_tensor(robot.joint_lower, dtype=torch.float64)
    upper = torch.as_tensor(robot.joint_upper, dtype=torch.float64)
    limited = torch.as_tensor(robot.limited)
    lo = torch.where(limited, lower, torch.zeros(()).double())
    hi = torch.where(limited, upper, torch.full((), 2 * math.pi).double())
    margin = torch.where(limited, 0.05 * (hi - lo), torch.zeros(()).double())
    u = torch.rand(batch, robot.dof, generator=generator, dtype=torch.float64)
    q = lo + margin + u * (hi - lo - 2 * margin)
    qd = speed * torch.randn(batch, robot.dof, generator=generator, dtype=torch.float64)
    return q.to(dtype), qd.to(dtype)


def random_context(
    robot: SerialRobot,
    batch: int,
    generator: torch.Generator,
    dtype: torch.dtype = torch.float32,
    n_spheres: int = 4,
    n_planes: int = 2,
    base_position: tuple[float, float, float] = (0.0, 0.0, 0.0),
) -> tuple[Tensor, Tensor, dict[str, Tensor]]:
    """A batch of random states and RMP-VICES contexts.

    Goals are the current EE pose displaced by up to 5 cm and rotated by up to 0.2 rad (the
    VICES action bounds); stiffness is uniform in :data:`STIFFNESS_RANGE`; spheres (radius
    4–10 cm) sit 2–20 cm clear of a random control sphere (in a random direction); planes are a table 5 cm below
    the base and a wall 0.6 m in front of it (+x).  The base sits at ``base_position``.

    Returns:
        ``q [B, n]``, ``q̇ [B, n]`` and the context dict (keys of :func:`build_rmp_vices_tree`).
    """
    q, qd = random_joint_state(robot, batch, generator, torch.float64)
    base = torch.as_tensor(base_position, dtype=torch.float64).expand(batch, 3).clone()
    base_rot = torch.eye(3, dtype=torch.float64).expand(batch, 3, 3).clone()
    frames = SerialKinematics(robot)(q, qd, base, base_rot)
    ee = points_on_links(frames, torch.tensor([robot.ee_link_index]), torch.as_tensor(robot.ee_offset)[None])
    ee_rot = frames.rotation[:, robot.ee_link_index] @ torch.as_tensor(robot.ee_rotation_offset)
    step = torch.randn(batch, 3, generator=generator, dtype=torch.float64)
    step = 0.05 * step / step.norm(dim=-1, keepdim=True) * torch.rand(batch, 1, generator=generator, dtype=torch.float64)
    axis = torch.randn(batch, 3, generator=generator, dtype=torch.float64)
    axis = axis / axis.norm(dim=-1, keepdim=True)
    angle = 0.2 * torch.rand(batch, 1, generator=generator, dtype=torch.float64)
    goal_rot = axis_angle_to_matrix(axis * angle) @ ee_rot
    lo, hi = STIFFNESS_RANGE
    cp = robot.control_points
    pick = torch.randint(0, len(cp), (batch, n_spheres), generator=generator)
    cps = points_on_links(frames, torch.as_tensor(cp.link_index), torch.as_tensor(cp.local_centers)).position
    anchor = torch.gather(cps, 1, pick[..., None].expand(batch, n_spheres, 3))
    radii = 0.04 + 0.06 * torch.rand(batch, n_spheres, generator=generator, dtype=torch.float64)
    direction = torch.randn(batch, n_spheres, 3, generator=generator, dtype=torch.float64)
    direction = direction / direction.norm(dim=-1, keepdim=True)
    # 2–20 cm clear of the anchoring control sphere (others may still be closer, or penetrate)
    gap = 0.02 + 0.18 * torch.rand(batch, n_spheres, 1, generator=generator, dtype=torch.float64)
    centres = anchor + direction * (radii[..., None] + torch.as_tensor(cp.radii)[pick][..., None] + gap)
    context = {
        "base_position": base,
        "base_rotation": base_rot,
        "goal_position": ee.position[:, 0] + step,
        "goal_rotation": goal_rot,
        "stiffness_position": lo + (hi - lo) * torch.rand(batch, 3, generator=generator, dtype=torch.float64),
        "stiffness_rotation": lo + (hi - lo) * torch.rand(batch, 3, generator=generator, dtype=torch.float64),
        "sphere_centers": centres,
        "sphere_radii": radii,
        "sphere_mask": torch.ones(batch, n_spheres, dtype=torch.float64),
    }
    planes = torch.tensor([[0.0, 0.0, -0.05], [0.6, 0.0, 0.0]], dtype=torch.float64)[:n_planes] + base[:1]
    normals = torch.tensor([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0]], dtype=torch.float64)[:n_planes]
    context["plane_points"] = planes.expand(batch, n_planes, 3).clone()
    context["plane_normals"] = normals.expand(batch, n_planes, 3).clone()
    context["plane_mask"] = torch.ones(batch, n_planes, dtype=torch.float64)
    return q.to(dtype), qd.to(dtype), {k: v.to(dtype) for k, v in context.items()}
