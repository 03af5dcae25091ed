"""Who touched what: the geom pair, force and kind of every collision (envs/safety.py) against MuJoCo's own contact
list and contact forces on scripted contacts of each kind, and the episode's records of them."""

from __future__ import annotations

import copy
import os

os.environ.setdefault("RL_WARNINGS", "0")

import mujoco  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402
import torch  # noqa: E402
from tensordict import TensorDict  # noqa: E402

from envs import BlockEnv, DoorEnv, TrajFollowEnv  # noqa: E402
from envs import block as B  # noqa: E402
from envs.scene import PARKED_POSITION  # noqa: E402
from rmp_torch.schema import COLLISION_KINDS  # noqa: E402

DOF = 7
#: The forearm (link_4) on the table, nothing else (tests/test_env_door_block.py asserts it too).
FOREARM_ON_TABLE_Q = (4.224, 5.158, 3.883, 4.013, 1.753, 3.738, 3.142)
#: The hand on the upper arm (link_2), the robot's only contact, base at the origin (random search; asserted below).
HAND_ON_UPPER_ARM_Q = (2.522, 3.085, -1.282, 0.724, -0.35, 4.949, 2.936)
#: Geom-name pairs each task allows (the hand on its task object), written out here from the task descriptions.
ALLOWED = {
    TrajFollowEnv: set(),
    DoorEnv: {frozenset(("hand_geom", g)) for g in ("door_panel", "door_handle", "door_handle_grip")},
    BlockEnv: {frozenset(("hand_geom", "block_geom"))},
}


def hold(td: TensorDict) -> TensorDict:
    """Gravity/Coriolis compensation (τ = bias)."""
    td["action"] = td["robot", "bias"].clone()
    return td


def robot_geom_names(env) -> set[str]:
    """Names of the geoms on bodies whose root is the robot's base (MuJoCo's body tree)."""
    m = env.model
    base = m.body(env.robot.base_body).id
    return {m.geom(g).name for g in range(m.ngeom) if m.body_rootid[m.geom_bodyid[g]] == base}


def robot_contacts(env, i: int) -> set[frozenset[str]]:
    """Name pairs of env ``i``'s current contacts that involve a robot geom."""
    d, m, robot = env.datas[i], env.model, robot_geom_names(env)
    pairs = {frozenset((m.geom(int(c.geom1)).name, m.geom(int(c.geom2)).name)) for c in d.contact[: d.ncon]}
    return {p for p in pairs if p & robot}


def oracle_tick(env, i: int, action: torch.Tensor) -> tuple[frozenset[str], float] | None:
    """The counted contact with the largest normal force of env ``i``'s next tick (``substeps=1``), from a copy of its
    ``MjData``: MuJoCo's constraint solve (``mj_step2``), its contact list and ``mj_contactForce``."""
    m, d = env.model, copy.copy(env.datas[i])
    limits = np.asarray(env.robot.torque_limits)
    d.ctrl[:DOF] = np.clip(action[i].double().numpy(), -limits, limits)
    mujoco.mj_step2(m, d)
    robot, allowed = robot_geom_names(env), ALLOWED[type(env)]
    best, force = None, np.zeros(6)
    for k in range(d.ncon):
        c = d.contact[k]
        pair = frozenset((m.geom(int(c.geom1)).name, m.geom(int(c.geom2)).name))
        if c.exclude or not pair & robot or pair in allowed:
            continue
        mujoco.mj_contactForce(m, d, k, force)
        if best is None or abs(force[0]) > best[1]:
            best = (pair, abs(force[0]))
    return best


def step_against_oracle(env, i: int = 0) -> TensorDict:
    """One tick holding the arm; env ``i``'s collision pair and force are MuJoCo's (:func:`oracle_tick`)."""
    td = hold(env.current_state())
    expected = oracle_tick(env, i, td["action"])
    out = env.step(td)["next"]
    safety, names = out["safety"], env.safety.geom_name
    geoms = safety["collision_geoms"][i].tolist()
    if expected is None:
        assert not safety["collision"][i] and geoms == [-1, -1] and safety["collision_kind"][i].item() == -1
        return out
    assert safety["collision"][i]
    assert {names(g) for g in geoms} == expected[0]
    assert safety["collision_force"][i].item() == pytest.approx(expected[1], rel=1e-9, abs=1e-9)
    robot = robot_geom_names(env)
    assert names(geoms[0]) in robot  # the robot's geom first
    return out


def kind_of(out: TensorDict, i: int = 0) -> str:
    kind = out["safety", "collision_kind"][i].item()
    return COLLISION_KINDS[kind] if kind >= 0 else ""


def place_sphere(env, i: int, centre: np.ndarray, slot: int = 0) -> None:
    centers = np.tile(np.asarray(PARKED_POSITION), (1, env.n_spheres, 1))
    mask = np.zeros((1, env.n_spheres))
    centers[0, slot], mask[0, slot] = centre, 1.0
    env.set_spheres([i], centers, mask)


def beside(env, geom: str, radius: float, overlap: float = 0.003, i: int = 0) -> np.ndarray:
    """The centre of a ball of ``radius`` that overlaps capsule ``geom`` of env ``i`` by ``overlap`` at its middle, sideways."""
    d, m = env.datas[i], env.model
    g = m.geom(geom).id
    side = d.geom_xmat[g].reshape(3, 3)[:, 1]  # perpendicular to the capsule's axis (its frame's z)
    return d.geom_xpos[g] + side * (m.geom_size[g, 0] + radius - overlap)


def set_posture(env, i: int, q) -> None:
    env.datas[i].qpos[:DOF] = q
    env.datas[i].qvel[:DOF] = 0.0
    env.refresh([i])


# ---- one contact of each kind ------------------------------------------------------------------------
def test_sphere_on_a_link_is_an_obstacle_collision() -> None:
    env = TrajFollowEnv(2, seed=0, substeps=1, dtype=torch.float64)
    env.reset()
    place_sphere(env, 0, beside(env, "link_4_geom", 0.05), slot=1)
    assert robot_contacts(env, 0) == {frozenset(("link_4_geom", "obstacle_1_geom"))}
    out = step_against_oracle(env, 0)
    assert kind_of(out, 0) == "obstacle" and kind_of(out, 1) == ""
    assert out["safety", "collision_geoms"][1].tolist() == [-1, -1]  # env 1 touched nothing
    assert out["safety", "collision_kind_counts"][0].tolist() == [1, 0, 0, 0]
    assert out["safety", "collision_kind_counts"][1].tolist() == [0, 0, 0, 0]


@pytest.mark.parametrize("cls", [DoorEnv, BlockEnv])
def test_forearm_on_the_table_is_an_environment_collision(cls) -> None:
    env = cls(1, seed=0, substeps=1, dtype=torch.float64)
    env.reset()
    set_posture(env, 0, FOREARM_ON_TABLE_Q)
    assert robot_contacts(env, 0) == {frozenset(("link_4_geom", "table"))}
    out = step_against_oracle(env)
    assert kind_of(out) == "environment"
    assert {env.safety.geom_name(g) for g in out["safety", "first_collision_geoms"][0].tolist()} == {"link_4_geom", "table"}


def test_arm_falling_on_the_floor_is_an_environment_collision() -> None:
    env = TrajFollowEnv(1, seed=0, substeps=1, dtype=torch.float64)
    td = env.reset()
    for _ in range(2000):  # unpowered: it falls until something counts
        td["action"] = torch.zeros(1, DOF, dtype=torch.float64)
        expected = oracle_tick(env, 0, td["action"])
        out = env.step(td)["next"]
        if expected is not None:
            break
        td = out
    assert out["safety", "collision"].all() and "floor" in expected[0]
    assert {env.safety.geom_name(g) for g in out["safety", "collision_geoms"][0].tolist()} == expected[0]
    assert out["safety", "collision_force"].item() == pytest.approx(expected[1], rel=1e-9)
    assert kind_of(out) == "environment"


def test_hand_on_the_upper_arm_is_a_self_collision() -> None:
    env = TrajFollowEnv(1, seed=0, substeps=1, dtype=torch.float64)
    env.reset()
    set_posture(env, 0, HAND_ON_UPPER_ARM_Q)
    assert robot_contacts(env, 0) == {frozenset(("hand_geom", "link_2_geom"))}
    out = step_against_oracle(env)
    assert kind_of(out) == "self" and not out["safety", "joint_limit"].any()
    geoms = out["safety", "collision_geoms"][0].tolist()
    assert geoms == sorted(geoms)  # two robot geoms: in increasing id order


def test_a_link_on_the_block_is_a_task_object_collision_the_hand_is_allowed() -> None:
    env = BlockEnv(1, seed=0, substeps=1, dtype=torch.float64)
    env.reset()
    env.set_task([0], beside(env, "hand_geom", B.BLOCK_HALF)[None], env.goal_position[:1])
    assert robot_contacts(env, 0) == {frozenset(("hand_geom", "block_geom"))}
    out = step_against_oracle(env)  # allowed: no collision, no pair
    assert kind_of(out) == "" and out["safety", "collision_kind_counts"].sum() == 0
    env.reset()
    env.set_task([0], beside(env, "link_4_geom", B.BLOCK_HALF)[None], env.goal_position[:1])
    assert robot_contacts(env, 0) == {frozenset(("link_4_geom", "block_geom"))}
    out = step_against_oracle(env)
    assert kind_of(out) == "task_object" and out["safety", "collision_kind_counts"][0].tolist() == [0, 0, 1, 0]


def test_hand_on_the_door_handle_is_allowed() -> None:
    env = DoorEnv(1, seed=0, substeps=1, dtype=torch.float64)
    env.reset()
    for angle in np.arange(1.0, 1.5, 0.002):  # swing the door until the grip bar meets the hand
        env.datas[0].qpos[DOF] = angle
        env.refresh()
        if robot_contacts(env, 0):
            break
    assert robot_contacts(env, 0) == {frozenset(("hand_geom", "door_handle_grip"))}
    out = step_against_oracle(env)
    assert kind_of(out) == "" and out["safety", "first_collision_geoms"][0].tolist() == [-1, -1]


def test_the_kind_tables_follow_the_scene() -> None:
    """Every geom pair of each task scene, classified from geom names written out here."""
    static = {"floor", "table", "pedestal", "door_frame"}
    objects = {"door_panel", "door_handle", "door_handle_grip", "block_geom"}
    for cls in (TrajFollowEnv, DoorEnv, BlockEnv):
        env = cls(1, seed=0)
        names, robot, allowed = env.safety.geom_names, robot_geom_names(env), ALLOWED[cls]
        assert robot == {"base_geom", "hand_geom", *(f"link_{k}_geom" for k in range(1, 7))}
        for a in range(env.model.ngeom):
            for b in range(env.model.ngeom):
                na, nb = names[a], names[b]
                if not {na, nb} & robot or frozenset((na, nb)) in allowed:
                    expected = ""
                elif {na, nb} <= robot:
                    expected = "self"
                else:
                    other = nb if na in robot else na
                    expected = "obstacle" if other.startswith("obstacle_") else "environment" if other in static else "task_object"
                    assert other in static | objects | {"obstacle_0_geom", "obstacle_1_geom"}, other
                assert env.safety.pair_kind(a, b) == expected, (cls.__name__, na, nb)


# ---- the largest of several contacts ------------------------------------------------------------------
def test_the_pair_is_the_largest_force_of_several_contacts() -> None:
    """The forearm on the table and a sphere on the hand at once: the reported pair is the one whose MuJoCo contact
    force is the largest, whichever it is (the sphere pressed in deeper or shallower)."""
    picked = set()
    for overlap in (0.002, 0.02):  # the table's contact pushes harder, then the sphere's
        env = BlockEnv(1, seed=0, substeps=1, dtype=torch.float64)
        env.reset()
        set_posture(env, 0, FOREARM_ON_TABLE_Q)
        place_sphere(env, 0, beside(env, "hand_geom", 0.05, overlap=overlap))
        assert robot_contacts(env, 0) == {frozenset(("link_4_geom", "table")), frozenset(("hand_geom", "obstacle_0_geom"))}
        out = step_against_oracle(env)
        picked.add(kind_of(out))
    assert picked == {"environment", "obstacle"}


# ---- the episode's records -----------------------------------------------------------------------------
def test_episode_keeps_its_first_pair_and_counts_onsets_by_kind() -> None:
    env = BlockEnv(2, seed=0, substeps=1, dtype=torch.float64, terminate_on_collision=False)
    env.reset()
    names = env.safety.geom_name
    set_posture(env, 0, FOREARM_ON_TABLE_Q)
    out = step_against_oracle(env)  # onset 1: the table
    first = out["safety", "first_collision_geoms"][0].tolist()
    assert {names(g) for g in first} == {"link_4_geom", "table"}
    out = step_against_oracle(env)  # the same event goes on: no new onset
    assert out["safety", "collision_count"][0].item() == 1
    set_posture(env, 0, env.robot.home)
    out = step_against_oracle(env)
    assert not out["safety", "collision"][0]
    assert out["safety", "first_collision_geoms"][0].tolist() == first and out["safety", "collision_kind_counts"][0].tolist() == [
        0,
        1,
        0,
        0,
    ]
    place_sphere(env, 0, env.arm.ee_position[0].copy())
    out = step_against_oracle(env)  # onset 2: an obstacle
    assert kind_of(out) == "obstacle"
    safety = out["safety"]
    assert safety["collision_count"][:, 0].tolist() == [2, 0]
    assert safety["collision_kind_counts"].tolist() == [[1, 1, 0, 0], [0, 0, 0, 0]]
    assert safety["first_collision_geoms"][0].tolist() == first and safety["first_collision_geoms"][1].tolist() == [-1, -1]
    assert torch.equal(safety["collision_kind_counts"].sum(-1), safety["collision_count"][:, 0])
    reset = env.reset(TensorDict({"_reset": torch.tensor([[True], [False]])}, batch_size=[2]))
    assert reset["safety", "first_collision_geoms"][0].tolist() == [-1, -1] and reset["safety", "collision_kind_counts"].sum() == 0


def test_a_diverged_tick_shows_no_pair_and_keeps_the_episode_record() -> None:
    env = TrajFollowEnv(1, seed=0, substeps=1, terminate_on_collision=False)
    env.reset()
    place_sphere(env, 0, env.arm.ee_position[0].copy())
    out = env.step(hold(env.current_state()))["next"]
    first = out["safety", "first_collision_geoms"][0].tolist()
    assert first[0] >= 0 and out["safety", "collision_kind_counts"][0].tolist() == [1, 0, 0, 0]
    env.datas[0].qvel[:] = 1e10
    out = env.step(hold(out))["next"]
    safety = out["safety"]
    assert safety["diverged"].all() and not safety["collision"].any()
    assert safety["collision_geoms"][0].tolist() == [-1, -1] and safety["collision_kind"].item() == -1
    # the step's output keeps the ended episode's record, as it keeps its counts
    assert safety["first_collision_geoms"][0].tolist() == first and safety["collision_kind_counts"][0].tolist() == [1, 0, 0, 0]


def test_geom_names() -> None:
    env = DoorEnv(1, seed=0)
    m = env.model
    assert [env.safety.geom_name(g) for g in range(m.ngeom)] == [mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, g) for g in range(m.ngeom)]
    assert env.safety.geom_name(-1) == ""
    with pytest.raises(IndexError):
        env.safety.geom_name(m.ngeom)


def test_batch_metrics_count_collisions_by_kind() -> None:
    """A collected-like batch ``[N, T]`` of a real rollout: the forearm on the table (env 0, one onset), a sphere on the
    hand (env 1, termination off: one onset held over the steps); the batch's onsets by kind add up to its collisions."""
    from trainers.metrics import batch_metrics

    env = BlockEnv(2, seed=0, terminate_on_collision=False)
    env.reset()
    set_posture(env, 0, FOREARM_ON_TABLE_Q)
    place_sphere(env, 1, env.arm.ee_position[1].copy())
    batch = env.rollout(3, hold, auto_reset=False, tensordict=env.current_state())
    m = batch_metrics(batch)
    assert m["collisions"] == 2.0
    assert [m[f"collisions_{kind}"] for kind in COLLISION_KINDS] == [1.0, 1.0, 0.0, 0.0]
