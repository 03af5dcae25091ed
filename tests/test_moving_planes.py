"""Moving planes (``DistanceToPlanes(moving=True)``, ``build_rmp_vices_tree(moving_planes=True)``): the rate and
curvature of a plane distance against time differences of the static map, and the door env's panel rate
against the hinge (the panel plane swings towards the arm as the door opens)."""

from __future__ import annotations

import numpy as np
import torch
from tree_torques import tree_torques

from envs import door as D
from envs.door_env import DoorEnv
from rmp_torch import DistanceToPlanes, TaskState
from rmp_torch.transforms import RMPVICESTransform

DT = torch.float64


def _rotation(axis_angle: torch.Tensor) -> torch.Tensor:
    """Rodrigues: ``[3]`` axis·angle → ``[3, 3]``."""
    angle = torch.linalg.vector_norm(axis_angle)
    if float(angle) == 0.0:
        return torch.eye(3, dtype=DT)
    k = axis_angle / angle
    skew = torch.tensor([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]], dtype=DT)
    return torch.eye(3, dtype=DT) + torch.sin(angle) * skew + (1 - torch.cos(angle)) * skew @ skew


def _points(x: torch.Tensor, xd: torch.Tensor) -> TaskState:
    """A bank of control points at ``x [B, P, 3]`` moving at ``xd`` (the map reads only these and the radii)."""
    b, p, _ = x.shape
    state = TaskState(x=x, xd=xd, J=torch.zeros(b, p, 3, 1, dtype=DT), Jdqd=torch.zeros(b, p, 3, dtype=DT))
    state.extras["radius"] = torch.tensor([0.03, 0.05, 0.0][:p], dtype=DT)
    return state


def test_moving_plane_rate_and_curvature_match_time_differences() -> None:
    """A plane turning at a constant ``ω`` about its point, which drifts at ``v``, and points moving at constant
    velocity: ``ẋ`` and ``ẍ`` (the curvature, since ``ẍ_p = 0``) equal central differences in time of the
    static map's distance."""
    gen = torch.Generator().manual_seed(3)
    b, p_count, l_count = 2, 3, 2
    p0 = torch.randn(b, p_count, 3, generator=gen, dtype=DT)
    pd = torch.randn(b, p_count, 3, generator=gen, dtype=DT)
    c0 = torch.randn(b, l_count, 3, generator=gen, dtype=DT)
    n0 = torch.randn(b, l_count, 3, generator=gen, dtype=DT)
    n0 = n0 / torch.linalg.vector_norm(n0, dim=-1, keepdim=True)
    omega = torch.randn(b, l_count, 3, generator=gen, dtype=DT)
    velocity = torch.randn(b, l_count, 3, generator=gen, dtype=DT)
    static = DistanceToPlanes()

    def distance(t: float) -> torch.Tensor:
        normals = torch.stack([torch.stack([_rotation(omega[i, j] * t) @ n0[i, j] for j in range(l_count)]) for i in range(b)])
        context = {"plane_points": c0 + velocity * t, "plane_normals": normals}
        return static(_points(p0 + pd * t, pd), context).x[..., 0]

    moving = DistanceToPlanes(moving=True)
    context = {"plane_points": c0, "plane_normals": n0, "plane_velocities": velocity, "plane_angular_velocities": omega}
    out = moving(_points(p0, pd), context)
    h = 1e-4
    rate = (distance(h) - distance(-h)) / (2 * h)
    second = (distance(h) - 2 * distance(0.0) + distance(-h)) / h**2
    torch.testing.assert_close(out.xd[..., 0], rate, atol=1e-7, rtol=1e-7)
    torch.testing.assert_close(out.local_curvature.reshape(b, -1), second, atol=1e-5, rtol=1e-5)  # [B, P, L, 1]
    torch.testing.assert_close(out.x, static(_points(p0, pd), context).x)  # the distance itself is unchanged
    torch.testing.assert_close(out.local_J, static(_points(p0, pd), context).local_J)  # and so is J = nᵀ
    # the static map ignores the rates; the moving one without them is the static one
    assert (out.xd - static(_points(p0, pd), context).xd).abs().max() > 0.1
    bare = {"plane_points": c0, "plane_normals": n0}
    torch.testing.assert_close(moving(_points(p0, pd), bare).xd, static(_points(p0, pd), bare).xd)
    torch.testing.assert_close(moving(_points(p0, pd), bare).local_curvature, torch.zeros(b, p_count, l_count, 1, dtype=DT))


def test_door_panel_normal_turns_at_the_hinge_rate() -> None:
    """``ṅ = ω × n`` with ``ω = θ̇ ẑ`` is the time difference of :func:`envs.door.door_planes_from_angle`, and
    the hinge line holds the plane's point still (so the env publishes no linear rate)."""
    theta, h = np.array([0.0, 0.4, 1.1]), 1e-6
    points, normals = D.door_planes_from_angle(theta)
    p_plus, n_plus = D.door_planes_from_angle(theta + h)
    p_minus, n_minus = D.door_planes_from_angle(theta - h)
    predicted = np.cross(np.array([0.0, 0.0, 1.0]), normals[:, 1])
    np.testing.assert_allclose((n_plus[:, 1] - n_minus[:, 1]) / (2 * h), predicted, atol=1e-8)
    np.testing.assert_allclose(p_plus, p_minus)
    np.testing.assert_allclose(n_plus[:, 0], normals[:, 0])  # the table does not move


def test_transform_passes_the_plane_rates_to_a_moving_tree() -> None:
    """With ``moving_planes`` the transform's torques are the tree's on the env's plane rates: an arm at rest that
    the turning panel plane closes in on is braked (the static tree sees no approach), and a door at rest
    changes nothing."""
    env = DoorEnv(2, seed=5, dtype=torch.float64)
    state = env.current_state()
    state["robot", "qd"] = torch.zeros(2, 7, dtype=torch.float64)
    action = torch.tensor(np.random.default_rng(4).uniform(-0.5, 0.5, (2, 12)))
    moving = RMPVICESTransform(env.robot, tree_options={"moving_planes": True})
    paper = RMPVICESTransform(env.robot)
    resting = state.clone()
    resting["obstacles", "plane_angular_velocities"] = torch.zeros(2, 2, 3, dtype=torch.float64)
    torch.testing.assert_close(
        moving.inv(resting.clone().set("action", action)).get("action"),
        paper.inv(resting.clone().set("action", action)).get("action"),
    )
    opening = state.clone()
    rates = torch.zeros(2, 2, 3, dtype=torch.float64)
    rates[:, 1, 2] = -1.0  # the plane turns about the hinge line (y = 0.1): closing, it closes in on the arm at home (y < 0.1)
    opening["obstacles", "plane_angular_velocities"] = rates
    inverted = moving.inv(opening.clone().set("action", action))
    out = inverted.get("action")
    limits = torch.as_tensor(env.robot.torque_limits)
    torch.testing.assert_close(out, tree_torques(moving, inverted, opening).clamp(-limits, limits))
    assert (out - paper.inv(opening.clone().set("action", action)).get("action")).abs().max() > 1e-6
