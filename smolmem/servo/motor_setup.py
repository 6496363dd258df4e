"""Giving a servo its ID and baud rate (`smolmem hw setup`), one servo on the bus at a time, refusing a clash.

A new STS3215 answers as ID 1 at 1 Mbaud, so every servo of an arm must be given its own ID before the arm is
daisy-chained. LeRobot's `setup_motor` writes to the first servo a broadcast ping finds: with two servos on the
bus it renames one of them silently, and two servos end up sharing an ID, which shows later as "There is no
status packet" or a failed `sync_read`. Here the bus is scanned at every baud rate first; the write goes ahead
only when exactly one servo answers, and it is an STS3215. Colliding replies (two servos that already share an
ID) are refused too. The write itself is LeRobot's `FeetechMotorsBus.setup_motor`; afterwards the servo must
answer at its new ID and baud rate.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass

from smolmem.errors import SmolMemError
from smolmem.schema import MOTOR_NAMES
from smolmem.servo import control_table as ct
from smolmem.servo import protocol as pr
from smolmem.servo.port_lock import PortLock
from smolmem.servo.safety import NO_STATUS_CAUSES

logger = logging.getLogger(__name__)

DEFAULT_BAUDRATE = 1_000_000  # what LeRobot's SO arms run at
SCAN_BAUDRATES = tuple(ct.BAUD_RATES.values())
REPLY_WINDOW_S = 0.05  # every servo's status packet to a broadcast ping arrives well within this


@dataclass(frozen=True)
class FoundServo:
    servo_id: int
    baudrate: int
    model: int


@dataclass(frozen=True)
class SetupResult:
    motor: str
    old: FoundServo
    servo_id: int
    baudrate: int


class _Port:
    """The serial port through the Feetech SDK's port handler (raw bytes, any baud rate)."""

    def __init__(self, port: str):
        import scservo_sdk as scs

        self.handler = scs.PortHandler(port)
        try:
            opened = self.handler.openPort()
        except Exception as err:  # pyserial: missing, busy, no permission
            raise SmolMemError(f"cannot open {port}: {err} (is another program using it? on Linux, are you in the "
                               "dialout group?)") from err
        if not opened:
            raise SmolMemError(f"cannot open {port}")

    def broadcast_ping(self, baudrate: int) -> tuple[dict[int, int], int]:
        """IDs that answer a broadcast PING at `baudrate` -> their model number, and the number of corrupt replies."""
        if not self.handler.setBaudRate(baudrate):
            return {}, 0
        self.handler.clearPort()
        self.handler.writePort(pr.packet(pr.BROADCAST_ID, pr.PING))
        parser = pr.PacketParser()
        replies: list[pr.Packet] = []
        deadline = time.monotonic() + REPLY_WINDOW_S
        while time.monotonic() < deadline:
            data = self.handler.readPort(256)
            if data:
                replies += parser.feed(bytes(data))
            else:
                time.sleep(0.001)
        models = {}
        for p in replies:
            models[p.servo_id] = self.read_model(p.servo_id)
        return models, parser.dropped + (len(parser.buffer) > 1)  # a checksum that failed, or a cut reply

    def read_model(self, servo_id: int) -> int:
        import scservo_sdk as scs

        for _ in range(3):  # a reply lost once is not another model
            model, comm, _ = scs.PacketHandler(0).read2ByteTxRx(self.handler, servo_id,
                                                                 ct.FIELDS["Model_Number"].address)
            if comm == scs.COMM_SUCCESS:
                return model
        return -1

    def close(self) -> None:
        self.handler.closePort()


def scan(port: str, baudrates: tuple[int, ...] = SCAN_BAUDRATES) -> tuple[list[FoundServo], dict[int, int]]:
    """Every servo that answers on `port`, at any of `baudrates`, and the corrupt replies seen per baud rate."""
    p = _Port(port)
    found, corrupt = [], {}
    try:
        for baudrate in baudrates:
            models, bad = p.broadcast_ping(baudrate)
            found += [FoundServo(sid, baudrate, model) for sid, model in sorted(models.items())]
            if bad:
                corrupt[baudrate] = bad
    finally:
        p.close()
    return found, corrupt


def motor_id(motor: str) -> int:
    """The ID LeRobot's SO-100/SO-101 classes give `motor` (shoulder_pan 1 ... gripper 6)."""
    if motor not in MOTOR_NAMES:
        raise SmolMemError(f"unknown motor {motor!r}: the SO arms' motors are {', '.join(MOTOR_NAMES)}")
    return MOTOR_NAMES.index(motor) + 1


def setup_servo(port: str, motor: str) -> SetupResult:
    """Give the one servo on `port` the ID of `motor` and LeRobot's 1 Mbaud; refuses unless exactly one STS3215
    answers."""

    target = motor_id(motor)
    lock = PortLock(port)
    lock.acquire()
    try:
        return _setup_servo(port, motor, target)
    finally:
        lock.release()


def _setup_servo(port: str, motor: str, target: int) -> SetupResult:
    from lerobot.motors import Motor, MotorNormMode
    from lerobot.motors.feetech import FeetechMotorsBus

    found, corrupt = scan(port)
    if corrupt:
        rates = ", ".join(f"{b} baud" for b in corrupt)
        raise SmolMemError(f"replies collide on {port} ({rates}): two servos answer at once, most likely with the "
                           f"same ID. Connect only the {motor} servo and run this again; nothing was written")
    if not found:
        raise SmolMemError(f"no servo answers on {port} at any baud rate. Connect the {motor} servo (alone) to the "
                           f"controller board and power it. Check: {'; '.join(NO_STATUS_CAUSES[:2])}")
    if len(found) > 1:
        who = ", ".join(f"ID {s.servo_id} at {s.baudrate} baud" for s in found)
        raise SmolMemError(f"{len(found)} servos answer on {port} ({who}): connect only the {motor} servo. Setting "
                           "an ID with others on the bus renames one of them and leaves two servos sharing an ID; "
                           "nothing was written")
    old = found[0]
    if old.model != ct.STS3215_MODEL:
        raise SmolMemError(f"the servo on {port} (ID {old.servo_id}) reports model number {old.model}, not an "
                           f"STS3215 ({ct.STS3215_MODEL}): SO arms need STS3215 servos; nothing was written")
    bus = FeetechMotorsBus(port, {motor: Motor(target, "sts3215", MotorNormMode.RANGE_M100_100)})
    try:
        bus.setup_motor(motor, initial_baudrate=old.baudrate, initial_id=old.servo_id)
    finally:
        if bus.port_handler.is_open:
            bus.port_handler.closePort()
    baudrate = DEFAULT_BAUDRATE
    after, _ = scan(port, (baudrate,))
    if [s.servo_id for s in after] != [target]:
        raise SmolMemError(f"after the write the {motor} servo does not answer as ID {target} at {baudrate} baud "
                           f"(answering: {[s.servo_id for s in after]}): power it off and on, then run this again")
    logger.info("%s: ID %d at %d baud -> ID %d at %d baud", motor, old.servo_id, old.baudrate, target, baudrate)
    return SetupResult(motor, old, target, baudrate)
