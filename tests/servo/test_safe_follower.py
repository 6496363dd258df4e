"""`smolmem_so101_follower` on the emulated bus: limits, torque limits, stall protection, health stops, a servo
that does not answer, and the return to rest on disconnect."""

import json
import logging
import time

import pytest

from smolmem.errors import SmolMemError
from smolmem.servo.emulator import Fault, ServoBus, so_arm_servos
from smolmem.servo.twin_coupling import twin_calibration

ACTION = ("shoulder_pan", "shoulder_lift", "elbow_flex", "wrist_flex", "wrist_roll", "gripper")


@pytest.fixture
def arm(tmp_path):
    """(bus, make_robot(**config))."""
    from smolmem.lerobot_plugins.safe_follower import SmolMemSOFollower, SmolMemSOFollowerConfig

    cal = twin_calibration("so101")
    (tmp_path / "arm.json").write_text(json.dumps(cal))
    buses, robots = [], []

    def make(faults: dict[int, Fault] | None = None, **config):
        servos = so_arm_servos(calibration=cal)
        for sid, f in (faults or {}).items():
            servos[sid].add_fault(f)
        bus = ServoBus(servos)
        buses.append(bus)
        robot = SmolMemSOFollower(SmolMemSOFollowerConfig(port=bus.port, id="arm", calibration_dir=tmp_path, **config))
        robots.append(robot)
        return bus, robot

    yield make
    for r in robots:
        if r.bus.is_connected:
            r.bus.disconnect(disable_torque=False)
        r.port_lock.release()
    for b in buses:
        b.close()


def test_lerobot_builds_it_by_type_name(tmp_path):
    from lerobot.robots.utils import make_robot_from_config

    from smolmem.lerobot_plugins.safe_follower import SmolMemSOFollower, SmolMemSOFollowerConfig

    robot = make_robot_from_config(SmolMemSOFollowerConfig(port="/dev/null", id="x", calibration_dir=tmp_path))
    assert isinstance(robot, SmolMemSOFollower) and robot.name == "so_follower"
    assert set(robot.action_features) == {f"{m}.pos" for m in ACTION}


def test_commands_are_held_to_step_velocity_and_envelope_and_every_joint_gets_a_torque_limit(arm):
    bus, robot = arm(max_step=10.0, torque_limit=600)
    robot.connect()
    assert [bus.servo(i).get("Torque_Limit") for i in range(1, 7)] == [600] * 6
    start = robot.get_observation()["elbow_flex.pos"]
    sent = robot.send_action({"elbow_flex.pos": start + 60.0})
    assert sent["elbow_flex.pos"] == pytest.approx(start + 10.0, abs=0.2)
    sent = robot.send_action({"shoulder_pan.pos": 500.0})
    lo, hi = robot.envelope()["shoulder_pan"]
    assert sent["shoulder_pan.pos"] <= hi and hi < 120


def test_a_stalled_joint_switches_torque_off_everywhere_and_stays_latched(arm):
    bus, robot = arm(faults={6: Fault("stall")}, stall_seconds=0.2, max_step=50.0)
    robot.connect()
    with pytest.raises(SmolMemError, match=r"'gripper' \(ID 6\) stalled"):
        for _ in range(40):
            robot.send_action({"gripper.pos": 90.0})
            time.sleep(0.03)
    assert all(bus.servo(i).get("Torque_Enable") == 0 for i in range(1, 7))
    with pytest.raises(SmolMemError, match="stalled earlier"):
        robot.send_action({"gripper.pos": 10.0})


def test_overheat_stops_and_a_low_supply_warns_once(arm, caplog):
    bus, robot = arm(faults={4: Fault("overheat", 70)})
    with pytest.raises(SmolMemError, match=r"'wrist_flex' \(ID 4\): 70 C"):
        robot.connect()
    assert all(bus.servo(i).get("Torque_Enable") == 0 for i in range(1, 7))
    bus2, robot2 = arm(faults={2: Fault("low_voltage", 4.5)})
    with caplog.at_level(logging.WARNING):
        robot2.connect()
        robot2._last_health = 0.0
        robot2.check_health()
    assert sum("4.5 V on a 7.4 V servo" in r.message for r in caplog.records) == 1


def test_seven_volt_motors_on_a_twelve_volt_supply_stop_at_connect(arm):
    bus, robot = arm(faults={i: Fault("high_voltage", 12.0) for i in range(1, 7)})
    with pytest.raises(SmolMemError, match=r"'shoulder_pan' \(ID 1\).*input voltage: 12.0 V on a 7.4 V servo.*motor_voltage"):
        robot.connect()
    assert all(bus.servo(i).get("Torque_Enable") == 0 for i in range(1, 7))


def test_a_servo_that_does_not_answer_is_named_with_the_likely_causes(arm):
    _, robot = arm(faults={3: Fault("silent")})
    with pytest.raises(SmolMemError, match=r"'elbow_flex' \(ID 3\) on /dev/pts/\d+ does not answer.*power supply"):
        robot.connect()


@pytest.mark.parametrize("lost_replies", [0, 1])
def test_disconnect_returns_to_the_connect_pose_then_switches_torque_off(arm, lost_replies):
    """With `lost_replies`, the first read of the return to rest goes unanswered (a loose cable): it is asked
    again, and the arm still ends at its connect pose, not wherever the lost packet left it."""
    bus, robot = arm(max_step=20.0)
    robot.connect()
    rest = robot.get_observation()
    for _ in range(8):
        robot.send_action({"shoulder_pan.pos": rest["shoulder_pan.pos"] + 40.0})
        time.sleep(0.03)
    assert robot.get_observation()["shoulder_pan.pos"] > rest["shoulder_pan.pos"] + 20
    if lost_replies:
        bus.servo(1).add_fault(Fault("silent", lost_replies))
    robot.disconnect()
    s = bus.servo(1)
    assert s.get("Torque_Enable") == 0 and not s.has("silent")
    mid = (s.get("Min_Position_Limit") + s.get("Max_Position_Limit")) / 2
    assert (s.get("Present_Position") - mid) * 360 / 4095 == pytest.approx(rest["shoulder_pan.pos"], abs=2.5)


def test_an_exception_mid_command_switches_torque_off(arm, monkeypatch):
    bus, robot = arm()
    robot.connect()
    robot.send_action({"elbow_flex.pos": 5.0})

    def interrupted(*a, **k):
        raise KeyboardInterrupt

    monkeypatch.setattr(robot.bus, "sync_write", interrupted)
    with pytest.raises(KeyboardInterrupt):
        robot.send_action({"elbow_flex.pos": 6.0})
    assert all(bus.servo(i).get("Torque_Enable") == 0 for i in range(1, 7))


@pytest.mark.parametrize("motor,volts,temp,verdict", [
    (7.4, 5.0, 30, "ok"), (7.4, 12.0, 30, "stop"), (7.4, 4.5, 30, "warn"), (7.4, 3.0, 30, "stop"),
    (12.0, 12.0, 30, "ok"), (12.0, 5.0, 30, "warn"), (12.0, 12.0, 58, "warn"), (12.0, 12.0, 66, "stop"),
])
def test_health_verdicts_follow_the_motor_variant(motor, volts, temp, verdict):
    from smolmem.servo.safety import HealthThresholds

    assert HealthThresholds(motor_voltage=motor).judge(volts, temp)[0] == verdict


def test_commands_before_connect_are_lerobots_not_connected_error(arm):
    from lerobot.utils.errors import DeviceNotConnectedError

    _, robot = arm()
    with pytest.raises(DeviceNotConnectedError):
        robot.send_action({"gripper.pos": 10.0})


def test_a_joint_that_lags_while_moving_is_not_a_stall():
    from smolmem.servo.safety import SafetyLimits, StallDetector

    d = StallDetector(SafetyLimits(stall_seconds=0.2))
    for i in range(20):  # high current, 8 degrees behind, but moving 2 degrees a step
        assert d.update({"shoulder_lift": 800}, {"shoulder_lift": 8.0}, i * 0.05, {"shoulder_lift": 2.0 * i}) is None
    for i in range(20, 30):  # the same, stuck
        got = d.update({"shoulder_lift": 800}, {"shoulder_lift": 8.0}, i * 0.05, {"shoulder_lift": 40.0})
    assert got == "shoulder_lift"


def test_a_servo_that_goes_silent_mid_run_is_named_and_the_others_let_go(arm):
    bus, robot = arm()
    robot.connect()
    robot.send_action({"elbow_flex.pos": robot.get_observation()["elbow_flex.pos"] + 2.0})
    bus.servo(4).add_fault(Fault("silent"))  # a cable pulled out of wrist_flex
    with pytest.raises(SmolMemError, match=r"mid-run, servo 'wrist_flex' \(ID 4\) on /dev/pts/\d+ does not answer"):
        robot.get_observation()
    assert all(bus.servo(i).get("Torque_Enable") == 0 for i in (1, 2, 3, 5, 6))
    bus.servo(4).clear_faults()
    bus.servo(2).add_fault(Fault("silent"))  # the arm is still connected: the next command is diagnosed too
    with pytest.raises(SmolMemError, match=r"mid-run, servo 'shoulder_lift' \(ID 2\)"):
        robot.send_action({"elbow_flex.pos": 0.0})


def test_a_port_that_does_not_exist_or_that_another_driver_holds_is_a_clear_error(arm, tmp_path):
    from smolmem.lerobot_plugins.safe_follower import SmolMemSOFollower, SmolMemSOFollowerConfig

    missing = SmolMemSOFollower(SmolMemSOFollowerConfig(port=str(tmp_path / "ttyACM9"), id="arm",
                                                        calibration_dir=tmp_path))
    with pytest.raises(SmolMemError, match=r"no serial port .*ttyACM9.*smolmem hw find"):
        missing.connect()

    bus, first = arm()
    first.connect()
    second = SmolMemSOFollower(SmolMemSOFollowerConfig(port=bus.port, id="arm", calibration_dir=tmp_path))
    with pytest.raises(SmolMemError, match=r"in use by another program"):
        second.connect()
    assert not second.bus.is_connected
    assert set(first.get_observation()) >= {f"{m}.pos" for m in ACTION}  # the first driver is undisturbed
    from lerobot.utils.errors import DeviceAlreadyConnectedError

    with pytest.raises(DeviceAlreadyConnectedError):
        first.connect()  # LeRobot's error; the connection and its lock stay
    assert first.port_lock.held and set(first.get_observation()) >= {f"{m}.pos" for m in ACTION}
    first.disconnect()
    second.connect()  # the lock went with the first driver
    second.disconnect()


def test_a_missing_or_foreign_calibration_is_an_error_without_a_terminal_and_a_warning_in_one(arm, tmp_path,
                                                                                            monkeypatch, caplog):
    import io

    from smolmem.lerobot_plugins.safe_follower import SmolMemSOFollower, SmolMemSOFollowerConfig

    monkeypatch.setattr("sys.stdin", io.StringIO(""))  # a service, a pipe: no one answers LeRobot's prompts
    bus, robot = arm()
    uncalibrated = SmolMemSOFollower(SmolMemSOFollowerConfig(port=bus.port, id="new_arm", calibration_dir=tmp_path))
    with pytest.raises(SmolMemError, match=r"no calibration: .*new_arm.json does not exist.*lerobot-calibrate "
                                           r"--robot.type=so101_follower --robot.port=/dev/pts/\d+ --robot.id=new_arm"):
        uncalibrated.connect()
    assert not (tmp_path / "new_arm.json").exists() and not uncalibrated.port_lock.held

    cal = json.loads((tmp_path / "arm.json").read_text())
    cal["shoulder_pan"]["homing_offset"] += 300
    cal["elbow_flex"]["range_min"] -= 40
    (tmp_path / "other_arm.json").write_text(json.dumps(cal))
    foreign = SmolMemSOFollower(SmolMemSOFollowerConfig(port=bus.port, id="other_arm", calibration_dir=tmp_path))
    with pytest.raises(SmolMemError, match=r"does not match the servos.*shoulder_pan homing offset .* in the file.*"
                                           r"elbow_flex range min .*another arm"):
        foreign.connect()
    offset = bus.servo(1).get("Homing_Offset")
    assert offset != cal["shoulder_pan"]["homing_offset"]  # nothing was written to the servos

    class Terminal(io.StringIO):
        def isatty(self) -> bool:
            return True

    monkeypatch.setattr("sys.stdin", Terminal(""))
    monkeypatch.setattr("builtins.input", lambda prompt="": "")  # ENTER: use the file, as LeRobot offers
    with caplog.at_level(logging.WARNING):
        foreign.connect()
    assert "shoulder_pan homing offset" in caplog.text
    assert foreign.bus.read_calibration()["shoulder_pan"].homing_offset == cal["shoulder_pan"]["homing_offset"]
    foreign.disconnect()


def test_health_is_read_with_load_and_current_and_plotted_in_an_open_rerun_viewer(arm, tmp_path):
    import rerun as rr
    import rerun.experimental

    from smolmem.lerobot_plugins.safe_follower import load_percent

    assert load_percent(0x400 | 250) == -25.0 and load_percent(250) == 25.0 and load_percent(-30) == -3.0
    bus, robot = arm(health_every_s=0.0)
    recording = rr.RecordingStream("smolmem-health-test")
    recording.save(str(tmp_path / "health.rrd"))
    with recording:  # the open viewer of lerobot-teleoperate --display_data=true
        robot.connect()
        start = robot.get_observation()
        for _ in range(3):
            robot.send_action({"elbow_flex.pos": start["elbow_flex.pos"] + 5.0})
            time.sleep(0.03)
    recording.disconnect()
    assert set(robot.health["elbow_flex"]) == {"voltage", "temperature", "load_pc", "current_ma"}
    assert robot.health["elbow_flex"]["current_ma"] > 0  # the emulated joint draws current while it moves
    logged = {str(p) for p in rerun.experimental.RrdReader(str(tmp_path / "health.rrd")).store().schema().entity_paths()}
    assert {"/health/elbow_flex/temperature", "/health/gripper/current_ma"} <= logged, logged
