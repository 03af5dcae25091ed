"""Task maps of the RMP tree (docs/maths.md §2–3).

A map is an ``nn.Module`` ``forward(parent, context) -> child``: ``parent`` is a
:class:`TaskState` (or, for children of :class:`ForwardKinematics`, a :class:`LinkFrames`);
the child is a :class:`TaskState` whose Jacobians are referred to the root (chain rule applied
here, so leaves pull back in one step).  ``context`` is a ``dict`` of ``[B, ...]`` tensors
(goals, obstacles, base pose); each map names the keys it reads in ``context_spec``.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import torch
from torch import Tensor, nn
from torch.func import jacfwd, jvp, vmap

from rmp_torch.kinematics import LinkFrames, SerialKinematics, link_orientation, points_on_links
from rmp_torch.robots.serial_robot import SerialRobot
from rmp_torch.state import TaskState
from rmp_torch.vec import cross, dot

#: Floor for norms that divide (a control point exactly at an obstacle centre), m.
_NORM_FLOOR = 1e-9


def _safe_norm(v: Tensor) -> Tensor:
    """``‖v‖`` over the last dim, smooth and ≥ _NORM_FLOOR (finite gradient at v = 0)."""
    return torch.sqrt(dot(v, v) + _NORM_FLOOR**2)


class TaskMap(nn.Module):
    """Base class.  ``context_spec`` maps context keys to their trailing shape (``None`` = any size,
    a string = a named size that must agree across keys, see :func:`rmp_torch.checks.check_tensor`)."""

    #: which benchmark stage the map's cost belongs to
    stage: str = "maps"

    def context_spec(self) -> dict[str, tuple[int | str | None, ...]]:
        return {}

    def optional_context(self) -> set[str]:
        return set()

    def context_domains(self) -> dict[str, tuple[str, str | None]]:
        """``key -> (domain, mask key or None)``: value domains of context entries (:data:`rmp_torch.checks.DOMAINS`),
        checked once per tree call, where the mask entry (if given and present) is on."""
        return {}


# ---------------------------------------------------------------------------------------------
# joint space and generic maps
# ---------------------------------------------------------------------------------------------
class JointSpace(TaskMap):
    """Identity map from the configuration space to itself (joint-limit / damping leaves)."""

    def forward(self, parent: TaskState, context: dict[str, Tensor]) -> TaskState:
        return parent


class SelectCoordinates(TaskMap):
    """``y = x[..., indices]`` on every space of the bank (e.g. the position part of a pose)."""

    def __init__(self, indices: Sequence[int]) -> None:
        super().__init__()
        self.register_buffer("indices", torch.as_tensor(list(indices), dtype=torch.long), persistent=False)

    def forward(self, parent: TaskState, context: dict[str, Tensor]) -> TaskState:
        idx = self.indices
        jac, jdqd = parent.root_jacobian()
        return TaskState(x=parent.x[..., idx], xd=parent.xd[..., idx], J=jac[..., idx, :], Jdqd=jdqd[..., idx], mask=parent.mask)


class DifferentiableMap(TaskMap):
    """Any differentiable ``φ: R^d → R^m`` of the flattened parent coordinates ``x [B, K·m_p]``.

    ``J_φ`` comes from forward-mode AD and ``J̇_φ ẋ`` from the second directional derivative
    ``d²/dt² φ(x + t ẋ)|₀`` (a ``jvp`` of a ``jvp``), so small closed-form robots (a 2-D point
    robot, a planar arm) can be written as plain torch functions.

    Args:
        fn: ``x [d] → y [m]`` for one sample (it is ``vmap``-ed over the batch).
        out_dim: ``m``.
    """

    def __init__(self, fn: Callable[[Tensor], Tensor], out_dim: int) -> None:
        super().__init__()
        self.fn = fn
        self.out_dim = out_dim

    def forward(self, parent: TaskState, context: dict[str, Tensor]) -> TaskState:
        b = parent.batch
        x = parent.x.reshape(b, -1)
        xd = parent.xd.reshape(b, -1)
        fn = self.fn

        def single(xi: Tensor, vi: Tensor) -> tuple[Tensor, Tensor, Tensor]:
            y, yd = jvp(fn, (xi,), (vi,))
            _, curvature = jvp(lambda z: jvp(fn, (z,), (vi,))[1], (xi,), (vi,))
            return y, yd, curvature

        y, yd, curvature = vmap(single)(x, xd)
        if y.dtype != x.dtype:  # metadata only: free, and static under torch.compile
            raise TypeError(
                f"DifferentiableMap: its function returned dtype {y.dtype} for {x.dtype} coordinates (a constant of another dtype?)"
            )
        j_local = vmap(jacfwd(fn))(x)  # [B, m, d]
        parent_j, parent_jdqd = parent.root_jacobian()
        jac = j_local @ parent_j.reshape(b, -1, parent_j.shape[-1])
        jdqd = (j_local @ parent_jdqd.reshape(b, -1, 1))[..., 0] + curvature
        return TaskState(x=y[:, None], xd=yd[:, None], J=jac[:, None], Jdqd=jdqd[:, None])


# ---------------------------------------------------------------------------------------------
# kinematic maps (one FK pass, then selections of points and orientations)
# ---------------------------------------------------------------------------------------------
class ForwardKinematics(TaskMap):
    """All link frames of a serial robot in the world frame (one pytorch-kinematics pass).

    Its output is a :class:`LinkFrames`, consumed by :class:`LinkPoints` and
    :class:`LinkOrientation` children.  The base pose is read from the context keys
    ``base_position [B, 3]`` and ``base_rotation [B, 3, 3]`` if present (default: the MJCF's).
    """

    stage = "fk"

    def __init__(self, robot: SerialRobot, base_position_key: str = "base_position", base_rotation_key: str = "base_rotation") -> None:
        super().__init__()
        self.robot = robot
        self.kinematics = SerialKinematics(robot)
        self.base_position_key = base_position_key
        self.base_rotation_key = base_rotation_key
        pos, rot = robot.base_pose()
        self.register_buffer("default_base_position", torch.as_tensor(pos), persistent=False)
        self.register_buffer("default_base_rotation", torch.as_tensor(rot), persistent=False)

    def context_spec(self) -> dict[str, tuple[int | str | None, ...]]:
        return {self.base_position_key: (3,), self.base_rotation_key: (3, 3)}

    def optional_context(self) -> set[str]:
        return {self.base_position_key, self.base_rotation_key}

    def forward(self, parent: TaskState, context: dict[str, Tensor]) -> LinkFrames:
        q, qd = parent.x[:, 0], parent.xd[:, 0]
        pos = context.get(self.base_position_key, self.default_base_position.to(q))
        rot = context.get(self.base_rotation_key, self.default_base_rotation.to(q))
        return self.kinematics(q, qd, pos, rot)


class LinkPoints(TaskMap):
    """Points (or spheres) fixed on links → ``R³`` bank of ``P`` positions (world frame).

    Args:
        link_index: ``[P]`` carrying link of each point (index into the robot's moving links).
        local_points: ``[P, 3]`` coordinates in the carrying link's frame, m.
        radii: ``[P]`` sphere radii (m) for distance maps; default zeros (bare points).
    """

    def __init__(self, link_index: Sequence[int] | Tensor, local_points: Tensor, radii: Tensor | None = None) -> None:
        super().__init__()
        link_index = torch.as_tensor(link_index, dtype=torch.long)
        local_points = torch.as_tensor(local_points, dtype=torch.float64).reshape(-1, 3)
        if local_points.shape[0] != link_index.shape[0]:
            raise ValueError(f"'local_points' has {local_points.shape[0]} rows but 'link_index' has {link_index.shape[0]}")
        radii = torch.zeros(link_index.shape[0], dtype=torch.float64) if radii is None else torch.as_tensor(radii, dtype=torch.float64)
        if len(link_index) and int(link_index.min()) < 0:
            raise ValueError(f"LinkPoints 'link_index' must be >= 0, got {link_index.tolist()}")
        # a Python int, so the per-call check against the robot's dof needs no host sync (and traces under torch.compile)
        self._max_link = int(link_index.max()) if len(link_index) else -1
        self.register_buffer("link_index", link_index, persistent=False)
        self.register_buffer("local_points", local_points, persistent=False)
        self.register_buffer("radii", radii, persistent=False)

    @classmethod
    def on_frames(cls, robot: SerialRobot, frames: Sequence[str], local_points: Tensor, radii: Tensor | None = None) -> LinkPoints:
        """Points given in named frames (link bodies or the EE site); unknown names raise ``KeyError`` listing valid ones."""
        local = torch.as_tensor(local_points, dtype=torch.float64).reshape(-1, 3).clone()
        site_rot = torch.as_tensor(robot.ee_rotation_offset)
        for i, name in enumerate(frames):
            if name == robot.ee_site:  # site coordinates → coordinates of the carrying link
                local[i] = torch.as_tensor(robot.ee_offset) + site_rot @ local[i]
        return cls([robot.link_index(name) for name in frames], local, radii)

    def forward(self, parent: LinkFrames, context: dict[str, Tensor]) -> TaskState:
        if self._max_link >= parent.dof:
            raise ValueError(f"LinkPoints 'link_index' must lie in [0, {parent.dof}), got {self.link_index.tolist()}")
        dtype = parent.position.dtype
        pts = points_on_links(parent, self.link_index, self.local_points.to(dtype))
        return TaskState(x=pts.position, xd=pts.velocity, J=pts.jacobian, Jdqd=pts.jdot_qdot, extras={"radius": self.radii.to(dtype)})


class LinkOrientation(TaskMap):
    """A link's orientation → SO(3) with angular-velocity coordinates (``x`` = ``[B, 1, 3, 3]``)."""

    def __init__(self, link: int, rotation_offset: Tensor | None = None) -> None:
        super().__init__()
        self.link = int(link)
        offset = torch.eye(3, dtype=torch.float64) if rotation_offset is None else torch.as_tensor(rotation_offset, dtype=torch.float64)
        self.register_buffer("rotation_offset", offset, persistent=False)

    @classmethod
    def of_frame(cls, robot: SerialRobot, frame: str) -> LinkOrientation:
        """Orientation of a link body or of the EE site, by name (``KeyError`` lists valid names)."""
        if frame == robot.ee_site:
            return cls(robot.ee_link_index, torch.as_tensor(robot.ee_rotation_offset))
        return cls(robot.link_index(frame))

    def forward(self, parent: LinkFrames, context: dict[str, Tensor]) -> TaskState:
        rot, omega, jac, jdqd = link_orientation(parent, self.link, self.rotation_offset.to(parent.rotation.dtype))
        return TaskState(x=rot[:, None], xd=omega[:, None], J=jac[:, None], Jdqd=jdqd[:, None])


# ---------------------------------------------------------------------------------------------
# distance maps (docs/maths.md §3); obstacles are static unless ``moving=True``
# ---------------------------------------------------------------------------------------------
class DistanceToSpheres(TaskMap):
    """Control-point spheres × sphere obstacles → scalar distances, bank ``K = P·S``.

    ``x = ‖p − c‖ − R − r_cp``, ``J = nᵀ J_p``, ``J̇q̇ = nᵀ J̇_p q̇ + (‖ṗ‖² − (nᵀṗ)²)/‖p − c‖``
    (factored over the control points: local Jacobian ``nᵀ``, see :class:`TaskState`).
    Context: ``centers [B, S, 3]`` (m), ``radii [B, S]`` (m), ``mask [B, S]`` (1 = present).
    Entry ``k = p·S + s``.  Padding entries may hold any finite value; the mask removes them.

    ``moving=True`` makes the map time-varying, ``x(q, t) = ‖p(q) − c(t)‖ − R − r_cp``, for spheres whose centres
    move.  Optional context ``sphere_velocities [B, S, 3]`` (m/s, ``ċ``, world frame; a missing key is a zero
    rate).  With the relative velocity ``u̇ = ṗ − ċ``: ``ẋ = nᵀu̇``, the rate of the distance itself, so a damper
    sees a sphere closing in on a point at rest (``ẋ = J q̇ + ∂x/∂t``); the Jacobian stays ``nᵀ J_p``; the
    curvature (the part of ``ẍ`` that is not ``nᵀ J_p q̈``) is ``nᵀ J̇_p q̇ + (‖u̇‖² − (nᵀu̇)²)/‖p − c‖``, i.e. the
    centres' velocities held constant over the control tick (the tree is not told their accelerations).
    ``moving=False`` (the default, the paper's static spheres) ignores the key.
    """

    def __init__(
        self,
        centers_key: str = "sphere_centers",
        radii_key: str = "sphere_radii",
        mask_key: str = "sphere_mask",
        moving: bool = False,
        velocity_key: str = "sphere_velocities",
    ) -> None:
        super().__init__()
        self.centers_key, self.radii_key, self.mask_key = centers_key, radii_key, mask_key
        self.moving, self.velocity_key = bool(moving), velocity_key

    def context_spec(self) -> dict[str, tuple[int | str | None, ...]]:
        count = f"number of spheres ({self.centers_key})"
        spec = {self.centers_key: (count, 3), self.radii_key: (count,), self.mask_key: (count,)}
        if self.moving:
            spec[self.velocity_key] = (count, 3)
        return spec

    def optional_context(self) -> set[str]:
        return {self.mask_key, self.velocity_key}

    def context_domains(self) -> dict[str, str]:
        return {self.radii_key: ("nonnegative", self.mask_key), self.mask_key: ("unit_interval", None)}

    def forward(self, parent: TaskState, context: dict[str, Tensor]) -> TaskState:
        centers = context[self.centers_key]
        radii = context[self.radii_key]
        b, p_count, s_count = parent.batch, parent.size, centers.shape[1]
        diff = parent.x[:, :, None, :] - centers[:, None, :, :]  # [B, P, S, 3]
        dist = _safe_norm(diff)
        normal = diff / dist[..., None]
        x = dist - radii[:, None, :] - _radius(parent)[None, :, None]
        pd = parent.xd[:, :, None, :]
        velocity = context.get(self.velocity_key) if self.moving else None
        if velocity is not None:
            pd = pd - velocity[:, None, :, :]  # ṗ − ċ, [B, P, S, 3]
        n_pd = dot(normal, pd)
        curvature = (dot(pd, pd) - n_pd**2) / dist  # J̇_x ẋ_p of the distance itself
        mask = _bank_mask(context.get(self.mask_key), parent.mask, b, p_count, s_count, dist.device)
        return TaskState(
            x=x.reshape(b, -1, 1),
            xd=n_pd.reshape(b, -1, 1),
            mask=mask,
            parent=parent,
            local_J=normal[..., None, :],
            local_curvature=curvature[..., None],
        )


class SelfDistances(TaskMap):
    """Pairs of control-point spheres of the same robot → scalar distances, bank ``K`` = the number of pairs.

    For pair ``k = (a, b)``: ``x = ‖p_a − p_b‖ − r_a − r_b``, ``ẋ = nᵀ(ṗ_a − ṗ_b)`` with ``n = (p_a − p_b)/‖p_a − p_b‖``,
    ``J = nᵀ(J_a − J_b)`` and ``J̇q̇ = nᵀ(J̇_a q̇ − J̇_b q̇) + (‖u̇‖² − (nᵀu̇)²)/‖p_a − p_b‖``, ``u̇ = ṗ_a − ṗ_b``.  Both
    points move with ``q``, so the Jacobians are root-referred (not factored over one parent entry, as the obstacle
    distances are).  ``pairs [K, 2]``: indices into the parent's control points (:func:`self_collision_pairs`).
    """

    def __init__(self, pairs: Tensor) -> None:
        super().__init__()
        pairs = torch.as_tensor(pairs, dtype=torch.long)
        if pairs.ndim != 2 or pairs.shape[1] != 2 or bool((pairs[:, 0] == pairs[:, 1]).any()):
            raise ValueError(f"SelfDistances: 'pairs' must be [K, 2] indices of two different points, got shape {tuple(pairs.shape)}")
        self.register_buffer("pairs", pairs, persistent=False)

    def forward(self, parent: TaskState, context: dict[str, Tensor]) -> TaskState:
        if parent.J is None:
            raise ValueError("SelfDistances needs a points space with root-referred Jacobians (e.g. LinkPoints)")
        a, b = self.pairs[:, 0], self.pairs[:, 1]
        diff = parent.x[:, a] - parent.x[:, b]  # [B, K, 3]
        dist = _safe_norm(diff)
        normal = diff / dist[..., None]
        radius = _radius(parent)
        udot = parent.xd[:, a] - parent.xd[:, b]
        n_udot = dot(normal, udot)
        jac = torch.einsum("bki,bkin->bkn", normal, parent.J[:, a] - parent.J[:, b])[:, :, None, :]  # [B, K, 1, n]
        jdqd = dot(normal, parent.Jdqd[:, a] - parent.Jdqd[:, b]) + (dot(udot, udot) - n_udot**2) / dist
        mask = None if parent.mask is None else parent.mask[:, a] & parent.mask[:, b]
        x = dist - radius[a][None] - radius[b][None]
        return TaskState(x=x[..., None], xd=n_udot[..., None], J=jac, Jdqd=jdqd[..., None], mask=mask)


def self_collision_pairs(link_index: Tensor, radii: Tensor, world_centers: Tensor, min_link_gap: int = 2) -> Tensor:
    """``[K, 2]`` control-point pairs a self-collision leaf should guard: points on links at least ``min_link_gap``
    apart in the chain (a joint's neighbours touch by design), whose spheres are apart at the reference pose
    ``world_centers [P, 3]`` (a pair already overlapping there is the geometry's own, not a collision to avoid)."""
    link = torch.as_tensor(link_index)
    i, j = torch.triu_indices(len(link), len(link), offset=1)
    far_in_chain = (link[j] - link[i]).abs() >= min_link_gap
    gap = (world_centers[i] - world_centers[j]).norm(dim=-1) - radii[i] - radii[j]
    keep = far_in_chain & (gap > 0)
    return torch.stack([i[keep], j[keep]], dim=-1)


class DistanceToPlanes(TaskMap):
    """Control-point spheres × half-spaces → scalar distances, bank ``K = P·L``.

    ``x = nᵀ(p − c) − r_cp`` with the unit normal ``n`` pointing into free space (normalised
    here), ``J = nᵀ J_p``, ``J̇q̇ = nᵀ J̇_p q̇`` (factored over the control points).  Context: ``points [B, L, 3]``,
    ``normals [B, L, 3]``, ``mask [B, L]``, ``contact [B, L]`` (all but the points and normals optional).

    ``contact_points [P]`` (bool) marks the control points that may touch a plane whose ``contact`` entry is
    non-zero (the hand on a door panel it must grip): those point × plane pairs are masked off, so the
    planes guard the rest of the arm only.  Without ``contact_points`` or the ``contact`` key every pair counts.

    ``select`` picks the planes of the bank: ``"all"``, ``"ordinary"`` (those whose ``contact`` entry is 0) or
    ``"contact"`` (the flagged ones; none without the ``contact`` key), so two maps with their own dampers can
    split the planes between them (the door panel apart from the table).

    ``moving=True`` makes the map time-varying, ``x(q, t) = n(t)ᵀ(p(q) − c(t)) − r``, for rigid planes that move
    (the door panel swings towards the arm as it opens).  Optional context ``plane_velocities [B, L, 3]`` (m/s,
    the velocity ``ċ`` of each plane's point) and ``plane_angular_velocities [B, L, 3]`` (rad/s, ``ω``, so
    ``ṅ = ω × n``), world frame; a missing key is a zero rate.  Then ``ẋ = nᵀṗ + ṅᵀ(p − c) − nᵀċ``, the rate
    of the distance itself, so a damper sees a plane closing in on a point at rest (the chain rule of a
    time-varying task map, ``ẋ = J q̇ + ∂x/∂t``); the Jacobian stays ``nᵀ J_p``.  The curvature (the part of ``ẍ`` that
    is not ``J ẍ_p``) gains ``2ṅᵀṗ + n̈ᵀ(p − c) − 2ṅᵀċ`` with ``n̈ = ω × (ω × n)``, i.e. rates held constant
    over the control tick (the tree is not told the planes' accelerations).  ``moving=False`` (the default,
    the paper's static planes) ignores both keys.
    """

    SELECTIONS = ("all", "ordinary", "contact")

    def __init__(
        self,
        points_key: str = "plane_points",
        normals_key: str = "plane_normals",
        mask_key: str = "plane_mask",
        contact_key: str = "plane_hand_contact",
        contact_points: Tensor | None = None,
        select: str = "all",
        moving: bool = False,
        velocity_key: str = "plane_velocities",
        angular_velocity_key: str = "plane_angular_velocities",
    ) -> None:
        super().__init__()
        self.moving, self.velocity_key, self.angular_velocity_key = bool(moving), velocity_key, angular_velocity_key
        if select not in self.SELECTIONS:
            raise ValueError(f"DistanceToPlanes: select must be one of {list(self.SELECTIONS)}, got {select!r}")
        self.select = select
        self.points_key, self.normals_key, self.mask_key, self.contact_key = points_key, normals_key, mask_key, contact_key
        if contact_points is not None:
            contact_points = torch.as_tensor(contact_points, dtype=torch.bool).reshape(-1)
        self.register_buffer("contact_points", contact_points, persistent=False)

    def context_spec(self) -> dict[str, tuple[int | str | None, ...]]:
        count = f"number of planes ({self.points_key})"
        spec = {self.points_key: (count, 3), self.normals_key: (count, 3), self.mask_key: (count,)}
        if self.contact_points is not None or self.select != "all":
            spec[self.contact_key] = (count,)
        if self.moving:
            spec[self.velocity_key] = (count, 3)
            spec[self.angular_velocity_key] = (count, 3)
        return spec

    def optional_context(self) -> set[str]:
        return {self.mask_key, self.contact_key, self.velocity_key, self.angular_velocity_key}

    def context_domains(self) -> dict[str, str]:
        return {self.normals_key: ("nonzero_vectors", self.mask_key), self.mask_key: ("unit_interval", None)}

    def forward(self, parent: TaskState, context: dict[str, Tensor]) -> TaskState:
        points = context[self.points_key]
        normals = context[self.normals_key]
        normals = normals / _safe_norm(normals)[..., None]
        b, p_count, l_count = parent.batch, parent.size, points.shape[1]
        radius = _radius(parent)
        # nᵀ(p − c) = p·n − c·n as one batched matmul over the points
        n_t = normals.transpose(1, 2)  # [B, 3, L]
        x = parent.x @ n_t - dot(points, normals)[:, None, :] - radius[None, :, None]
        xd = parent.xd @ n_t
        curvature = torch.zeros_like(x)
        if self.moving:
            xd, curvature = self._plane_motion(parent, context, points, normals, xd, curvature)
        plane_mask = context.get(self.mask_key)
        flagged = self._flagged(context, b, l_count, x.device)  # [B, L] bool, or None when not needed
        if flagged is not None and self.select != "all":
            chosen = flagged if self.select == "contact" else ~flagged
            plane_mask = chosen if plane_mask is None else (plane_mask != 0) & chosen
        mask = _bank_mask(plane_mask, parent.mask, b, p_count, l_count, x.device)
        if flagged is not None and self.contact_points is not None:
            if self.contact_points.shape[0] != p_count:
                n_flags = self.contact_points.shape[0]
                raise ValueError(f"DistanceToPlanes: contact_points has {n_flags} entries for {p_count} control points")
            free = (self.contact_points[None, :, None] & flagged[:, None, :]).reshape(b, p_count * l_count)
            mask = ~free if mask is None else mask & ~free
        return TaskState(
            x=x.reshape(b, -1, 1),
            xd=xd.reshape(b, -1, 1),
            mask=mask,
            parent=parent,
            local_J=normals[:, None, :, None, :].expand(b, p_count, l_count, 1, 3),
            local_curvature=curvature[..., None],
        )

    def _plane_motion(
        self, parent: TaskState, context: dict[str, Tensor], points: Tensor, normals: Tensor, xd: Tensor, curvature: Tensor
    ) -> tuple[Tensor, Tensor]:
        """Add the planes' own motion to ``xd`` and ``curvature`` (both ``[B, P, L]``); see the class docstring."""
        velocity = context.get(self.velocity_key)
        omega = context.get(self.angular_velocity_key)
        if omega is not None:
            n_dot = cross(omega, normals)  # [B, L, 3]
            n_ddot = cross(omega, n_dot)
            offset = parent.x[:, :, None, :] - points[:, None, :, :]  # p − c, [B, P, L, 3]
            xd = xd + dot(offset, n_dot[:, None])
            curvature = curvature + 2.0 * (parent.xd @ n_dot.transpose(1, 2)) + dot(offset, n_ddot[:, None])
            if velocity is not None:
                curvature = curvature - 2.0 * dot(n_dot, velocity)[:, None, :]
        if velocity is not None:
            xd = xd - dot(normals, velocity)[:, None, :]
        return xd, curvature

    def _flagged(self, context: dict[str, Tensor], b: int, l_count: int, device: torch.device) -> Tensor | None:
        """``[B, L]`` bool: the planes flagged in ``contact_key`` (none flagged without the key); ``None`` when this
        map neither selects planes nor frees points."""
        if self.select == "all" and self.contact_points is None:
            return None
        contact = context.get(self.contact_key)
        return contact != 0 if contact is not None else torch.zeros(b, l_count, dtype=torch.bool, device=device)


def _radius(points: TaskState) -> Tensor:
    """``[P]`` control-sphere radii of a points space (zeros for bare points)."""
    radius = points.extras.get("radius")
    return radius if radius is not None else torch.zeros(points.size, dtype=points.xd.dtype, device=points.xd.device)


def _bank_mask(obstacle_mask: Tensor | None, point_mask: Tensor | None, b: int, p: int, s: int, device: torch.device) -> Tensor | None:
    """Mask of the ``[B, P·S]`` bank from an obstacle mask ``[B, S]`` and a point mask ``[B, P]``."""
    if obstacle_mask is None and point_mask is None:
        return None
    mask = torch.ones(b, p, s, dtype=torch.bool, device=device)
    if obstacle_mask is not None:
        mask = mask & (obstacle_mask[:, None, :] != 0)
    if point_mask is not None:
        mask = mask & point_mask[:, :, None]
    return mask.reshape(b, p * s)
