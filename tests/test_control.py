"""The stateless controllers (rmp_torch.control): the transforms send exactly their torques, and they drive a plain
MuJoCo loop of one's own (no TorchRL) to the commanded goal."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest
import torch

from envs import DoorEnv
from rmp_torch.control import InverseDynamicsController, RMPVICESController, VICESController
from rmp_torch.robots.jaco2 import jaco2
from rmp_torch.schema import OBSTACLE_KEYS, OPTIONAL_OBSTACLE_KEYS, ROBOT_KEYS
from rmp_torch.transforms import InverseDynamicsTransform, RMPVICESTransform, VICESTransform

ROBOT = jaco2()


def _flat_state(tensordict) -> dict[str, torch.Tensor]:
    state = {k: tensordict["robot", k] for k in ROBOT_KEYS}
    state.update({k: tensordict["obstacles", k] for k in (*OBSTACLE_KEYS, *OPTIONAL_OBSTACLE_KEYS)})
    return state


@pytest.mark.parametrize(
    ("transform_class", "controller_class", "action_size", "kwargs"),
    [
        (VICESTransform, VICESController, 12, {}),
        (RMPVICESTransform, RMPVICESController, 12, {}),
        (RMPVICESTransform, RMPVICESController, 25, {"learn_metric": True}),
        (InverseDynamicsTransform, InverseDynamicsController, 7, {}),
    ],
)
def test_the_transform_sends_its_controllers_clipped_torques(transform_class, controller_class, action_size, kwargs):
    """Bitwise: the torques and clipped fraction the transform writes are its controller's on the env's state, and a
    separately built controller with the same options gives the same."""
    env = DoorEnv(3, seed=2)
    state = env.reset()
    transform = transform_class(env.robot, **kwargs)
    action = 2.0 * torch.rand(3, action_size, generator=torch.Generator().manual_seed(0)) - 1.0
    if action_size == 7:
        action = 40.0 * action  # rad/s²: some torques clip
    out = transform.inv(state.clone().set("action", action))
    flat = _flat_state(state)
    for controller in (transform.controller, controller_class(env.robot, **kwargs)):
        command = controller.command(action, flat)
        torques, fraction = controller.clipped_torques(flat, command)
        assert torch.equal(out["action"], torques)
        assert torch.equal(out["controller", "clipped_fraction"][..., 0], fraction)
    assert set(command) == {key[-1] for key in transform.command_keys}


def _mujoco_state(model, data, dof) -> dict[str, torch.Tensor]:
    mass = np.zeros((model.nv, model.nv))
    mujoco.mj_fullM(model, data, mass)
    values = {"q": data.qpos[:dof], "qd": data.qvel[:dof], "mass_matrix": mass[:dof, :dof], "bias": data.qfrc_bias[:dof]}
    return {key: torch.as_tensor(np.array(value, dtype=np.float64))[None] for key, value in values.items()}


@pytest.mark.parametrize("controller_class", [VICESController, RMPVICESController])
def test_a_controller_drives_a_plain_mujoco_loop_to_its_goal(controller_class):
    """One MjData, our own loop at a 10 ms control period: a command 4 cm off the start pose, held for 2 s, brings
    MuJoCo's end-effector site there (the goal of the command, not of the controller, is the oracle)."""
    model = ROBOT.model
    data = mujoco.MjData(model)
    dof = ROBOT.dof
    data.qpos[:dof] = ROBOT.home
    mujoco.mj_forward(model, data)
    controller = controller_class(ROBOT).double()
    base = {"base_position": torch.zeros(1, 3, dtype=torch.float64), "base_rotation": torch.eye(3, dtype=torch.float64)[None]}
    scene = {
        "sphere_centers": torch.zeros(1, 1, 3, dtype=torch.float64),
        "sphere_radii": torch.full((1, 1), 0.05, dtype=torch.float64),
        "sphere_mask": torch.zeros(1, 1, dtype=torch.float64),
        "plane_points": torch.zeros(1, 1, 3, dtype=torch.float64),
        "plane_normals": torch.tensor([[[0.0, 0.0, 1.0]]], dtype=torch.float64),
        "plane_mask": torch.zeros(1, 1, dtype=torch.float64),
    }
    state = {**_mujoco_state(model, data, dof), **base, **scene}
    state.update(controller.end_effector(state))
    action = torch.zeros(1, 12, dtype=torch.float64)
    action[0, 0], action[0, 2] = 0.8, -0.4  # Δp = (4, 0, −2) cm; stiffness mid-range
    command = controller.command(action, state)
    site = model.site(ROBOT.ee_site).id
    torch.testing.assert_close(torch.as_tensor(data.site_xpos[site])[None], state["ee_position"], rtol=0, atol=1e-9)
    steps = round(0.01 / model.opt.timestep)
    for _ in range(200):
        state = {**_mujoco_state(model, data, dof), **base, **scene}
        state.update(controller.end_effector(state))
        torques, _ = controller.clipped_torques(state, command)
        data.ctrl[:dof] = torques[0].numpy()
        for _ in range(steps):
            mujoco.mj_step(model, data)
    error = np.linalg.norm(data.site_xpos[site] - command["goal_position"][0].numpy())
    assert error < 0.01, error


def test_the_modules_example_runs():
    import doctest

    import rmp_torch.control

    result = doctest.testmod(rmp_torch.control)
    assert result.attempted > 0 and result.failed == 0


class _JointTarget(InverseDynamicsController):
    """A controller of one's own: its command is a joint target 0.2 rad from the state where the agent step starts
    (a key no built-in controller has), tracked by a PD law every tick."""

    command_names = ("joint_target",)
    action_label = "joint offset"

    def command(self, action, state):
        return {"joint_target": state["q"] + action}

    def torques(self, state, command):
        qdd = 100.0 * (command["joint_target"] - state["q"]) - 20.0 * state["qd"]
        return state["bias"] + (state["mass_matrix"] @ qdd[..., None])[..., 0]


def test_the_agent_rate_transform_holds_any_controllers_command():
    """The held command is opaque: a custom controller's own key is carried over the agent step's ticks, so the joint
    settles at the first tick's target (q₀ + 0.2); re-deriving it from each tick's state would chase it away."""
    from envs import TrajFollowEnv
    from rmp_torch.transforms import controlled_env

    env = controlled_env(TrajFollowEnv(1, seed=0), _JointTarget(ROBOT), ticks=150)
    state = env.reset()
    q0 = state["robot", "q"].clone()
    action = torch.zeros(1, ROBOT.dof)
    action[0, 2] = 0.2  # joint 3: continuous, clear of any limit
    out = env.step(state.set("action", action))
    q = out["next", "robot", "q"]
    assert abs(float(q[0, 2] - q0[0, 2]) - 0.2) < 0.02, float(q[0, 2] - q0[0, 2])
