"""The typed tree configuration: its defaults, the option-dict converter, the diff, and the tree it builds."""

from __future__ import annotations

import math

import pytest
import torch

from rmp_torch import build_rmp_vices_tree
from rmp_torch.leaves import CollisionDamper, JointDamping, JointLimit
from rmp_torch.robots.jaco2 import jaco2
from rmp_torch.scenes import random_context
from rmp_torch.tree_config import (
    DEFAULT_TREE_CONFIG,
    DEFAULT_TREE_OPTIONS,
    PAPER_TREE_CONFIG,
    PAPER_TREE_OPTIONS,
    CollisionConfig,
    CollisionOverride,
    JointDampingConfig,
    JointLimitConfig,
    RMPVICESTreeConfig,
    TreeConfigError,
)

ROBOT = jaco2()


def _signature_defaults(function) -> dict:
    import inspect

    return {n: p.default for n, p in inspect.signature(function).parameters.items() if p.default is not p.empty}


@pytest.mark.parametrize(
    ("group", "leaf", "builder_set"),
    [
        (CollisionConfig, CollisionDamper.__init__, {"scale_key"}),
        (JointLimitConfig, JointLimit.__init__, set()),
        (JointDampingConfig, JointDamping.__init__, set()),
    ],
)
def test_each_group_holds_its_leafs_arguments_and_defaults(group, leaf, builder_set):
    """A group's fields are exactly the leaf's keyword arguments (less those the builder sets), with its defaults."""
    leaf_defaults = {k: v for k, v in _signature_defaults(leaf).items() if k not in builder_set}
    config = group().kwargs()
    assert set(config) == set(leaf_defaults)
    assert {k: v for k, v in config.items()} == {k: v for k, v in leaf_defaults.items()}


def test_the_option_dicts_convert_to_the_configs():
    assert DEFAULT_TREE_CONFIG == RMPVICESTreeConfig.from_dict(DEFAULT_TREE_OPTIONS)
    assert PAPER_TREE_CONFIG == RMPVICESTreeConfig.from_dict(PAPER_TREE_OPTIONS) == RMPVICESTreeConfig.from_dict({})
    assert DEFAULT_TREE_CONFIG.joint_limit.nu_b == 6000.0 and DEFAULT_TREE_CONFIG.damping.weight == 0.01
    # the override follows collision where it sets nothing
    spheres = RMPVICESTreeConfig.from_dict({"collision": {"eta": 5.0}, "sphere_collision": {"cutoff": 0.1}}).sphere_damper
    assert (spheres.eta, spheres.cutoff) == (5.0, 0.1)


@pytest.mark.parametrize("config", [PAPER_TREE_CONFIG, DEFAULT_TREE_CONFIG])
def test_to_dict_round_trips(config):
    assert RMPVICESTreeConfig.from_dict(config.to_dict()) == config
    split = config.replace(contact_plane_collision={}, hand_geoms=["hand_geom"], max_accel=500.0)
    assert split.contact_plane_collision == CollisionOverride() and split.resolve.max_accel == 500.0
    assert RMPVICESTreeConfig.from_dict(split.to_dict()) == split


def test_diff_names_what_differs():
    other = DEFAULT_TREE_CONFIG.replace(joint_limit={**DEFAULT_TREE_OPTIONS["joint_limit"], "nu_b": 0.0})
    assert other.diff() == {"joint_limit.nu_b": (0.0, 6000.0)}
    assert DEFAULT_TREE_CONFIG.diff() == {}
    paper = PAPER_TREE_CONFIG.diff(DEFAULT_TREE_CONFIG)
    assert paper["joint_damping"] == (False, True) and paper["sphere_collision.rest_speed"] == (0.0, 0.02)


@pytest.mark.parametrize(
    ("options", "field"),
    [
        ({"joint_limit": {"bogus": 1.0}}, "joint_limit.bogus"),
        ({"joint_limit": {"nu_b": math.nan}}, "joint_limit.nu_b"),
        ({"joint_limit": {"sigma": 0.0}}, "joint_limit.sigma"),
        ({"collision": {"cutoff": -0.1}}, "collision.cutoff"),
        ({"sphere_collision": {"eta": math.inf}}, "sphere_collision.eta"),
        ({"damping": {"weight": "heavy"}}, "damping.weight"),
        ({"damping": {"posture": [0.0, math.nan]}}, "damping.posture"),
        ({"joint_limit": 3.0}, "joint_limit"),
        ({"spheres": 1}, "spheres"),
        ({"spherez": True}, "spherez"),
        ({"max_accel": -1.0}, "resolve.max_accel"),
        ({"version": 99}, "version"),
    ],
)
def test_bad_options_name_the_field(options, field):
    with pytest.raises(TreeConfigError) as error:
        RMPVICESTreeConfig.from_dict(options)
    assert error.value.field == field and str(error.value).startswith(f"'{field}'")


def _qdd(tree, q, qd, ctx):
    with torch.no_grad():
        return tree(q, qd, ctx).qdd


@pytest.mark.parametrize(
    "options",
    [
        {},
        DEFAULT_TREE_OPTIONS,
        {**DEFAULT_TREE_OPTIONS, "collision": {"cutoff": 0.05}, "contact_plane_collision": {"cutoff": 0.1}, "hand_geoms": ["hand_geom"]},
        {"spheres": False, "planes": False, "joint_limits": False},
    ],
)
def test_a_typed_config_builds_the_tree_its_option_dict_builds(options):
    """``build_rmp_vices_tree(robot, config)`` and ``build_rmp_vices_tree(robot, **options)``: the same leaves with the
    same settings, so the same ``q̈`` (bitwise) on random states; and the settings reach the leaves."""
    config = RMPVICESTreeConfig.from_dict(options)
    typed, keywords = build_rmp_vices_tree(ROBOT, config), build_rmp_vices_tree(ROBOT, **options)
    q, qd, ctx = random_context(ROBOT, 16, torch.Generator().manual_seed(0), dtype=torch.float64)
    assert torch.equal(_qdd(typed.double(), q, qd, ctx), _qdd(keywords.double(), q, qd, ctx))
    leaves = {name: leaf for _, node in typed.nodes() for name, leaf in node.leaves.items()}
    if config.spheres:
        assert leaves["sphere_damper"].cutoff == config.sphere_damper.cutoff
        assert leaves["sphere_damper"].rest_speed == config.sphere_damper.rest_speed
    if config.joint_limits:
        assert float(leaves["joint_limits"].nu_b) == config.joint_limit.nu_b
    assert ("contact_plane_damper" in leaves) == (config.contact_plane_collision is not None)


def test_typed_configs_and_keyword_options_do_not_mix():
    with pytest.raises(TypeError, match="replace"):
        build_rmp_vices_tree(ROBOT, DEFAULT_TREE_CONFIG, spheres=False)
