"""A real arm's alignment with the twin: recorded by `hw align` on an emulated arm held in the twin's zero pose,
applied by the safe follower and by `curate align`."""

import json

import numpy as np
import pytest

from smolmem.servo.alignment import TwinAlignment, alignment_path
from smolmem.servo.emulator import ServoBus, so_arm_servos
from smolmem.servo.twin_coupling import twin_calibration

# what this arm reads, in LeRobot degrees, when held in the twin's zero pose (the shifts the issue quotes)
ZERO_POSE = {"shoulder_pan": -8.0, "shoulder_lift": 3.5, "elbow_flex": 6.0, "wrist_flex": -2.0, "wrist_roll": 1.0}


def _steps(cal, motor, degrees):
    c = cal[motor]
    return int(round((c["range_min"] + c["range_max"]) / 2 + degrees * 4095 / 360))


def test_round_trip_and_refusal():
    a = TwinAlignment.from_readings({f"{m}.pos": v for m, v in ZERO_POSE.items()}, 12.0, 88.0)
    real = {"shoulder_pan.pos": 10.0, "gripper.pos": 50.0}
    twin = a.to_twin(real)
    assert twin["shoulder_pan.pos"] == pytest.approx(18.0) and twin["gripper.pos"] == pytest.approx(50.0)
    assert a.to_real(twin) == pytest.approx(real)
    from smolmem.errors import SmolMemError

    with pytest.raises(SmolMemError, match="fully closed"):
        TwinAlignment.from_readings({}, 40.0, 42.0)


def test_hw_align_records_the_zero_pose_and_the_safe_follower_reports_the_twins_frame(tmp_path, monkeypatch):
    from smolmem.cli.main import main
    from smolmem.lerobot_plugins.safe_follower import SmolMemSOFollower, SmolMemSOFollowerConfig

    cal = twin_calibration("so101")
    (tmp_path / "arm.json").write_text(json.dumps(cal))
    with ServoBus(so_arm_servos(calibration=cal)) as bus:
        gripper = bus.servo("gripper")
        g = cal["gripper"]
        answers = iter(["", "", ""])
        steps = []

        def scripted(prompt=""):
            steps.append(prompt)
            if len(steps) == 1:  # "hold the zero pose": the arm is a few degrees off the twin's zero
                for motor, deg in ZERO_POSE.items():
                    bus.servo(motor).move_to(_steps(cal, motor, deg))
            elif len(steps) == 2:  # "close the gripper"
                gripper.move_to(int(g["range_min"] + 0.10 * (g["range_max"] - g["range_min"])))
            else:  # "open the gripper"
                gripper.move_to(int(g["range_min"] + 0.90 * (g["range_max"] - g["range_min"])))
            return next(answers)

        monkeypatch.setattr("builtins.input", scripted)
        assert main(["hw", "align", "--port", bus.port, "--id", "arm", "--calibration-dir", str(tmp_path)]) == 0
        align = TwinAlignment.load(alignment_path(tmp_path / "arm.json"))
        for motor, deg in ZERO_POSE.items():
            assert align.offsets[motor] == pytest.approx(-deg, abs=0.1)
        assert (align.gripper_closed, align.gripper_open) == pytest.approx((10.0, 90.0), abs=0.2)

        robot = SmolMemSOFollower(SmolMemSOFollowerConfig(port=bus.port, id="arm", calibration_dir=tmp_path,
                                                          twin_alignment=True, return_to_rest=False))
        robot.connect()
        try:
            obs = robot.get_observation()  # the arm still stands in the twin's zero pose
            assert {m: round(obs[f"{m}.pos"], 1) for m in ZERO_POSE} == dict.fromkeys(ZERO_POSE, 0.0)
            assert obs["gripper.pos"] == pytest.approx(100.0, abs=0.3)
        finally:
            robot.disconnect()


def test_curate_align_moves_a_real_dataset_into_the_twins_frame(tmp_path):
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "curate"))
    from recordings import Recording, build

    from smolmem.curate.operations import Target, align_to_twin
    from smolmem.curate.units import read_column

    root = tmp_path / "real"
    build(root, Recording(cameras={"top": (32, 32)}, units="degrees"), "local/real")
    a = TwinAlignment.from_readings({f"{m}.pos": v for m, v in ZERO_POSE.items()}, 10.0, 90.0)
    file = a.save(tmp_path / "arm.twin_alignment.json")
    out = tmp_path / "twin_frame"
    align_to_twin("local/real", root, Target(out_root=out), file)
    before, after = read_column(root, "observation.state"), read_column(out, "observation.state")
    np.testing.assert_allclose(after[:, 0], before[:, 0] + 8.0, atol=1e-4)
    np.testing.assert_allclose(after[:, 5], (before[:, 5] - 10.0) / 80.0 * 100.0, atol=1e-3)
