"""rmp-torch: a batched, differentiable RMP tree (RMPflow) in torch, and the RMP-VICES controller.

The core (tree, maps, leaves, resolve, kinematics, robots, tree configuration, schema) needs torch and
pytorch-kinematics only; the TorchRL transforms (:mod:`rmp_torch.transforms`) are imported on first use, so
``import rmp_torch`` works without torchrl.
"""

from rmp_torch import controllers, leaves, maps, robots
from rmp_torch.controllers import (
    VICESCommand,
    goal_from_command,
    rmp_vices_torques,
    scale_vices_action,
    vices_from_state,
    vices_torques,
)
from rmp_torch.kinematics import LinkFrames, PointKinematics, SerialKinematics, link_orientation, points_on_links
from rmp_torch.leaves import (
    CollisionDamper,
    ImpedanceAttractor,
    JointDamping,
    JointLimit,
    Leaf,
    LeafOutput,
    OrientationAttractor,
    critical_damping,
    orientation_error,
)
from rmp_torch.maps import (
    DifferentiableMap,
    DistanceToPlanes,
    DistanceToSpheres,
    ForwardKinematics,
    JointSpace,
    LinkOrientation,
    LinkPoints,
    SelectCoordinates,
    TaskMap,
)
from rmp_torch.resolve import resolve
from rmp_torch.rmp_vices import build_rmp_vices_tree
from rmp_torch.state import TaskState
from rmp_torch.tree import Node, RMPResult, RMPTree, pullback
from rmp_torch.tree_config import (
    DEFAULT_TREE_CONFIG,
    PAPER_TREE_CONFIG,
    CollisionConfig,
    CollisionOverride,
    JointDampingConfig,
    JointLimitConfig,
    ResolveConfig,
    RMPVICESTreeConfig,
    TreeConfigError,
)

__version__ = "0.1.0"

__all__ = [
    "DEFAULT_TREE_CONFIG",
    "PAPER_TREE_CONFIG",
    "CollisionConfig",
    "CollisionOverride",
    "JointDampingConfig",
    "JointLimitConfig",
    "ResolveConfig",
    "RMPVICESTreeConfig",
    "TreeConfigError",
    "AgentRateTransform",
    "ControllerTransform",
    "RMPVICESTransform",
    "VICESTransform",
    "controlled_env",
    "CollisionDamper",
    "DifferentiableMap",
    "DistanceToPlanes",
    "DistanceToSpheres",
    "ForwardKinematics",
    "ImpedanceAttractor",
    "JointDamping",
    "JointLimit",
    "JointSpace",
    "Leaf",
    "LeafOutput",
    "LinkFrames",
    "LinkOrientation",
    "LinkPoints",
    "Node",
    "OrientationAttractor",
    "PointKinematics",
    "RMPResult",
    "RMPTree",
    "SelectCoordinates",
    "SerialKinematics",
    "TaskMap",
    "TaskState",
    "VICESCommand",
    "build_rmp_vices_tree",
    "controllers",
    "critical_damping",
    "goal_from_command",
    "leaves",
    "link_orientation",
    "maps",
    "orientation_error",
    "points_on_links",
    "pullback",
    "resolve",
    "rmp_vices_torques",
    "robots",
    "scale_vices_action",
    "vices_from_state",
    "vices_torques",
]

#: Names served by :mod:`rmp_torch.transforms` (TorchRL), imported on first access.
_TORCHRL_NAMES = ("AgentRateTransform", "ControllerTransform", "RMPVICESTransform", "VICESTransform", "controlled_env")


def __getattr__(name: str) -> object:
    if name in _TORCHRL_NAMES:
        from rmp_torch import transforms

        return getattr(transforms, name)
    raise AttributeError(f"module 'rmp_torch' has no attribute {name!r}")
