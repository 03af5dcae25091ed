"""The Kinova Jaco 2 (j2s7s300), from the package's own MJCF (``assets/jaco2.xml``).

Modelling choices, all written once in that file:

* masses, inertias, body offsets and joint ranges: Kinova's kinova-ros j2s7s300 description
  (tabulated in docs/modelling.md, The Jaco 2); the 0.99 kg hand rides on link 7;
* joints 2, 4, 6 limited, 1, 3, 5, 7 continuous;
* armature 0.01 kg·m² and damping 0.1 N·m·s/rad on every joint;
* torque limits ±30.5 N·m (joints 1–5) and ±6.8 N·m (joints 6–7), robosuite's Jaco actuators
  (KA-75+/KA-58 actuator sheet) — the model the VICES and RMP-VICES papers simulated;
* capsule collision geometry along each link; control points are spheres covering them.
"""

from __future__ import annotations

from pathlib import Path

from rmp_torch.robots.serial_robot import SerialRobot

JACO2_XML = Path(__file__).with_name("assets") / "jaco2.xml"

#: Home posture, rad (robosuite's Jaco ``init_qpos``).
JACO2_HOME = (3.192, 3.680, 0.0, 1.170, 0.050, 3.760, 3.142)


def jaco2(control_point_density: float = 20.0) -> SerialRobot:
    """The 7-DOF Kinova Jaco 2 with control points at ``control_point_density`` spheres per metre."""
    return SerialRobot(
        xml_path=JACO2_XML,
        base_body="base",
        ee_site="ee_site",
        home=JACO2_HOME,
        control_point_density=control_point_density,
    )
