"""`smolmem hw setup`: a servo gets its ID and 1 Mbaud through LeRobot's own `setup_motor`, on the emulated bus,
only when it is alone there; a second servo, colliding replies or another model are refused with nothing written."""

import subprocess
import sys
from pathlib import Path

import pytest

from smolmem.errors import SmolMemError
from smolmem.servo import control_table as ct
from smolmem.servo.emulator import EmulatedServo, Fault, ServoBus
from smolmem.servo.motor_setup import scan, setup_servo


def factory_servo(servo_id: int = 1, baud_code: int = 0) -> EmulatedServo:
    """A servo as it leaves the factory (ID 1, 1 Mbaud), or as another setup left it."""
    servo = EmulatedServo(servo_id)
    servo.set("Baud_Rate", baud_code)
    return servo


def test_a_new_servo_alone_on_the_bus_becomes_the_gripper():
    with ServoBus({1: factory_servo()}) as bus:
        result = setup_servo(bus.port, "gripper")
        assert (result.old.servo_id, result.old.baudrate, result.servo_id) == (1, 1_000_000, 6)
        assert [(s.servo_id, s.baudrate, s.model) for s in scan(bus.port)[0]] == [(6, 1_000_000, ct.STS3215_MODEL)]


def test_a_servo_at_another_baud_rate_is_found_and_moved_to_1_mbaud():
    with ServoBus({4: factory_servo(4, baud_code=1)}) as bus:  # ID 4 at 500 kbaud: invisible at 1 Mbaud
        assert [(s.servo_id, s.baudrate) for s in scan(bus.port, (1_000_000,))[0]] == []
        result = setup_servo(bus.port, "elbow_flex")
        assert (result.old.servo_id, result.old.baudrate) == (4, 500_000)
        assert [(s.servo_id, s.baudrate) for s in scan(bus.port)[0]] == [(3, 1_000_000)]


def test_two_servos_on_the_bus_are_refused_and_neither_is_renamed():
    with ServoBus({1: factory_servo(1), 6: factory_servo(6)}) as bus:
        with pytest.raises(SmolMemError, match=r"2 servos answer.*ID 1 at 1000000 baud, ID 6 at 1000000 baud.*"
                                               r"connect only the wrist_roll servo.*nothing was written"):
            setup_servo(bus.port, "wrist_roll")
        assert sorted(s.servo_id for s in scan(bus.port)[0]) == [1, 6]


def test_two_servos_sharing_an_id_collide_and_are_refused():
    clashing = factory_servo(1)
    clashing.add_fault(Fault("id_clash"))
    with ServoBus({1: clashing}) as bus, pytest.raises(SmolMemError, match="replies collide.*same ID"):
        setup_servo(bus.port, "gripper")


def test_no_servo_and_another_model_are_clear_errors():
    with ServoBus({}) as bus, pytest.raises(SmolMemError, match="no servo answers.*power"):
        setup_servo(bus.port, "gripper")
    other = factory_servo()
    other.add_fault(Fault("wrong_model", 1284))
    with ServoBus({1: other}) as bus, pytest.raises(SmolMemError, match="model number 1284, not an STS3215"):
        setup_servo(bus.port, "gripper")
    with pytest.raises(SmolMemError, match="no serial port /dev/does-not-exist.*smolmem hw find"):
        setup_servo("/dev/does-not-exist", "gripper")
    from smolmem.servo.port_lock import PortLock

    with ServoBus({1: factory_servo()}) as bus:  # a driver still running on the port: nothing is sent under it
        running = PortLock(bus.port)
        running.acquire()
        try:
            with pytest.raises(SmolMemError, match="in use by another program"):
                setup_servo(bus.port, "gripper")
        finally:
            running.release()
        assert bus.servo(1).get("ID") == 1


def test_renaming_a_servo_onto_an_id_in_use_shows_as_a_clash_on_the_emulated_bus():
    """What LeRobot's setup does with two servos connected (it writes to the first one a ping finds): both end up
    with one ID, and the emulator answers as two such servos do."""
    from lerobot.motors import Motor, MotorNormMode
    from lerobot.motors.feetech import FeetechMotorsBus

    with ServoBus({1: factory_servo(1), 6: factory_servo(6)}) as bus:
        lerobot_bus = FeetechMotorsBus(bus.port, {"gripper": Motor(6, "sts3215", MotorNormMode.RANGE_M100_100)})
        with pytest.raises(ConnectionError, match="Incorrect status packet"):  # its next write, to ID 6, collides
            lerobot_bus.setup_motor("gripper", initial_baudrate=1_000_000, initial_id=1)
        lerobot_bus.port_handler.closePort()
        found, corrupt = scan(bus.port, (1_000_000,))
        assert found == [] and corrupt == {1_000_000: 1}  # the two ID-6 replies collide


def test_the_command_sets_up_one_motor():
    with ServoBus({1: factory_servo()}) as bus:
        proc = subprocess.run([str(Path(sys.executable).parent / "smolmem"), "hw", "setup", "--port", bus.port,
                               "--motor", "wrist_flex", "--yes"], capture_output=True, text=True, timeout=120)
        assert proc.returncode == 0, proc.stderr[-2000:]
        assert "wrist_flex: ID 1 at 1000000 baud -> ID 4 at 1000000 baud" in proc.stdout
