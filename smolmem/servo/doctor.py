"""Finding an arm's port and checking its servos (`smolmem hw find`, `smolmem hw doctor`), through the Feetech
SDK directly so that it works before any calibration and on a bus LeRobot would refuse.

The doctor pings every ID it is asked about and, for each servo that answers, reads the model number,
firmware, supply voltage against the motor's rating, temperature, position limits and homing offset, torque
and the status error bits; each row gets a verdict and, where something is wrong, the fix.
"""

from __future__ import annotations

import glob
from dataclasses import asdict, dataclass, field

from smolmem.errors import SmolMemError
from smolmem.servo import control_table as ct
from smolmem.servo import protocol as pr
from smolmem.servo.emulator import SO_ARM_MOTORS
from smolmem.servo.port_lock import PortLock
from smolmem.servo.safety import NO_STATUS_CAUSES, HealthThresholds

PORT_PATTERNS = ("/dev/ttyACM*", "/dev/ttyUSB*", "/dev/tty.usbmodem*", "/dev/tty.usbserial*", "/dev/cu.usbmodem*")


@dataclass
class ServoReport:
    servo_id: int
    motor: str
    answered: bool
    model: int | None = None
    firmware: str | None = None
    voltage: float | None = None
    temperature: float | None = None
    limits: tuple[int, int] | None = None
    homing_offset: int | None = None
    torque: bool | None = None
    errors: str = "none"
    verdict: str = "ok"
    fixes: list[str] = field(default_factory=list)


class _Sdk:
    def __init__(self, port: str, baudrate: int = 1_000_000):
        import scservo_sdk as scs

        self.scs = scs
        self.lock = PortLock(port)
        self.lock.acquire()  # a driver running on this port: not pinged under it
        self.port = scs.PortHandler(port)
        try:
            opened = self.port.openPort()
        except Exception as err:  # pyserial: busy, permission, missing
            self.lock.release()
            raise SmolMemError(f"cannot open {port}: {err} (is another program using it? on Linux, are you in the "
                               "dialout group?)") from err
        if not opened or not self.port.setBaudRate(baudrate):
            self.close()
            raise SmolMemError(f"cannot open {port} at {baudrate} baud")
        self.ph = scs.PacketHandler(0)

    def ping(self, sid: int) -> tuple[int | None, int]:
        model, comm, error = self.ph.ping(self.port, sid)
        return (model if comm == self.scs.COMM_SUCCESS else None), error

    def read(self, sid: int, name: str) -> tuple[int | None, int]:
        f = ct.FIELDS[name]
        reader = {1: self.ph.read1ByteTxRx, 2: self.ph.read2ByteTxRx}[f.size]
        value, comm, error = reader(self.port, sid, f.address)
        if comm != self.scs.COMM_SUCCESS:
            return None, 0
        return ct.decode(f, int(value).to_bytes(f.size, "little")), error

    def close(self) -> None:
        self.port.closePort()
        self.lock.release()


def examine(port: str, ids: list[int] | None = None, motor_voltage: float = 7.4) -> list[ServoReport]:
    """One report per ID (default the SO arm's 1-6)."""
    sdk = _Sdk(port)
    health = HealthThresholds(motor_voltage=motor_voltage)
    reports = []
    try:
        for sid in ids or list(range(1, 7)):
            motor = SO_ARM_MOTORS[sid - 1] if 1 <= sid <= len(SO_ARM_MOTORS) else f"id{sid}"
            model, error = sdk.ping(sid)
            r = ServoReport(sid, motor, model is not None)
            if model is None:
                r.verdict = "no answer"
                r.fixes.append("check: " + "; ".join(NO_STATUS_CAUSES))
                reports.append(r)
                continue
            r.model = model
            major, _ = sdk.read(sid, "Firmware_Major_Version")
            minor, _ = sdk.read(sid, "Firmware_Minor_Version")
            r.firmware = f"{major}.{minor}"
            v, _ = sdk.read(sid, "Present_Voltage")
            t, _ = sdk.read(sid, "Present_Temperature")
            lo, _ = sdk.read(sid, "Min_Position_Limit")
            hi, _ = sdk.read(sid, "Max_Position_Limit")
            off, _ = sdk.read(sid, "Homing_Offset")
            torque, error = sdk.read(sid, "Torque_Enable")
            r.voltage = v / 10 if v is not None else None
            r.temperature = float(t) if t is not None else None
            r.limits = (lo, hi) if lo is not None and hi is not None else None
            r.homing_offset, r.torque = off, bool(torque)
            r.errors = pr.error_text(error)
            if model != ct.STS3215_MODEL:
                r.fixes.append(f"model number {model}, not an STS3215 ({ct.STS3215_MODEL}): SO arms need STS3215 servos")
            if r.voltage is not None and r.temperature is not None:
                verdict, why = health.judge(r.voltage, r.temperature)
                if verdict != "ok":
                    r.fixes.append(why)
            if r.limits and not (0 <= r.limits[0] < r.limits[1] <= 4095):
                r.fixes.append(f"position limits {r.limits} are not a range: recalibrate (lerobot-calibrate)")
            if r.homing_offset is not None and abs(r.homing_offset) > 2047:
                r.fixes.append(f"homing offset {r.homing_offset} is beyond +-2047: recalibrate with the arm in the "
                               "middle of its range")
            if error:
                r.fixes.append(f"status error bits: {r.errors}")
            r.verdict = "ok" if not r.fixes else "check"
            reports.append(r)
    finally:
        sdk.close()
    answered = [r for r in reports if r.answered]
    versions = {r.firmware for r in answered}
    if len(versions) > 1:
        for r in answered:
            r.fixes.append(f"firmware differs between servos ({', '.join(sorted(versions))}): LeRobot requires one "
                           "version; update them with Feetech's FD software")
            r.verdict = "check"
    return reports


def format_reports(port: str, reports: list[ServoReport]) -> str:
    lines = [f"{port}", f"  {'ID':>3} {'motor':<14} {'model':>6} {'fw':>6} {'volt':>6} {'temp':>5} {'limits':>12} "
             f"{'offset':>7} {'torque':>6}  verdict"]
    for r in reports:
        if not r.answered:
            lines.append(f"  {r.servo_id:>3} {r.motor:<14} {'-':>6} {'-':>6} {'-':>6} {'-':>5} {'-':>12} {'-':>7} "
                         f"{'-':>6}  NO ANSWER")
        else:
            lim = f"{r.limits[0]}-{r.limits[1]}" if r.limits else "?"
            lines.append(f"  {r.servo_id:>3} {r.motor:<14} {r.model:>6} {r.firmware:>6} {r.voltage:>5.1f}V "
                         f"{r.temperature:>4.0f}C {lim:>12} {r.homing_offset:>7} {'on' if r.torque else 'off':>6}  "
                         f"{r.verdict}")
        lines += [f"        -> {fix}" for fix in r.fixes]
    bad = [r for r in reports if r.verdict != "ok"]
    lines.append("  verdict: all servos ok" if not bad else f"  verdict: {len(bad)} servo(s) need attention")
    return "\n".join(lines)


def candidate_ports() -> list[str]:
    try:
        from serial.tools import list_ports

        found = [p.device for p in list_ports.comports()]
    except ImportError:
        found = []
    for pattern in PORT_PATTERNS:
        found += glob.glob(pattern)
    return sorted(set(found))


def find_arms(ports: list[str] | None = None) -> dict[str, list[int]]:
    """Port -> the IDs 1-6 that answer a ping there (ports that cannot be opened are skipped)."""
    out = {}
    for port in ports or candidate_ports():
        try:
            sdk = _Sdk(port)
        except SmolMemError:
            continue
        try:
            out[port] = [sid for sid in range(1, 7) if sdk.ping(sid)[0] is not None]
        finally:
            sdk.close()
    return out


def report_dicts(reports: list[ServoReport]) -> list[dict]:
    return [asdict(r) for r in reports]
