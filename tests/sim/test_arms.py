"""Kinematics and units of the two twins against the real arms' conventions."""

import mujoco
import numpy as np
import pytest

from smolmem.errors import SmolMemError
from smolmem.schema import MOTOR_NAMES
from smolmem.sim.arms import get_arm
from smolmem.sim.scene import ARM_PREFIX, compile_scene, new_scene_spec


def _scene(name):
    arm = get_arm(name)
    h = compile_scene(new_scene_spec(arm, 64))
    return arm, h, mujoco.MjData(h.model)


def _fk(h, d, q_rad):
    d.qpos[h.arm_qpos] = q_rad
    mujoco.mj_kinematics(h.model, d)
    axes = np.array([d.xaxis[h.model.joint(ARM_PREFIX + n).id] for n in MOTOR_NAMES])
    anchors = np.array([d.xanchor[h.model.joint(ARM_PREFIX + n).id] for n in MOTOR_NAMES])
    return axes, anchors


@pytest.mark.parametrize("name", ["so101", "so100"])
def test_units_round_trip(name):
    arm = get_arm(name)
    rng = np.random.default_rng(0)
    lo, hi = arm.action_bounds()
    values = rng.uniform(lo, hi, size=(20, 6))
    np.testing.assert_allclose(arm.to_lerobot(arm.from_lerobot(values)), values, atol=1e-3)
    q = arm.from_lerobot(np.array([0, 0, 0, 0, 0, 0.0]))
    assert q[5] == pytest.approx(arm.gripper_range[0])  # gripper 0 = fully closed end of the range
    assert arm.to_lerobot(np.array([0, 0, 0, 0, 0, arm.gripper_range[1]]))[5] == pytest.approx(100.0)
    assert arm.to_lerobot(np.deg2rad([30.0, -45, 10, 5, 90, 0]))[:5] == pytest.approx([30.0, -45, 10, 5, 90], abs=1e-4)


@pytest.mark.parametrize("name", ["so101", "so100"])
def test_joint_ranges_match_official_descriptions(name):
    arm, h, _ = _scene(name)
    expected_deg = {  # LeRobot degrees: zero at mid-range (SO-101 new-calib URDF, SO-100 menagerie 2025-06)
        "so101": {"shoulder_pan": 110, "shoulder_lift": 100, "elbow_flex": 96.8, "wrist_flex": 95},
        "so100": {"shoulder_pan": 110, "shoulder_lift": 100.1, "elbow_flex": 95, "wrist_flex": 95},
    }[name]
    for joint, half in expected_deg.items():
        lo, hi = np.rad2deg(h.model.joint(ARM_PREFIX + joint).range)
        assert lo == pytest.approx(-half, abs=0.2) and hi == pytest.approx(half, abs=0.2)
    lo, hi = np.rad2deg(h.model.joint(ARM_PREFIX + "gripper").range)
    assert (lo, hi) == pytest.approx((-10, 100), abs=0.1)


def test_so101_zero_pose_is_lerobot_calibration_pose():
    """At LeRobot zero the SO-101 stands as in its calibration photo: upper arm up, forearm and gripper forward."""
    _, h, d = _scene("so101")
    _, anchors = _fk(h, d, np.zeros(6))
    upper = anchors[2] - anchors[1]
    forearm = anchors[3] - anchors[2]
    assert np.linalg.norm(upper) == pytest.approx(np.hypot(0.11257, 0.028), abs=1e-4)  # official link offsets
    assert np.linalg.norm(forearm) == pytest.approx(np.hypot(0.1349, 0.0052), abs=1e-4)
    assert upper[2] > 0.1 and abs(upper[0]) < 0.03  # nearly vertical
    assert forearm[0] > 0.13 and abs(forearm[2]) < 0.01  # horizontal, pointing forward (+x)
    tcp = d.site_xpos[h.tcp_site]
    assert tcp[0] > anchors[4][0] + 0.05 and abs(tcp[2] - anchors[4][2]) < 0.01  # gripper points forward


def test_positive_shoulder_lift_lowers_the_arm_forward():
    _, h, d = _scene("so101")
    _, a0 = _fk(h, d, np.zeros(6))
    _, a1 = _fk(h, d, np.deg2rad([0, 30, 0, 0, 0, 0]))
    assert a1[3][0] > a0[3][0] and a1[3][2] < a0[3][2]


def test_same_lerobot_command_gives_same_pose_on_both_arms():
    """A dataset is replayable across the twins: joint axes agree within a few degrees at random poses."""
    _, h1, d1 = _scene("so101")
    _, h0, d0 = _scene("so100")
    rng = np.random.default_rng(1)
    for _ in range(10):
        q = rng.uniform(-1.2, 1.2, size=6)
        ax1, an1 = _fk(h1, d1, q)
        ax0, an0 = _fk(h0, d0, q)
        cos = (ax1 * ax0).sum(axis=1)
        assert np.all(cos > np.cos(np.deg2rad(6))), cos
        up1, up0 = an1[2] - an1[1], an0[2] - an0[1]
        assert up1 @ up0 / np.linalg.norm(up1) / np.linalg.norm(up0) > 0.999


def test_unknown_robot_is_a_clear_error():
    with pytest.raises(SmolMemError, match="unknown robot 'so102'.*so101"):
        get_arm("so102")
