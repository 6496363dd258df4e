"""A bus of emulated STS3215 servos on a pseudo-terminal: unmodified `scservo_sdk`, LeRobot's
`FeetechMotorsBus` and the SO follower/leader classes talk to it through an ordinary serial device path.

Each servo keeps its control table (EEPROM writes only with Lock = 0), answers PING, READ, WRITE,
REG_WRITE/ACTION, SYNC_READ, SYNC_WRITE and RESET as the real one does, and moves its present position
toward the goal while torque is on (a rate limit, computed when read: an idle bus costs no CPU, the
serving thread sleeps in `select`). A servo reads only what the host sends at the servo's own baud rate
(the pseudo-terminal's speed setting) and answers at the ID its ID register holds. Faults are injected per
servo (`Fault`), from tests or `smolmem hw emulate --fault`. A `Coupling` lets another model (the MuJoCo twin)
take the goals and supply the present positions, speeds, loads and currents.
"""

from __future__ import annotations

import contextlib
import logging
import os
import select
import termios
import threading
import time
import tty
from dataclasses import dataclass, field

from smolmem.servo import control_table as ct
from smolmem.servo import protocol as pr

logger = logging.getLogger(__name__)

SO_ARM_MOTORS = ("shoulder_pan", "shoulder_lift", "elbow_flex", "wrist_flex", "wrist_roll", "gripper")
FAULT_KINDS = ("silent", "bad_checksum", "partial", "id_clash", "wrong_model", "wrong_firmware", "overheat",
               "low_voltage", "high_voltage", "overload", "stall")
# termios speed constant -> baud rate; the STS3215's other rates (250k, 128k) have none (custom speeds)
TERMIOS_SPEEDS = {getattr(termios, f"B{b}"): b for b in ct.BAUD_RATES.values() if hasattr(termios, f"B{b}")}
CUSTOM_SPEED = -1
MAX_SPEED = 3400.0  # steps/s with Goal_Velocity = 0 (an unloaded STS3215 at 12 V: ~0.222 s / 60 deg)


@dataclass
class Fault:
    """Injected into one servo. `silent`: no status packets (with a value N: only the next N, as a loose cable or
    noise loses one now and then); `bad_checksum`/`partial`: corrupt or cut replies;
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


class BusServer:
    """Answers instruction packets for a set of servos (runs in the bus's own process)."""

    def __init__(self, servos: dict[int, EmulatedServo], coupling: Coupling | None = None):
        self.servos = servos
        self.coupling = coupling
        self.packets = 0

    @property
    def baudrate(self) -> int:
        first = next(iter(self.servos.values()), None)
        return ct.BAUD_RATES.get(first.get("Baud_Rate") if first else 0, 1_000_000)

    def command(self, msg: tuple):
        """A request from the parent: ("servo", id, method, args) or ("coupling", method, args)."""
        if msg[0] == "servo":
            _, sid, method, args = msg
            servo = self.servos[sid]
            if method == "get":  # readings are brought up to now first, as a READ would
                servo.advance(self.coupling)
            return getattr(servo, method)(*args)
        if msg[0] == "coupling":
            _, method, args = msg
            return getattr(self.coupling, method)(*args)
        if msg[0] == "packets":
            return self.packets
        raise ValueError(f"unknown request {msg[0]!r}")

    def serve(self, master: int, conn) -> None:
        parser = pr.PacketParser()
        while True:
            ready, _, _ = select.select([master, conn], [], [])
            if conn in ready:
                try:
                    msg = conn.recv()
                except (EOFError, OSError):
                    return
                if msg == ("stop",):
                    conn.send((True, None))
                    return
                try:
                    conn.send((True, self.command(msg)))
                except Exception as err:  # the parent re-raises it
                    conn.send((False, err))
            if master in ready:
                try:
                    data = os.read(master, 4096)
                except OSError:
                    return
                packets = parser.feed(data)
                # A host that sent another packet has given up on this reply (on a real bus it would have come
                # within microseconds): sent now, it would be read as the answer to the next request.
                next_started = bytes(parser.buffer[:2]) == pr.HEADER
                host = host_baudrate(master) if packets else None
                for i, p in enumerate(packets):
                    self.packets += 1
                    reply = self.handle(p, host)
                    if reply and i == len(packets) - 1 and not next_started and not _pending(master):
                        self._send(master, reply)

    def _send(self, master: int, data: bytes) -> None:
        time.sleep(len(data) * 10 / self.baudrate)  # the bytes' time on the wire
        with contextlib.suppress(OSError):
            os.write(master, data)

    def _status(self, s: EmulatedServo, params: bytes = b"") -> bytes:
        silent = next((f for f in s.faults if f.kind == "silent"), None)
        if silent is not None:
            if silent.value is not None:
                silent.value -= 1
                if silent.value <= 0:
                    s.faults.remove(silent)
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

    def handle(self, p: pr.Packet, host_baudrate: int | None = None) -> bytes:
        """The bytes the bus answers an instruction packet with (empty: no answer). Only servos set to the host's
        baud rate (`host_baudrate`; None: every servo) read the packet: the others see noise, as on a real bus."""
        reply = self._answer(p, [i for i, s in self.servos.items() if _hears(s, host_baudrate)])
        if p.code in (pr.WRITE, pr.SYNC_WRITE, pr.ACTION, pr.RESET):
            self._renumber()
        return reply

    def _renumber(self) -> None:
        """A servo whose ID register was written answers at its new ID from the next packet on; two servos given
        one ID clash (their replies collide), as real ones do."""
        if all(s.get("ID") == i for i, s in self.servos.items()):
            return
        renumbered: dict[int, EmulatedServo] = {}
        for s in self.servos.values():
            s.servo_id = s.get("ID")
            if s.servo_id in renumbered:
                renumbered[s.servo_id].add_fault(Fault("id_clash"))
                continue
            renumbered[s.servo_id] = s
        self.servos = renumbered

    def _answer(self, p: pr.Packet, hearing: list[int]) -> bytes:
        ids = hearing if p.servo_id == pr.BROADCAST_ID else [p.servo_id] if p.servo_id in hearing else []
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
                            for i in p.params[2:] if i in hearing)
        if p.code == pr.SYNC_WRITE and len(p.params) >= 2:
            address, length = p.params[0], p.params[1]
            body = p.params[2:]
            for k in range(0, len(body) - length, length + 1):
                sid = body[k]
                if sid in hearing:
                    self.servos[sid].write(address, body[k + 1:k + 1 + length], self.coupling)
            return b""
        return b""


class ServoProxy:
    """One servo of a running bus, seen from the process that started it."""

    def __init__(self, bus: ServoBus, servo_id: int):
        self.bus, self.servo_id = bus, servo_id

    def _call(self, method: str, *args):
        return self.bus.request("servo", self.servo_id, method, args)

    def get(self, name: str) -> int:
        return self._call("get", name)

    def set(self, name: str, value: int) -> None:
        self._call("set", name, value)

    def add_fault(self, fault: Fault) -> None:
        self._call("add_fault", fault)

    def clear_faults(self) -> None:
        self._call("clear_faults")

    def move_to(self, reported: int) -> None:
        self._call("move_to", reported)

    def has(self, kind: str) -> bool:
        return self._call("has", kind)


class ServoBus:
    """Serves `servos` on a new pseudo-terminal, from a child process, until `close()`; `port` is the device path.

    The bus runs in its own process so that a host polling the port (the Feetech SDK busy-waits for replies)
    in the caller's process never delays an answer past the SDK's ~34 ms time-out. `servo(...)` gives a
    proxy to read, set, fault or move a servo; `coupling_call(...)` reaches the coupling in the child."""

    def __init__(self, servos: dict[int, EmulatedServo], coupling: Coupling | None = None):
        import multiprocessing

        self.master, self.slave = os.openpty()
        tty.setraw(self.slave)
        self.port = os.ttyname(self.slave)
        self.ids = sorted(servos)
        ctx = multiprocessing.get_context("fork")
        self._conn, child = ctx.Pipe()
        self._lock = threading.Lock()
        self._proc = ctx.Process(target=_run_server, args=(servos, coupling, self.master, child), daemon=True,
                                 name=f"servo-bus {self.port}")
        self._proc.start()
        child.close()
        # one round trip: the bus is serving when the constructor returns, so a host's first packet does not wait
        # on a process still starting (forking a large interpreter can take longer than the SDK's time-out)
        self.request("packets")

    def __enter__(self) -> ServoBus:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def request(self, *msg):
        with self._lock:
            self._conn.send(msg)
            ok, value = self._conn.recv()
        if not ok:
            raise value
        return value

    def servo(self, motor: str | int) -> ServoProxy:
        sid = motor if isinstance(motor, int) else SO_ARM_MOTORS.index(motor) + 1
        if sid not in self.ids:
            raise KeyError(f"no servo {motor!r} on this bus (IDs {self.ids})")
        return ServoProxy(self, sid)

    def coupling_call(self, method: str, *args):
        return self.request("coupling", method, args)

    @property
    def packets(self) -> int:
        return self.request("packets")

    def close(self) -> None:
        if self._proc.is_alive():
            with contextlib.suppress(OSError, EOFError, BrokenPipeError):
                self.request("stop")
            self._proc.join(timeout=2)
            if self._proc.is_alive():
                self._proc.terminate()
                self._proc.join(timeout=2)
        self._conn.close()
        for fd in (self.master, self.slave):
            with contextlib.suppress(OSError):
                os.close(fd)


def host_baudrate(master: int) -> int:
    """The baud rate the host set on the pseudo-terminal (`CUSTOM_SPEED` for one termios has no constant for)."""
    return TERMIOS_SPEEDS.get(termios.tcgetattr(master)[5], CUSTOM_SPEED)


def _hears(servo: EmulatedServo, host: int | None) -> bool:
    """Whether `servo` reads what a host at baud rate `host` sends (None: always)."""
    own = ct.BAUD_RATES.get(servo.get("Baud_Rate"), 1_000_000)
    return host is None or own == host or (host == CUSTOM_SPEED and own not in TERMIOS_SPEEDS.values())


def _pending(fd: int) -> bool:
    """Whether bytes are waiting to be read on `fd`."""
    ready, _, _ = select.select([fd], [], [], 0)
    return bool(ready)


def _run_server(servos: dict[int, EmulatedServo], coupling: Coupling | None, master: int, conn) -> None:
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent decides when the bus stops
    # A real servo answers in hardware; on a busy machine a plain-priority child can be scheduled after the
    # host's ~34 ms time-out, so it asks for priority where the user may grant it (root or CAP_SYS_NICE).
    with contextlib.suppress(OSError):
        os.nice(-15)
    BusServer(servos, coupling).serve(master, conn)
