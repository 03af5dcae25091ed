"""``scripts/door_handle.py``: the door frame it places the hand in turns with the door as MuJoCo's door body does
(the oracle: the model's own ``handle_site`` and door body pose at several hinge angles), and the hand contacts it
records are MuJoCo's."""

from __future__ import annotations

import sys
from pathlib import Path

import mujoco
import numpy as np
import pytest
import torch

from envs import DoorEnv
from envs import door as D

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "scripts"))
from door_handle import DOOR_GEOMS, GRIP_IN_DOOR, behind_grip, grip_clearance, hand_centres, hand_touches  # noqa: E402


def _posed_model(angles: list[float]) -> tuple[mujoco.MjModel, list[mujoco.MjData]]:
    model = D.build_door_spec().compile()
    qadr = int(model.jnt_qposadr[model.joint("door_hinge").id])
    datas = []
    for angle in angles:
        data = mujoco.MjData(model)
        data.qpos[qadr] = angle
        mujoco.mj_forward(model, data)
        datas.append(data)
    return model, datas


@pytest.mark.parametrize("angle", [0.0, 0.4, 1.2])
def test_the_grip_centre_stays_put_in_the_door_frame(angle: float) -> None:
    model, (data,) = _posed_model([angle])
    site = data.site("handle_site").xpos[None]
    assert np.allclose(D.to_door_body_frame(site, np.array([angle])), GRIP_IN_DOOR, atol=1e-9)
    # points given in the door body's own frame: between grip and panel is behind the grip; in front of it or above the panel not
    body = data.body("door")
    inside = body.xpos + body.xmat.reshape(3, 3) @ np.array([-0.08, D.HANDLE_OFFSET + 0.05, D.HANDLE_Z - body.xpos[2]])
    front = body.xpos + body.xmat.reshape(3, 3) @ np.array([-0.22, D.HANDLE_OFFSET, D.HANDLE_Z - body.xpos[2]])
    above = body.xpos + body.xmat.reshape(3, 3) @ np.array([-0.08, D.HANDLE_OFFSET, D.PANEL_BOTTOM_Z + D.PANEL_HEIGHT + 0.05])
    assert behind_grip(np.stack([inside, front, above]), np.full(3, angle)).tolist() == [True, False, False]


def test_hand_touches_are_mujocos_contacts() -> None:
    env = DoorEnv(1, seed=3, dtype=torch.float64)
    env.reset()
    model, data = env.model, env.datas[0]
    geom = mujoco.mjtObj.mjOBJ_GEOM
    hand = {mujoco.mj_name2id(model, geom, "hand_geom")}
    door_ids = [mujoco.mj_name2id(model, geom, name) for name in DOOR_GEOMS]
    (hand_id,) = hand
    grip_id = door_ids[DOOR_GEOMS.index("door_handle_grip")]
    assert not hand_touches(env, hand, door_ids).any()  # the home posture is clear of the door
    assert np.allclose(hand_centres(env, hand_id)[0], data.geom("hand_geom").xpos)
    # the clearance is the distance between the two capsules' axis segments less their radii (closed form)
    away = grip_clearance(env, hand_id, grip_id)[0]
    assert away == pytest.approx(_capsule_gap(data, model, "hand_geom", "door_handle_grip"), abs=1e-6) and away > 0.05
    # move the door so that its grip goes through the hand: MuJoCo's collision pass finds the contact
    model.body_pos[model.body("door").id] += data.geom("hand_geom").xpos - data.geom("door_handle_grip").xpos
    mujoco.mj_forward(model, data)
    assert data.ncon > 0
    touched = hand_touches(env, hand, door_ids)[0]
    assert touched[DOOR_GEOMS.index("door_handle_grip")]
    assert grip_clearance(env, hand_id, grip_id)[0] < 0  # the grip goes through the hand


def _capsule_gap(data: mujoco.MjData, model: mujoco.MjModel, a: str, b: str) -> float:
    """Distance between two capsules: the nearest points of their axis segments (``a``'s sampled densely, each sample
    projected onto ``b``'s segment), less both radii."""
    segments = []
    for name in (a, b):
        g = data.geom(name)
        half = g.xmat.reshape(3, 3)[:, 2] * model.geom(name).size[1]
        segments.append((g.xpos - half, g.xpos + half))
    (a0, a1), (b0, b1) = segments
    points = a0 + np.linspace(0.0, 1.0, 20001)[:, None] * (a1 - a0)
    along = np.clip((points - b0) @ (b1 - b0) / np.dot(b1 - b0, b1 - b0), 0.0, 1.0)
    nearest = np.linalg.norm(points - (b0 + along[:, None] * (b1 - b0)), axis=1).min()
    return float(nearest - model.geom(a).size[0] - model.geom(b).size[0])
