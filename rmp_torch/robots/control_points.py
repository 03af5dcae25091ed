"""Control points: spheres covering a robot's collision geoms.

A capsule of radius ``r`` around the segment ``a → b`` (length ``L``) is covered by ``n``
spheres centred on the segment at ``a + t (b − a)``, ``t = 0, 1/(n−1), …, 1``, all of radius
``sqrt(r² + (h/2)²)`` with ``h = L/(n−1)``: a surface point on the cylinder part lies at axial
distance ≤ h/2 and radial distance r from the nearest centre, and a point on a hemispherical cap
lies at distance r from an end centre.  ``n = max(2, ceil(L · density) + 1)``, so ``density``
(spheres per metre of capsule axis) bounds the spacing ``h ≤ 1/density``.

The other primitive collision geoms are covered through a capsule that contains them
(:func:`containing_capsule`): a sphere is its own control point; a cylinder (radius ``r``, half-length
``h``) lies in the capsule of the same ``r`` and ``h``; a box (half-sizes ``s₁ ≥ s₂ ≥ s₃`` after sorting) in the
capsule along its longest axis with half-length ``s₁`` and radius ``√(s₂² + s₃²)``; an ellipsoid (semi-axes
``a ≥ b ≥ c``) in the capsule along ``a`` with half-length ``a − b`` and radius ``b``.  The cover may reach beyond a
box or a cylinder by at most the capsule's radius at its ends (and ``√(s₂²+s₃²) − s₃`` across a flat box), never
less than the geom.  A mesh (or any other) collision geom on a link is an error: a robot whose collision geometry
the tree cannot see would get no collision avoidance there, silently.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import mujoco
import numpy as np


@dataclass(frozen=True)
class ControlPoints:
    """Spheres rigidly attached to robot links.

    Attributes:
        link_index: ``[P]`` index of the carrying link in the robot's moving-link list (0-based,
            link ``k`` is moved by joints ``0..k``).
        local_centers: ``[P, 3]`` sphere centres in the carrying link's body frame, metres.
        radii: ``[P]`` sphere radii, metres.
        geom_names: ``[P]`` name of the MuJoCo geom each sphere covers.
    """

    link_index: np.ndarray
    local_centers: np.ndarray
    radii: np.ndarray
    geom_names: tuple[str, ...]

    def __len__(self) -> int:
        return int(self.link_index.shape[0])


def capsule_segments(model: mujoco.MjModel, body_ids: list[int]) -> list[tuple[int, str, np.ndarray, np.ndarray, float]]:
    """Capsule geoms of the given bodies as ``(body_position_in_list, geom_name, a, b, radius)``.

    ``a`` and ``b`` are the segment end points in the body frame (metres).
    """
    segments = []
    for slot, body_id in enumerate(body_ids):
        for geom_id in range(model.ngeom):
            if model.geom_bodyid[geom_id] != body_id or model.geom_type[geom_id] != mujoco.mjtGeom.mjGEOM_CAPSULE:
                continue
            radius, half_length = float(model.geom_size[geom_id, 0]), float(model.geom_size[geom_id, 1])
            rot = np.zeros(9)
            mujoco.mju_quat2Mat(rot, model.geom_quat[geom_id])
            axis = rot.reshape(3, 3)[:, 2]  # a capsule's axis is its geom frame's z
            centre = model.geom_pos[geom_id]
            segments.append((slot, model.geom(geom_id).name, centre - half_length * axis, centre + half_length * axis, radius))
    return segments


def _is_collision_geom(model: mujoco.MjModel, geom_id: int) -> bool:
    return bool(model.geom_contype[geom_id] or model.geom_conaffinity[geom_id])


def containing_capsule(model: mujoco.MjModel, geom_id: int) -> tuple[np.ndarray, np.ndarray, float]:
    """``(a, b, radius)``: a capsule (segment ``a → b`` in the body frame, m) containing the primitive geom ``geom_id``
    (module docstring); ``a == b`` for a sphere.  Raises ``ValueError`` naming a geom type it cannot cover."""
    kind = int(model.geom_type[geom_id])
    size = np.asarray(model.geom_size[geom_id], dtype=np.float64)
    rot = np.zeros(9)
    mujoco.mju_quat2Mat(rot, model.geom_quat[geom_id])
    frame = rot.reshape(3, 3)  # columns: the geom's axes in the body frame
    centre = np.asarray(model.geom_pos[geom_id], dtype=np.float64)
    if kind == mujoco.mjtGeom.mjGEOM_SPHERE:
        return centre.copy(), centre.copy(), float(size[0])
    if kind in (mujoco.mjtGeom.mjGEOM_CAPSULE, mujoco.mjtGeom.mjGEOM_CYLINDER):
        axis, half, radius = frame[:, 2], float(size[1]), float(size[0])
    elif kind == mujoco.mjtGeom.mjGEOM_BOX:
        order = np.argsort(-size[:3])
        axis, half = frame[:, order[0]], float(size[order[0]])
        radius = float(np.hypot(size[order[1]], size[order[2]]))
    elif kind == mujoco.mjtGeom.mjGEOM_ELLIPSOID:
        order = np.argsort(-size[:3])
        axis = frame[:, order[0]]
        half, radius = float(size[order[0]] - size[order[1]]), float(size[order[1]])
    else:
        name = model.geom(geom_id).name or f"geom {geom_id}"
        kind_name = mujoco.mjtGeom(kind).name.removeprefix("mjGEOM_").lower()
        raise ValueError(
            f"collision geom '{name}' is a {kind_name}: control points cover sphere, capsule, cylinder, box and ellipsoid "
            "geoms; give the link a primitive collision geom (e.g. a capsule around the mesh) or pass control points"
        )
    return centre - half * axis, centre + half * axis, radius


def control_points_from_geoms(model: mujoco.MjModel, body_ids: list[int], density: float = 20.0) -> ControlPoints:
    """Cover the collision geoms of ``body_ids`` with spheres: capsules (collision or not, as they always were) and the
    other primitives through :func:`containing_capsule`; a non-primitive collision geom raises (module docstring)."""
    if not density > 0 or not math.isfinite(density):
        raise ValueError(f"control point 'density' must be a positive finite number of spheres per metre, got {density!r}")
    links, centres, radii, names = [], [], [], []
    for slot, body_id in enumerate(body_ids):
        for geom_id in range(model.ngeom):
            if model.geom_bodyid[geom_id] != body_id:
                continue
            capsule = int(model.geom_type[geom_id]) == mujoco.mjtGeom.mjGEOM_CAPSULE
            if not capsule and not _is_collision_geom(model, geom_id):
                continue  # visual only
            a, b, radius = containing_capsule(model, geom_id)
            _cover(slot, model.geom(geom_id).name, a, b, radius, density, links, centres, radii, names)
    return _control_points(links, centres, radii, names)


def _cover(slot: int, name: str, a: np.ndarray, b: np.ndarray, radius: float, density: float, *out: list) -> None:
    """Append the spheres covering capsule ``a → b`` of ``radius`` to the lists ``out`` (links, centres, radii, names)."""
    links, centres, radii, names = out
    length = float(np.linalg.norm(b - a))
    if length == 0.0:
        links.append(slot), centres.append(a), radii.append(radius), names.append(name)
        return
    n = max(2, math.ceil(length * density) + 1)
    spacing = length / (n - 1)
    sphere_radius = math.sqrt(radius**2 + (spacing / 2) ** 2)
    for t in np.linspace(0.0, 1.0, n):
        links.append(slot)
        centres.append(a + t * (b - a))
        radii.append(sphere_radius)
        names.append(name)


def _control_points(links: list, centres: list, radii: list, names: list) -> ControlPoints:
    return ControlPoints(
        link_index=np.asarray(links, dtype=np.int64),
        local_centers=np.asarray(centres, dtype=np.float64).reshape(-1, 3),
        radii=np.asarray(radii, dtype=np.float64),
        geom_names=tuple(names),
    )


def control_points_from_capsules(model: mujoco.MjModel, body_ids: list[int], density: float = 20.0) -> ControlPoints:
    """Cover every capsule geom of ``body_ids`` with spheres (see module docstring).

    Args:
        model: compiled MuJoCo model.
        body_ids: MuJoCo body ids of the moving links, in chain order.
        density: spheres per metre of capsule axis (> 0); spacing ``h ≤ 1/density``.
    """
    if not density > 0 or not math.isfinite(density):
        raise ValueError(f"control point 'density' must be a positive finite number of spheres per metre, got {density!r}")
    links, centres, radii, names = [], [], [], []
    for slot, name, a, b, radius in capsule_segments(model, body_ids):
        _cover(slot, name, a, b, radius, density, links, centres, radii, names)
    return _control_points(links, centres, radii, names)
