"""Frame names: lookup by name, and errors that list the valid names."""

import mujoco
import numpy as np
import pytest
import torch

from rmp_torch import LinkOrientation, LinkPoints, RMPTree
from rmp_torch.maps import ForwardKinematics
from rmp_torch.robots import jaco2


@pytest.fixture(scope="module")
def robot():
    return jaco2()


def test_unknown_frame_names_list_valid_ones(robot):
    with pytest.raises(KeyError, match=r"unknown frame 'hand'.*link_1.*ee_site"):
        LinkOrientation.of_frame(robot, "hand")
    with pytest.raises(KeyError, match=r"unknown frame 'link_9'.*link_7"):
        LinkPoints.on_frames(robot, ["link_2", "link_9"], torch.zeros(2, 3))


def test_named_frames_match_mujoco(robot):
    """Points given in the EE site's and a link's own coordinates land where MuJoCo puts them."""
    tree = RMPTree(robot.dof)
    fk = tree.add_map("fk", ForwardKinematics(robot))
    local = torch.tensor([[0.01, -0.02, 0.03], [0.0, 0.0, 0.05]], dtype=torch.float64)
    points = fk.add_map("points", LinkPoints.on_frames(robot, ["ee_site", "link_4"], local))
    rot = fk.add_map("rot", LinkOrientation.of_frame(robot, "ee_site"))
    del points, rot
    model, data = robot.model, mujoco.MjData(robot.model)
    rng = np.random.default_rng(3)
    q = rng.uniform(0.9, 5.0, robot.dof)
    data.qpos[:] = q
    mujoco.mj_forward(model, data)
    res = tree(torch.as_tensor(q)[None], torch.zeros(1, robot.dof, dtype=torch.float64), {}, keep=True)
    site = data.site("ee_site")
    body = data.body("link_4")
    want = np.stack([site.xpos + site.xmat.reshape(3, 3) @ local[0].numpy(), body.xpos + body.xmat.reshape(3, 3) @ local[1].numpy()])
    np.testing.assert_allclose(res.states["points"].x[0].numpy(), want, atol=1e-12)
    np.testing.assert_allclose(res.states["rot"].x[0, 0].numpy(), site.xmat.reshape(3, 3), atol=1e-12)


def test_unknown_node_lists_nodes(robot):
    tree = RMPTree(robot.dof)
    tree.add_map("fk", ForwardKinematics(robot))
    with pytest.raises(KeyError, match=r"no node named 'nope'.*fk"):
        tree.node("nope")
