"""The main-job demonstration: the safety leaves change what happens in MuJoCo."""

import pytest

from rmp_torch.demo import load_config, reach_rollout
from rmp_torch.robots import jaco2


def test_collision_leaves_keep_the_arm_off_the_sphere_that_vices_hits() -> None:
    robot = jaco2()
    vices_like = reach_rollout(robot, full_tree=False, seconds=1.5)
    rmp = reach_rollout(robot, full_tree=True, seconds=1.5)
    # the straight EE path runs through the sphere: the attractor-only tree drives into it ...
    assert vices_like["min_clearance_m"] < -0.02
    # ... the full tree keeps every control sphere outside it and still gets close to the goal
    assert rmp["min_clearance_m"] > 0.01
    assert rmp["final_error_m"] < 0.05
    assert vices_like["final_error_m"] < 0.01


def test_bad_config_names_the_field(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit):
        load_config(["--dtype", "float16"])
    assert "--dtype" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        load_config(["--batch", "0"])
    assert "--batch" in capsys.readouterr().err
