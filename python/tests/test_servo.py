"""The arm's servos and joint limits from Python: set one key at a time, run, read the joint
columns and the summary's joints block."""

import numpy as np
import pytest

import smc_servo


def test_a_lagging_limited_arm_runs_from_python_and_says_it_was_blocked():
    sc = (
        smc_servo.Scenario.builtin("paper")
        .set("arm.servo.kind", "first-order")
        .set("arm.servo.tau", 0.06)
        .set("arm.joint_limits", [[0.45, 0.7], [2.0, 2.3]])
    )
    r = smc_servo.run(sc, measurement="ideal")
    log = r.log
    for k in ("qdot_cmd1", "qdot_cmd2", "qdot1", "qdot2", "at_limit"):
        assert k in log, k
    theta1 = np.asarray(log["theta1"])
    assert theta1.min() >= 0.45 - 1e-9 and theta1.max() <= 0.7 + 1e-9
    assert np.isfinite(np.asarray(log["qdot1"])).all()
    assert r.summary["joints"]["blocked"] is True
    assert r.summary["chatter"]["joint_accel_rms"] > 0


def test_the_paper_arm_has_no_joint_columns():
    r = smc_servo.run("paper", measurement="ideal")
    assert "qdot1" not in r.log
    assert "joints" not in r.summary
    assert "joint_accel_rms" not in r.summary["chatter"]


def test_a_bad_servo_setting_is_a_value_error_naming_its_key():
    with pytest.raises(ValueError, match="arm.servo.tau"):
        smc_servo.Scenario.builtin("paper").set("arm.servo.kind", "first-order").set("arm.servo.tau", -1.0)
    with pytest.raises(ValueError, match="arm.joint_limits"):
        smc_servo.Scenario.builtin("paper").set("arm.joint_limits", [[1.0, 0.5], [0.0, 3.0]])
