"""A bus of emulated STS3215 servos on a pseudo-terminal: unmodified `scservo_sdk`, LeRobot's
`FeetechMotorsBus` and the SO follower/leader classes talk to it through an ordinary serial device path.

Each servo keeps its control table (EEPROM writes only with Lock = 0), answers PING, READ, WRITE,
REG_WRITE/ACTION, SYNC_READ, SYNC_WRITE and RESET as the real one does, and moves its present position
toward the goal while torque is on (a rate limit, computed when read: an idle bus costs no CPU, the
serving thread sleeps in `select`). Faults are injected per servo (`Fault`), from tests or
`smolmem hw emulate --fault`. A `Coupling` lets another model (the MuJoCo twin) take the goals and supply
the present positions, speeds, loads and currents.
"""

from __future__ import annotations

import contextlib
import logging
import os
import select
import sys
import threading
import time
import tty
from collections.abc import Callable
from dataclasses import dataclass, field

from smolmem.servo import control_table as ct
from smolmem.servo import protocol as pr

logger = logging.getLogger(__name__)

SO_ARM_MOTORS = ("shoulder_pan", "shoulder_lift", "elbow_flex", "wrist_flex", "wrist_roll", "gripper")
FAULT_KINDS = ("silent", "bad_checksum", "partial", "id_clash", "wrong_model", "wrong_firmware", "overheat",
               "low_voltage", "high_voltage", "overload", "stall")
MAX_SPEED = 3400.0  # steps/s with Goal_Velocity = 0 (an unloaded STS3215 at 12 V: ~0.222 s / 60 deg)


@dataclass
class Fault:
    """Injected into one servo. `silent`: no status packets; `bad_checksum`/`partial`: corrupt or cut replies;
    `id_clash`: a second servo with the same ID answers at the same time; `wrong_model`/`wrong_firmware`;
    `overheat`, `low_voltage`, `high_voltage`, `overload`: readings and status error bits; `stall`: the horn
    is blocked (position stays, current and load climb)."""

    kind: str
    value: float | None = None

    def __post_init__(self) -> None:
        if self.kind not in FAULT_KINDS:
            raise ValueError(f"unknown fault {self.kind!r}; one of {', '.join(FAULT_KINDS)}")


class Coupling:
    """What another model supplies: `goal(servo_id, steps)` is told every goal; `present(servo_id)` returns
    (position, velocity, load, current) in servo units, or None to let the servo's own model answer."""

    def goal(self, servo_id: int, steps: int) -> None: ...

    def present(self, servo_id: int) -> tuple[int, int, int, int] | None:
        return None


@dataclass
class EmulatedServo:
    servo_id: int
    table: bytearray = field(default_factory=bytearray)
    faults: list[Fault] = field(default_factory=list)
    position: float = 2048.0
    _t: float = field(default_factory=time.monotonic)
    _pending: tuple[int, bytes] | None = None
    _stall_since: float | None = None
    _supply: int = ct.DEFAULTS["Present_Voltage"]

    def __post_init__(self) -> None:
        if not self.table:
            self.table = ct.factory_table(self.servo_id)
        self.position = float(self.get("Present_Position") + self.get("Homing_Offset"))
        for f in self.faults:
            self._apply_static(f)

    def has(self, kind: str) -> bool:
        return any(f.kind == kind for f in self.faults)

    def get(self, name: str) -> int:
        f = ct.FIELDS[name]
        return ct.decode(f, bytes(self.table[f.address:f.address + f.size]))

    def set(self, name: str, value: int) -> None:
        f = ct.FIELDS[name]
        self.table[f.address:f.address + f.size] = ct.encode(f, int(value))

    def add_fault(self, fault: Fault) -> None:
        if not any(f.kind.endswith("_voltage") for f in self.faults):
            self._supply = self.get("Present_Voltage")
        self.faults.append(fault)
        self._apply_static(fault)

    def clear_faults(self) -> None:
        self.faults.clear()
        self.set("Present_Temperature", ct.DEFAULTS["Present_Temperature"])
        self.set("Present_Voltage", self._supply)
        self.set("Model_Number", ct.STS3215_MODEL)
        self.set("Firmware_Minor_Version", ct.DEFAULTS["Firmware_Minor_Version"])

    def _apply_static(self, f: Fault) -> None:
        if f.kind == "wrong_model":
            self.set("Model_Number", int(f.value or 2825))
        elif f.kind == "wrong_firmware":
            self.set("Firmware_Minor_Version", int(f.value or 9))
        elif f.kind == "overheat":
            self.set("Present_Temperature", int(f.value or 78))
        elif f.kind == "low_voltage":
            self.set("Present_Voltage", int(round(10 * (f.value or 3.5))))
        elif f.kind == "high_voltage":
            self.set("Present_Voltage", int(round(10 * (f.value or 14.5))))

    def error_bits(self) -> int:
        err = 0
        v = self.get("Present_Voltage")
        if not self.get("Min_Voltage_Limit") <= v <= self.get("Max_Voltage_Limit"):
            err |= pr.ERR_VOLTAGE
        if self.get("Present_Temperature") > self.get("Max_Temperature_Limit"):
            err |= pr.ERR_OVERHEAT
        if self.has("overload") or (self._stall_since is not None and
                                    time.monotonic() - self._stall_since > self.get("Protection_Time") / 100):
            err |= pr.ERR_OVERLOAD
        return err

    def advance(self, coupling: Coupling | None = None) -> None:
        """Bring the present readings up to now."""
        now = time.monotonic()
        dt, self._t = now - self._t, now
        coupled = coupling.present(self.servo_id) if coupling else None
        if coupled is not None:
            pos, vel, load, cur = coupled
            self.position = float(pos + self.get("Homing_Offset"))
            self.set("Present_Position", int(pos) % ct.RESOLUTION)
            self.set("Present_Velocity", vel)
            self.set("Present_Load", load)
            self.set("Present_Current", cur)
            self.set("Moving", int(abs(vel) > 5))
            return
        offset = self.get("Homing_Offset")  # the servo reports (encoder - offset) and aims at (goal + offset)
        goal = float(self.get("Goal_Position") + offset)
        torque = self.get("Torque_Enable") == 1
        error = goal - self.position
        if torque and self.has("stall") and abs(error) > 20:
            self._stall_since = self._stall_since or now
            self.set("Present_Velocity", 0)
            self.set("Present_Load", 1000 if error > 0 else -1000)
            self.set("Present_Current", int(self.get("Protection_Current") * 1.6))
            self.set("Moving", 0)
            return
        self._stall_since = None
        if torque and abs(error) > 0.5:
            speed = self.get("Goal_Velocity") or MAX_SPEED
            move = max(-speed * dt, min(speed * dt, error))
            self.position += move
            vel = int(round(move / dt)) if dt > 0 else 0
            self.set("Present_Velocity", max(-32767, min(32767, vel)))
            self.set("Present_Load", int(max(-1000, min(1000, error / 4))))
            self.set("Present_Current", int(min(300, 20 + abs(error) / 8)))
            self.set("Moving", 1)
        else:
            self.set("Present_Velocity", 0)
            self.set("Present_Load", 0)
            self.set("Present_Current", 3 if torque else 0)
            self.set("Moving", 0)
        self.set("Present_Position", int(round(self.position - offset)) % ct.RESOLUTION)

    def move_to(self, reported: int) -> None:
        """Put the horn where the servo will report `reported` (a hand moving a torque-free joint)."""
        self.position = float(reported + self.get("Homing_Offset"))
        self.set("Present_Position", int(reported) % ct.RESOLUTION)

    def read(self, address: int, length: int, coupling: Coupling | None = None) -> bytes:
        self.advance(coupling)
        return bytes(self.table[address:address + length]).ljust(length, b"\0")

    def write(self, address: int, data: bytes, coupling: Coupling | None = None) -> None:
        """Write like the servo: read-only bytes and, with Lock = 1, EEPROM bytes are left as they are."""
        self.advance(coupling)
        locked = self.get("Lock") == 1
        for i, b in enumerate(data):
            a = address + i
            if a >= ct.TABLE_SIZE or a in ct.READ_ONLY or (a < ct.EEPROM_END and locked):
                continue
            self.table[a] = b
        goal = ct.FIELDS["Goal_Position"]
        writes_goal = address <= goal.address < address + len(data)
        if writes_goal and coupling is not None:
            coupling.goal(self.servo_id, self.get("Goal_Position"))
        if self.get("Torque_Enable") == 0:
            self._stall_since = None

    def reset(self) -> None:
        self.table = ct.factory_table(self.servo_id)
        for f in self.faults:
            self._apply_static(f)


SUPPLY = {7.4: 5.0, 12.0: 12.0}  # what SO-ARM kits power each STS3215 variant with
MAX_VOLTAGE_LIMIT = {7.4: 80, 12.0: 140}  # 0.1 V


def so_arm_servos(present: dict[str, int] | None = None, calibration: dict[str, dict] | None = None,
                  motor_voltage: float = 7.4, supply: float | None = None) -> dict[int, EmulatedServo]:
    """IDs 1-6 with LeRobot's SO-100/SO-101 motor order, of the 7.4 V (the kit's, on 5 V) or 12 V variant;
    `calibration` (LeRobot's file) preloads the EEPROM."""
    servos = {}
    for i, motor in enumerate(SO_ARM_MOTORS, start=1):
        s = EmulatedServo(i)
        s.set("Max_Voltage_Limit", MAX_VOLTAGE_LIMIT[motor_voltage])
        s.set("Present_Voltage", int(round((supply or SUPPLY[motor_voltage]) * 10)))
        if calibration and motor in calibration:
            c = calibration[motor]
            for name, key in (("Homing_Offset", "homing_offset"), ("Min_Position_Limit", "range_min"),
                              ("Max_Position_Limit", "range_max")):
                s.set(name, int(c[key]))
        pos = (present or {}).get(motor, 2048)
        s.set("Goal_Position", pos)
        s.move_to(pos)
        servos[i] = s
    return servos


class ServoBus:
    """Serves `servos` on a new pseudo-terminal until `close()`; `port` is the device path to open."""

    def __init__(self, servos: dict[int, EmulatedServo], coupling: Coupling | None = None,
                 on_packet: Callable[[pr.Packet], None] | None = None):
        self.servos = servos
        self.coupling = coupling
        self.on_packet = on_packet
        self.packets = 0
        self.master, self.slave = os.openpty()
        tty.setraw(self.slave)
        self.port = os.ttyname(self.slave)
        self._parser = pr.PacketParser()
        self._stop_r, self._stop_w = os.pipe()
        self._lock = threading.Lock()
        # A host in the same process (tests, the twin coupling) busy-polls the port; a short switch interval
        # lets this thread answer within the SDK's ~34 ms reply time-out even then.
        sys.setswitchinterval(min(sys.getswitchinterval(), 0.0005))
        self._thread = threading.Thread(target=self._serve, name=f"servo-bus {self.port}", daemon=True)
        self._thread.start()

    def __enter__(self) -> ServoBus:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    @property
    def baudrate(self) -> int:
        first = next(iter(self.servos.values()), None)
        return ct.BAUD_RATES.get(first.get("Baud_Rate") if first else 0, 1_000_000)

    def servo(self, motor: str | int) -> EmulatedServo:
        sid = motor if isinstance(motor, int) else SO_ARM_MOTORS.index(motor) + 1
        return self.servos[sid]

    def close(self) -> None:
        if self._thread.is_alive():
            os.write(self._stop_w, b"x")
            self._thread.join(timeout=2)
        for fd in (self.master, self.slave, self._stop_r, self._stop_w):
            with contextlib.suppress(OSError):
                os.close(fd)

    def _serve(self) -> None:
        while True:
            ready, _, _ = select.select([self.master, self._stop_r], [], [])
            if self._stop_r in ready:
                return
            try:
                data = os.read(self.master, 4096)
            except OSError:
                return
            for p in self._parser.feed(data):
                self.packets += 1
                if self.on_packet:
                    self.on_packet(p)
                with self._lock:
                    reply = self.handle(p)
                if reply:
                    self._send(reply)

    def _send(self, data: bytes) -> None:
        # the bytes' time on the wire (well under a millisecond): waited without giving up the GIL, which a
        # host polling the port in the same process may not hand back for milliseconds
        until = time.perf_counter() + len(data) * 10 / self.baudrate
        while time.perf_counter() < until:
            pass
        with contextlib.suppress(OSError):
            os.write(self.master, data)

    def _status(self, s: EmulatedServo, params: bytes = b"") -> bytes:
        if s.has("silent"):
            return b""
        reply = pr.packet(s.servo_id, s.error_bits(), params)
        if s.has("bad_checksum"):
            reply = reply[:-1] + bytes([(reply[-1] + 1) & 0xFF])
        if s.has("partial"):
            reply = reply[: max(3, len(reply) // 2)]
        if s.has("id_clash"):  # a second servo with this ID talks over the first: the bytes collide
            other = pr.packet(s.servo_id, 0, bytes(len(params)))
            reply = bytes(a | b for a, b in zip(reply, other, strict=False)) + reply[len(other):]
            reply = reply[:-1] + bytes([(reply[-1] ^ 0x5A) & 0xFF])
        return reply

    def handle(self, p: pr.Packet) -> bytes:
        """The bytes the bus answers an instruction packet with (empty: no answer)."""
        ids = list(self.servos) if p.servo_id == pr.BROADCAST_ID else [p.servo_id] if p.servo_id in self.servos else []
        if p.code == pr.PING:
            return b"".join(self._status(self.servos[i]) for i in ids)
        if p.code == pr.READ and len(p.params) == 2 and p.servo_id != pr.BROADCAST_ID:
            return b"".join(self._status(self.servos[i], self.servos[i].read(p.params[0], p.params[1], self.coupling))
                            for i in ids)
        if p.code in (pr.WRITE, pr.REG_WRITE) and p.params:
            for i in ids:
                if p.code == pr.WRITE:
                    self.servos[i].write(p.params[0], p.params[1:], self.coupling)
                else:
                    self.servos[i]._pending = (p.params[0], bytes(p.params[1:]))
            return b"" if p.servo_id == pr.BROADCAST_ID else b"".join(self._status(self.servos[i]) for i in ids)
        if p.code == pr.ACTION:
            for i in ids:
                s = self.servos[i]
                if s._pending:
                    s.write(*s._pending, self.coupling)
                    s._pending = None
            return b""
        if p.code == pr.RESET:
            for i in ids:
                self.servos[i].reset()
            return b"" if p.servo_id == pr.BROADCAST_ID else b"".join(self._status(self.servos[i]) for i in ids)
        if p.code == pr.SYNC_READ and len(p.params) >= 2:
            address, length = p.params[0], p.params[1]
            return b"".join(self._status(self.servos[i], self.servos[i].read(address, length, self.coupling))
                            for i in p.params[2:] if i in self.servos)
        if p.code == pr.SYNC_WRITE and len(p.params) >= 2:
            address, length = p.params[0], p.params[1]
            body = p.params[2:]
            for k in range(0, len(body) - length, length + 1):
                sid = body[k]
                if sid in self.servos:
                    self.servos[sid].write(address, body[k + 1:k + 1 + length], self.coupling)
            return b""
        return b""
