"""Building blocks of a task scene: the robot's ``MjSpec`` plus floor, lights, obstacle and marker slots, sensors.

One compiled ``MjModel`` is shared by all N environments of a batch, so everything that differs
between environments (obstacle and via-point positions) lives in **mocap** bodies, whose poses are
per-``MjData`` state.  Obstacle spheres have fixed radii (``geom_size`` is model data): a scene's radii are
chosen when its model is built (:class:`envs.scene_spec.SceneSpec`).

Collision filtering (MuJoCo collides two geoms when ``contype_a & conaffinity_b`` or
``contype_b & conaffinity_a`` is non-zero).  The robot's capsules are ``contype = conaffinity = 1``
(``jaco2.xml``); the floor and the obstacles use other ``contype`` bits with ``conaffinity = 1`` so
they both collide with the robot but never with each other (a parked sphere sits below the floor
and would otherwise be a permanent, useless floor contact).
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence

import mujoco
import numpy as np

from rmp_torch.robots.serial_robot import SerialRobot

#: Where unused obstacle / marker mocap bodies wait, m (world): far below the floor, out of reach.
PARKED_POSITION = (0.0, 0.0, -10.0)
#: Radius of the paper's obstacle spheres, m (:data:`envs.scene_spec.PAPER_SCENE`'s); a scene's own radii are its spec's.
OBSTACLE_RADIUS = 0.05
FLOOR_CONTYPE = 2
OBSTACLE_CONTYPE = 4

#: Sensors the base environment reads, in this order at the start of ``sensordata`` (world frame):
#: joint positions and velocities of the arm, then the end-effector site's position, quaternion
#: (w x y z), linear and angular velocity and rotation columns, then the robot-contact sensor.
SENSOR_Q = "rmp_q"
SENSOR_QD = "rmp_qd"
SENSOR_EE_POS = "rmp_ee_pos"
SENSOR_EE_QUAT = "rmp_ee_quat"
SENSOR_EE_LINVEL = "rmp_ee_linvel"
SENSOR_EE_ANGVEL = "rmp_ee_angvel"
SENSOR_EE_XAXIS = "rmp_ee_xaxis"
SENSOR_EE_YAXIS = "rmp_ee_yaxis"
SENSOR_EE_ZAXIS = "rmp_ee_zaxis"
SENSOR_ROBOT_CONTACT = "rmp_robot_contacts"

# MuJoCo contact-sensor parameters (intprm = [data bits, reduce, num]): data "found"=1, "force"=2;
# reduce "maxforce"=2.
_CONTACT_FOUND, _CONTACT_FORCE, _REDUCE_MAXFORCE = 1, 2, 2


def obstacle_body_name(index: int) -> str:
    return f"obstacle_{index}"


def obstacle_geom_name(index: int) -> str:
    return f"obstacle_{index}_geom"


def marker_body_name(prefix: str, index: int) -> str:
    return f"{prefix}_{index}"


def robot_scene_spec(
    robot: SerialRobot, base_pos: Sequence[float] = (0.0, 0.0, 0.0), base_quat: Sequence[float] = (1.0, 0.0, 0.0, 0.0)
) -> mujoco.MjSpec:
    """The robot's spec with its base at ``base_pos`` (m, world) / ``base_quat`` (w x y z), a floor plane
    at ``z = 0``, lights, a 2 ms time step (the VICES simulation rate) and the sensors of :func:`add_robot_sensors`
    (added first, so they lead ``sensordata``)."""
    spec = robot.spec(np.asarray(base_pos, dtype=np.float64), np.asarray(base_quat, dtype=np.float64))
    spec.option.timestep = 0.002
    add_floor(spec)
    add_lights(spec)
    add_robot_sensors(spec, robot)
    return spec


def add_floor(spec: mujoco.MjSpec, name: str = "floor") -> mujoco.MjsGeom:
    """An infinite plane at ``z = 0`` (its drawn size is 2 m × 2 m)."""
    return spec.worldbody.add_geom(
        name=name,
        type=mujoco.mjtGeom.mjGEOM_PLANE,
        size=[2.0, 2.0, 0.05],
        rgba=[0.8, 0.8, 0.8, 1.0],
        contype=FLOOR_CONTYPE,
        conaffinity=1,
    )


def add_lights(spec: mujoco.MjSpec) -> None:
    """A key light above the workspace and a dimmer fill light."""
    spec.worldbody.add_light(name="key_light", pos=[0.5, -0.5, 2.0], dir=[-0.2, 0.2, -1.0], diffuse=[0.7, 0.7, 0.7])
    spec.worldbody.add_light(name="fill_light", pos=[-1.0, 1.0, 1.5], dir=[0.5, -0.5, -1.0], diffuse=[0.3, 0.3, 0.3])


def add_obstacle_slots(spec: mujoco.MjSpec, n: int = 2, radius: float | Sequence[float] = OBSTACLE_RADIUS) -> list[str]:
    """``n`` mocap bodies, each with a collidable sphere of ``radius`` m (one for all, or ``[n]`` per slot), parked
    at :data:`PARKED_POSITION`.

    Returns the body names (``obstacle_0`` …), in slot order.
    """
    radii = np.broadcast_to(np.asarray(radius, dtype=np.float64), (n,)) if n else np.zeros(0)
    if not (np.all(np.isfinite(radii)) and np.all(radii > 0)):
        raise ValueError(f"'radius' of the obstacle slots must be finite and > 0 (m), got {radius!r}")
    names = []
    for i, radius in enumerate(radii.tolist()):
        body = spec.worldbody.add_body(name=obstacle_body_name(i), mocap=True, pos=list(PARKED_POSITION))
        body.add_geom(
            name=obstacle_geom_name(i),
            type=mujoco.mjtGeom.mjGEOM_SPHERE,
            size=[radius, 0.0, 0.0],
            rgba=[0.9, 0.2, 0.2, 1.0],
            contype=OBSTACLE_CONTYPE,
            conaffinity=1,
        )
        names.append(body.name)
    return names


def add_marker_slots(
    spec: mujoco.MjSpec, n: int, prefix: str = "via", radius: float = 0.02, rgba: Sequence[float] = (0.2, 0.8, 0.2, 0.6)
) -> list[str]:
    """``n`` mocap bodies carrying a visual-only site (sites never collide), parked out of sight."""
    names = []
    for i in range(n):
        body = spec.worldbody.add_body(name=marker_body_name(prefix, i), mocap=True, pos=list(PARKED_POSITION))
        body.add_site(name=f"{prefix}_{i}_site", type=mujoco.mjtGeom.mjGEOM_SPHERE, size=[radius, 0.0, 0.0], rgba=list(rgba))
        names.append(body.name)
    return names


def add_robot_sensors(spec: mujoco.MjSpec, robot: SerialRobot) -> None:
    """The sensors of the arm's state (see the ``SENSOR_*`` names), copied in one block per tick.

    ``rmp_robot_contacts`` counts the contacts that involve a robot geom (``found``) and reports the
    largest one's force: it lets the env skip its exact (Python) contact classification on ticks
    where the only contacts are between other bodies (a block on a table, a door in its frame).
    Its ``found`` is computed with the forces, in ``mj_step2``, for the contacts being solved.
    """
    joint, site = mujoco.mjtObj.mjOBJ_JOINT, mujoco.mjtObj.mjOBJ_SITE
    for name in robot.joint_names:
        spec.add_sensor(name=f"{SENSOR_Q}_{name}", type=mujoco.mjtSensor.mjSENS_JOINTPOS, objtype=joint, objname=name)
    for name in robot.joint_names:
        spec.add_sensor(name=f"{SENSOR_QD}_{name}", type=mujoco.mjtSensor.mjSENS_JOINTVEL, objtype=joint, objname=name)
    for name, kind in (
        (SENSOR_EE_POS, mujoco.mjtSensor.mjSENS_FRAMEPOS),
        (SENSOR_EE_QUAT, mujoco.mjtSensor.mjSENS_FRAMEQUAT),
        (SENSOR_EE_LINVEL, mujoco.mjtSensor.mjSENS_FRAMELINVEL),
        (SENSOR_EE_ANGVEL, mujoco.mjtSensor.mjSENS_FRAMEANGVEL),
        (SENSOR_EE_XAXIS, mujoco.mjtSensor.mjSENS_FRAMEXAXIS),
        (SENSOR_EE_YAXIS, mujoco.mjtSensor.mjSENS_FRAMEYAXIS),
        (SENSOR_EE_ZAXIS, mujoco.mjtSensor.mjSENS_FRAMEZAXIS),
    ):
        spec.add_sensor(name=name, type=kind, objtype=site, objname=robot.ee_site)
    spec.add_sensor(
        name=SENSOR_ROBOT_CONTACT,
        type=mujoco.mjtSensor.mjSENS_CONTACT,
        objtype=mujoco.mjtObj.mjOBJ_XBODY,  # the subtree of the robot's base
        objname=robot.base_body,
        intprm=[_CONTACT_FOUND | _CONTACT_FORCE, _REDUCE_MAXFORCE, 1],
    )


def add_pair_contact_sensor(spec: mujoco.MjSpec, name: str, geom1: str, geom2: str) -> None:
    """A sensor counting the contacts between two named geoms (``found``)."""
    geom = mujoco.mjtObj.mjOBJ_GEOM
    spec.add_sensor(
        name=name,
        type=mujoco.mjtSensor.mjSENS_CONTACT,
        objtype=geom,
        objname=geom1,
        reftype=geom,
        refname=geom2,
        intprm=[_CONTACT_FOUND, 0, 1],
    )


def subtree_body_ids(model: mujoco.MjModel, root: str) -> np.ndarray:
    """``[k]`` ids of body ``root`` and all its descendants."""
    root_id = model.body(root).id
    inside = np.zeros(model.nbody, dtype=bool)
    inside[root_id] = True
    # bodies are numbered parents-first, so one forward pass closes the subtree
    for b in range(root_id + 1, model.nbody):
        inside[b] = inside[model.body_parentid[b]]
    return np.flatnonzero(inside)


def robot_geom_mask(model: mujoco.MjModel, robot: SerialRobot) -> np.ndarray:
    """``[ngeom]`` bool: geoms of the robot (its base body and every body below it — links, hand, fingers)."""
    return np.isin(model.geom_bodyid, subtree_body_ids(model, robot.base_body))


def geom_ids(model: mujoco.MjModel, names: Iterable[str]) -> np.ndarray:
    """``[k]`` geom ids of ``names`` (``KeyError`` naming an unknown geom)."""
    ids = []
    for name in names:
        gid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, name)
        if gid < 0:
            raise KeyError(f"unknown geom '{name}'")
        ids.append(gid)
    return np.asarray(ids, dtype=np.int64)


def collision_pair_table(model: mujoco.MjModel, robot_mask: np.ndarray, allowed_pairs: Iterable[tuple[str, str]] = ()) -> np.ndarray:
    """``[ngeom, ngeom]`` bool: does a contact between geoms ``a`` and ``b`` count as a collision?

    Yes when at least one of them is a robot geom (robot–world, robot–obstacle and robot self-contacts,
    which MuJoCo already drops for parent–child links), unless the pair is in ``allowed_pairs``
    (e.g. the hand on a door handle).  Symmetric.
    """
    table = robot_mask[:, None] | robot_mask[None, :]
    for names in allowed_pairs:
        a, b = geom_ids(model, names)
        table[a, b] = table[b, a] = False
    return table
