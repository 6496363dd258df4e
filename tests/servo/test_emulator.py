"""The emulated SO bus through the real Feetech SDK and LeRobot's own classes: instructions, the EEPROM lock,
faults as LeRobot reports them, calibration with scripted joint motion, leader -> follower teleoperation,
and the twin moved by a follower's commands."""

import json
import time

import pytest
from servo_helpers import connect_retrying, retrying

from smolmem.servo import protocol as pr
from smolmem.servo.emulator import Fault, ServoBus, so_arm_servos

CALIBRATION = {
    "shoulder_pan": {"id": 1, "drive_mode": 0, "homing_offset": -1470, "range_min": 758, "range_max": 3292},
    "shoulder_lift": {"id": 2, "drive_mode": 0, "homing_offset": 157, "range_min": 812, "range_max": 3210},
    "elbow_flex": {"id": 3, "drive_mode": 0, "homing_offset": -1101, "range_min": 870, "range_max": 3091},
    "wrist_flex": {"id": 4, "drive_mode": 0, "homing_offset": 1096, "range_min": 801, "range_max": 3200},
    "wrist_roll": {"id": 5, "drive_mode": 0, "homing_offset": 1460, "range_min": 0, "range_max": 4095},
    "gripper": {"id": 6, "drive_mode": 0, "homing_offset": 1407, "range_min": 2016, "range_max": 3400},
}


@pytest.fixture
def bus():
    with ServoBus(so_arm_servos(calibration=CALIBRATION)) as b:
        yield b


@pytest.fixture
def sdk(bus):
    import scservo_sdk as scs

    port = scs.PortHandler(bus.port)
    assert port.openPort() and port.setBaudRate(1_000_000)
    yield port, scs.PacketHandler(0)
    port.closePort()


def test_the_feetech_sdk_pings_reads_writes_and_syncs(bus, sdk):
    import scservo_sdk as scs

    port, ph = sdk
    assert ph.ping(port, 1) == (777, scs.COMM_SUCCESS, 0)
    assert ph.read2ByteTxRx(port, 3, 56)[1:] == (scs.COMM_SUCCESS, 0)
    assert ph.write2ByteTxRx(port, 3, 42, 2300)[0] == scs.COMM_SUCCESS and ph.write1ByteTxRx(port, 3, 40, 1)[0] == 0
    time.sleep(0.15)
    assert ph.read2ByteTxRx(port, 3, 56)[0] == 2300
    writer = scs.GroupSyncWrite(port, ph, 42, 2)
    for i in (1, 2):
        writer.addParam(i, [0x00, 0x08])  # 2048
    assert writer.txPacket() == scs.COMM_SUCCESS
    reader = scs.GroupSyncRead(port, ph, 42, 2)
    for i in range(1, 7):
        reader.addParam(i)
    assert reader.txRxPacket() == scs.COMM_SUCCESS
    assert [reader.getData(i, 42, 2) for i in (1, 2)] == [2048, 2048]
    # REG_WRITE waits for ACTION
    assert ph.regWriteTxRx(port, 4, 42, 2, [0x10, 0x08])[0] == scs.COMM_SUCCESS
    assert bus.servo(4).get("Goal_Position") != 2064
    ph.action(port, pr.BROADCAST_ID)
    time.sleep(0.01)
    assert bus.servo(4).get("Goal_Position") == 2064


def test_eeprom_needs_the_lock_open_and_reset_restores_the_factory_table(bus, sdk):
    port, ph = sdk
    ph.write2ByteTxRx(port, 2, 9, 100)  # Min_Position_Limit with Lock = 1: ignored
    assert bus.servo(2).get("Min_Position_Limit") == 812
    ph.write1ByteTxRx(port, 2, 55, 0)
    ph.write2ByteTxRx(port, 2, 9, 100)
    assert bus.servo(2).get("Min_Position_Limit") == 100
    ph.write2ByteTxRx(port, 2, 56, 5)  # read-only
    assert bus.servo(2).get("Present_Position") != 5
    ph.txRxPacket(port, [0xFF, 0xFF, 2, 2, pr.RESET, 0])
    assert bus.servo(2).get("Min_Position_Limit") == 0 and bus.servo(2).get("ID") == 2


def test_lerobot_bus_reads_and_writes_degrees(bus):
    from lerobot.motors import Motor, MotorCalibration, MotorNormMode
    from lerobot.motors.feetech import FeetechMotorsBus

    motors = {m: Motor(c["id"], "sts3215", MotorNormMode.DEGREES if m != "gripper" else MotorNormMode.RANGE_0_100)
              for m, c in CALIBRATION.items()}
    fb = FeetechMotorsBus(bus.port, motors, calibration={m: MotorCalibration(**c) for m, c in CALIBRATION.items()})
    connect_retrying(fb)
    try:
        assert fb.is_calibrated
        fb.enable_torque()
        fb.sync_write("Goal_Position", {"elbow_flex": 30.0, "gripper": 80.0})
        time.sleep(0.6)  # ~1100 steps at the servo's ~3400 steps/s
        pos = fb.sync_read("Present_Position")
        assert pos["elbow_flex"] == pytest.approx(30.0, abs=0.2) and pos["gripper"] == pytest.approx(80.0, abs=0.2)
    finally:
        fb.disconnect()
    assert all(bus.servo(i).get("Torque_Enable") == 0 for i in range(1, 7))


@pytest.mark.parametrize("fault,message", [
    (Fault("silent"), "no status packet|Missing motor IDs|Failed to"),
    (Fault("wrong_model", 2825), "model|Model"),
])
def test_faults_fail_lerobots_connect_with_its_own_error(fault, message):
    from lerobot.robots.so_follower import SO101Follower, SO101FollowerConfig

    servos = so_arm_servos(calibration=CALIBRATION)
    servos[3].add_fault(fault)
    with ServoBus(servos) as bus, pytest.raises(Exception, match=message):
        SO101Follower(SO101FollowerConfig(port=bus.port, id="x")).bus.connect()


@pytest.mark.parametrize("kind,bit", [("overheat", pr.ERR_OVERHEAT), ("low_voltage", pr.ERR_VOLTAGE),
                                      ("high_voltage", pr.ERR_VOLTAGE), ("overload", pr.ERR_OVERLOAD)])
def test_status_error_bits_reach_the_sdk(bus, sdk, kind, bit):
    port, ph = sdk
    bus.servo(5).add_fault(Fault(kind))
    _, comm, error = ph.read1ByteTxRx(port, 5, 63)
    assert comm == 0 and error & bit


@pytest.mark.parametrize("kind", ["bad_checksum", "partial", "id_clash"])
def test_corrupt_replies_are_comm_errors_not_data(bus, sdk, kind):
    import scservo_sdk as scs

    port, ph = sdk
    bus.servo(2).add_fault(Fault(kind))
    value, comm, _ = ph.read2ByteTxRx(port, 2, 56)
    assert comm != scs.COMM_SUCCESS
    assert ph.read2ByteTxRx(port, 1, 56)[1] == scs.COMM_SUCCESS  # the rest of the bus still works


def test_a_stalled_servo_draws_current_and_then_reports_overload(bus, sdk):
    port, ph = sdk
    s = bus.servo(6)
    s.add_fault(Fault("stall"))
    s.set("Protection_Time", 10)  # 0.1 s
    ph.write1ByteTxRx(port, 6, 40, 1)
    ph.write2ByteTxRx(port, 6, 42, 1000)
    before = s.get("Present_Position")
    current, comm, _ = ph.read2ByteTxRx(port, 6, 69)
    assert comm == 0 and current > s.get("Protection_Current")
    time.sleep(0.15)
    _, _, error = ph.read2ByteTxRx(port, 6, 56)
    assert error & pr.ERR_OVERLOAD and s.get("Present_Position") == before


def test_lerobot_calibrates_against_scripted_joint_motion(tmp_path, monkeypatch):
    """`SO101Follower.calibrate()` as lerobot-calibrate runs it: ENTER at the middle pose, then each joint is
    swept through its range (scripted on the emulated horns), ENTER again."""
    import lerobot.motors.motors_bus as motors_bus
    from lerobot.robots.so_follower import SO101Follower, SO101FollowerConfig

    sweep = {"shoulder_pan": (900, 3100), "shoulder_lift": (800, 3300), "elbow_flex": (950, 3000),
             "wrist_flex": (700, 3350), "gripper": (2000, 3380)}
    with ServoBus(so_arm_servos()) as bus:
        monkeypatch.setattr("builtins.input", lambda *a: "")
        calls = {"n": 0}

        def scripted_enter() -> bool:
            calls["n"] += 1
            for motor, (lo, hi) in sweep.items():
                bus.servo(motor).move_to({1: lo, 2: hi}.get(calls["n"], 2047))
            return calls["n"] > 3

        monkeypatch.setattr(motors_bus, "enter_pressed", scripted_enter)
        robot = SO101Follower(SO101FollowerConfig(port=bus.port, id="scripted", calibration_dir=tmp_path))
        connect_retrying(robot.bus)
        robot.calibrate()
        saved = json.loads((tmp_path / "scripted.json").read_text())
        for motor, (lo, hi) in sweep.items():
            assert (saved[motor]["range_min"], saved[motor]["range_max"]) == (lo, hi)
        assert (saved["wrist_roll"]["range_min"], saved["wrist_roll"]["range_max"]) == (0, 4095)
        assert robot.bus.is_calibrated
        robot.bus.disconnect()


def test_leader_to_follower_teleoperation_over_two_emulated_buses(tmp_path):
    from lerobot.robots.so_follower import SO101Follower, SO101FollowerConfig
    from lerobot.teleoperators.so_leader import SO101Leader, SO101LeaderConfig

    (tmp_path / "f").mkdir()
    (tmp_path / "l").mkdir()
    (tmp_path / "f" / "arm.json").write_text(json.dumps(CALIBRATION))
    (tmp_path / "l" / "arm.json").write_text(json.dumps(CALIBRATION))
    with ServoBus(so_arm_servos(calibration=CALIBRATION)) as fbus, ServoBus(so_arm_servos(calibration=CALIBRATION)) as lbus:
        follower = SO101Follower(SO101FollowerConfig(port=fbus.port, id="arm", calibration_dir=tmp_path / "f"))
        leader = SO101Leader(SO101LeaderConfig(port=lbus.port, id="arm", calibration_dir=tmp_path / "l"))
        connect_retrying(follower)
        connect_retrying(leader)
        try:
            lbus.servo("elbow_flex").move_to(1500)  # a hand moves the leader's elbow
            lbus.servo("gripper").move_to(3000)
            for _ in range(15):
                retrying(follower.send_action, retrying(leader.get_action))
                time.sleep(0.03)
            want, got = retrying(leader.get_action), retrying(follower.get_observation)
            assert got["elbow_flex.pos"] == pytest.approx(want["elbow_flex.pos"], abs=0.5)
            assert got["gripper.pos"] == pytest.approx(want["gripper.pos"], abs=0.5)
            assert abs(want["elbow_flex.pos"]) > 10
        finally:
            follower.disconnect()
            leader.disconnect()


@pytest.mark.slow
def test_a_follower_on_the_twin_coupled_bus_moves_the_twin(tmp_path):
    from lerobot.robots.so_follower import SO101Follower, SO101FollowerConfig

    from smolmem.servo.twin_coupling import TwinCoupling, twin_calibration

    cal = twin_calibration("so101")
    (tmp_path / "twin.json").write_text(json.dumps(cal))
    coupling = TwinCoupling("so101", "PickPlace", cal)
    rest = coupling.arm.to_lerobot(coupling.data.qpos[coupling.qpos])
    with ServoBus(so_arm_servos(calibration=cal), coupling) as bus:
        robot = SO101Follower(SO101FollowerConfig(port=bus.port, id="twin", calibration_dir=tmp_path))
        connect_retrying(robot)
        try:
            obs = robot.get_observation()
            assert obs["shoulder_lift.pos"] == pytest.approx(float(rest[1]), abs=0.5)  # the twin's rest pose
            target = {"shoulder_pan.pos": 25.0, "shoulder_lift.pos": -30.0, "elbow_flex.pos": 30.0,
                      "wrist_flex.pos": 50.0, "wrist_roll.pos": 0.0, "gripper.pos": 60.0}
            robot.send_action(target)
            for _ in range(20):
                time.sleep(0.05)
                robot.get_observation()
            q = bus.coupling_call("joints")  # the twin runs in the bus's process
            assert q[0] == pytest.approx(25.0, abs=1.5) and q[1] == pytest.approx(-30.0, abs=3.0)
            obs = robot.get_observation()
            assert obs["shoulder_pan.pos"] == pytest.approx(float(q[0]), abs=0.2)
        finally:
            robot.disconnect()


def test_doctor_and_find_report_each_servo_with_the_fix():
    from smolmem.servo.doctor import examine, find_arms, format_reports

    servos = so_arm_servos(calibration=CALIBRATION)
    servos[2].add_fault(Fault("silent"))
    servos[4].add_fault(Fault("wrong_firmware", 9))
    servos[5].add_fault(Fault("high_voltage", 12.0))  # 7.4 V motors on a 12 V supply
    with ServoBus(servos) as bus:
        reports = {r.servo_id: r for r in examine(bus.port)}
        assert reports[1].limits == (758, 3292) and reports[1].homing_offset == -1470 and reports[1].model == 777
        assert [f.split(" (")[0] for f in reports[1].fixes] == ["firmware differs between servos"]  # 4's, for all
        assert reports[2].verdict == "no answer" and "same ID" in reports[2].fixes[0]
        assert any("firmware differs" in f for f in reports[4].fixes)
        assert any("12.0 V on a 7.4 V servo" in f for f in reports[5].fixes) and reports[5].voltage == 12.0
        assert reports[1].voltage == 5.0  # the kit's 5 V supply
        text = format_reports(bus.port, list(reports.values()))
        assert "NO ANSWER" in text and "need attention" in text
        assert find_arms([bus.port, "/dev/does-not-exist"]) == {bus.port: [1, 3, 4, 5, 6]}


@pytest.mark.slow
def test_lerobot_teleoperate_runs_the_safe_follower_on_the_emulated_twin(tmp_path):
    """`smolmem hw emulate --twin --leader` in its own process, then LeRobot's own CLI against its two ports."""
    import os
    import signal
    import subprocess
    import sys
    from pathlib import Path

    bin_dir = Path(sys.executable).parent
    env = {**os.environ, "HF_LEROBOT_CALIBRATION": str(tmp_path / "calibration"), "MUJOCO_GL": "egl"}
    emu = subprocess.Popen([str(bin_dir / "smolmem"), "hw", "emulate", "--twin", "--leader", "--write-calibration", "t"],
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    try:
        follower, leader = emu.stdout.readline().strip(), emu.stdout.readline().strip()
        assert follower.startswith("/dev/") and leader.startswith("/dev/")
        proc = subprocess.run([str(bin_dir / "lerobot-teleoperate"), "--robot.type=smolmem_so101_follower",
                               f"--robot.port={follower}", "--robot.id=t", "--teleop.type=so101_leader",
                               f"--teleop.port={leader}", "--teleop.id=t", "--teleop_time_s=2"],
                              capture_output=True, text=True, timeout=120, env=env)
        assert proc.returncode == 0, proc.stderr[-3000:]
        assert "SmolMemSOFollower disconnected" in proc.stderr + proc.stdout
    finally:
        emu.send_signal(signal.SIGTERM)
        assert emu.wait(timeout=10) == 0
