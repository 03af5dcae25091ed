"""The declared env↔controller contract (rmp_torch.schema) against what the envs write and the tree reads."""

from __future__ import annotations

import pytest
import torch

from envs import BlockEnv, DoorEnv, TrajFollowEnv
from rmp_torch import build_rmp_vices_tree
from rmp_torch.robots.jaco2 import jaco2
from rmp_torch.schema import COMMAND, OBSTACLES, ROBOT_STATE, SAFETY, tensordict_tree_context, tree_context
from rmp_torch.transforms import DEFAULT_TREE_OPTIONS, GOAL_KEYS, RMPVICESTransform

DTYPES = {"bool": torch.bool, "int64": torch.int64}


@pytest.mark.parametrize("env_class", [TrajFollowEnv, DoorEnv, BlockEnv])
def test_every_env_writes_the_declared_entries(env_class):
    """Each declared ``robot`` / ``obstacles`` / ``safety`` entry is in the env's spec and its reset output with the
    declared shape and dtype (``float``: the env's float dtype), and the env writes no undeclared entry there."""
    env = env_class(2, seed=0)
    out = env.reset()
    spec = env.full_observation_spec
    dof, spheres, planes = env.robot.dof, env.n_spheres, env.n_planes
    for fields in (ROBOT_STATE, OBSTACLES, SAFETY):
        for field in fields:
            shape = (2, *field.shape_for(dof, spheres, planes))
            dtype = DTYPES.get(field.dtype, torch.float32)  # the envs default to float32
            assert field.key in spec.keys(True, True), field.key
            assert tuple(spec[field.key].shape) == shape and spec[field.key].dtype == dtype, field.key
            assert tuple(out[field.key].shape) == shape and out[field.key].dtype == dtype, field.key
        group = fields[0].group
        assert set(out[group].keys()) == {f.name for f in fields}, group


def test_the_tree_reads_the_declared_context_keys():
    """The default and the door's trees read exactly declared entries: a context key the tree declares is an
    obstacle, a base-pose or a command field of the schema."""
    declared = {f.name for f in (*OBSTACLES, *COMMAND)} | {"base_position", "base_rotation"}
    beyond_paper = {"hand_geoms": ["hand_geom"], "moving_planes": True, "moving_spheres": True, "learned_metric": True}
    for options in ({}, DEFAULT_TREE_OPTIONS, beyond_paper):
        required, optional = build_rmp_vices_tree(jaco2(), **options).context_spec()
        assert set(required) | set(optional) <= declared
    assert [key[-1] for key in GOAL_KEYS] == [f.name for f in COMMAND if not f.optional]


def test_tree_context_names_a_missing_entry_and_passes_the_optional_ones():
    env = DoorEnv(2, seed=0)
    state = env.reset()
    command = {"goal_position": torch.zeros(2, 3)}
    context = tensordict_tree_context(state, command)
    assert context["goal_position"] is command["goal_position"]
    for name in ("plane_velocities", "plane_hand_contact", "sphere_centers", "base_rotation"):
        assert torch.equal(context[name], state["obstacles", name] if name != "base_rotation" else state["robot", name])
    flat = {**dict(state["robot"].items()), **dict(state["obstacles"].items())}
    del flat["sphere_radii"]
    with pytest.raises(KeyError, match="sphere_radii"):
        tree_context(flat, command)


def test_the_transform_sends_the_torques_of_the_tree_on_the_schemas_context():
    """An independent path: the tree called directly on the context built from the env's tensordict gives the torques
    the transform sends (before clipping, on a state where nothing clips)."""
    from tree_torques import tree_torques

    env = TrajFollowEnv(3, seed=1)
    transform = RMPVICESTransform(env.robot)
    state = env.reset()
    action = torch.zeros(3, 12)
    inverted = transform.inv(state.clone().set("action", action))
    torques = inverted["action"]
    expected = tree_torques(transform, inverted, state)
    limit = torch.as_tensor(env.robot.torque_limits, dtype=expected.dtype)
    assert bool((expected.abs() < limit).all())
    torch.testing.assert_close(torques, expected.to(torques.dtype), rtol=1e-5, atol=1e-5)


def test_the_core_imports_and_runs_without_torchrl():
    """``import rmp_torch`` and a tree evaluation with torchrl and tensordict unimportable; the transforms then say
    what they need."""
    import subprocess
    import sys

    code = """
import sys
class Block:
    def find_spec(self, name, path=None, target=None):
        if name.split('.')[0] in ('torchrl', 'tensordict'):
            raise ImportError('no ' + name)
sys.meta_path.insert(0, Block())
import torch, rmp_torch
from rmp_torch.scenes import random_context
robot = rmp_torch.robots.jaco2()
q, qd, ctx = random_context(robot, 3, torch.Generator().manual_seed(0))
qdd = rmp_torch.build_rmp_vices_tree(robot, rmp_torch.DEFAULT_TREE_CONFIG)(q, qd, ctx).qdd
assert qdd.shape == (3, 7) and bool(torch.isfinite(qdd).all())
from rmp_torch.control import RMPVICESController
controller = RMPVICESController(robot)
state = {"q": q, "qd": qd, "mass_matrix": torch.eye(7).expand(3, 7, 7), "bias": torch.zeros(3, 7), **ctx}
state.update(controller.end_effector(state))
tau, clipped = controller.clipped_torques(state, controller.command(torch.zeros(3, 12), state))
assert tau.shape == (3, 7) and bool(torch.isfinite(tau).all())
assert 'torchrl' not in sys.modules
try:
    rmp_torch.RMPVICESTransform
except ImportError as error:
    print('needs', error)
"""
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    assert "needs no t" in result.stdout  # the transforms' import failed on the blocked package
