"""Robot descriptions: one MJCF per robot, everything else derived from it."""

from rmp_torch.robots.control_points import ControlPoints, control_points_from_capsules, control_points_from_geoms
from rmp_torch.robots.jaco2 import JACO2_HOME, JACO2_XML, jaco2
from rmp_torch.robots.serial_robot import SerialRobot

__all__ = ["ControlPoints", "JACO2_HOME", "JACO2_XML", "SerialRobot", "control_points_from_capsules", "control_points_from_geoms", "jaco2"]
