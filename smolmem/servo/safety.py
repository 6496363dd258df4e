"""What keeps an SO arm from hurting itself or anyone near it, independent of any bus: the limits a command
is held to, stall detection, health thresholds, and the diagnosis of a servo that stops answering.

`CommandLimiter` holds each goal inside the joint's calibrated envelope, within a maximum step from the
present position and a maximum velocity since the last command. `StallDetector` latches when a joint
draws more than its current threshold while missing its goal for longer than a time limit (a stiff
gripper on an object, a blocked horn, stripped gears). `HealthThresholds` turn voltage and temperature
readings into warnings and stops.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from smolmem.errors import SmolMemError
from smolmem.servo.control_table import CURRENT_MA_PER_UNIT

NO_STATUS_CAUSES = ("the power supply is off or the wrong voltage (7.4 V motors on 12 V, or the reverse)",
                    "a loose or broken cable between this servo and the previous one",
                    "two servos with the same ID (run the ID setup one motor at a time)",
                    "a baud rate other than 1 Mbaud on this servo")


@dataclass
class SafetyLimits:
    """Per-joint limits in the follower's units (degrees; gripper 0..100). A dict value sets one joint."""

    max_step: float | dict[str, float] = 15.0  # the farthest one command may lead the present position
    max_velocity: float | dict[str, float] = 240.0  # per second, between successive commands
    envelope_margin: float = 1.0  # inside the calibrated range
    torque_limit: int | dict[str, int] = 700  # Torque_Limit (0..1000) written to every joint at connect
    stall_current_ma: float | dict[str, float] = 1200.0
    stall_error: float = 5.0  # a joint this far from its goal ...
    stall_seconds: float = 0.5  # ... for this long while over the current threshold ...
    stall_motion: float = 1.0  # ... and moving less than this meanwhile is stalled (a moving joint is not)

    def of(self, name: str, joint: str):
        value = getattr(self, name)
        return value.get(joint, next(iter(value.values()))) if isinstance(value, dict) else value


class CommandLimiter:
    """Holds goals inside an envelope, a step from the present position and a velocity from the last goal."""

    def __init__(self, limits: SafetyLimits, envelope: dict[str, tuple[float, float]]):
        self.limits = limits
        self.envelope = envelope
        self._last: dict[str, tuple[float, float]] = {}  # joint -> (goal, time)

    def limit(self, goal: dict[str, float], present: dict[str, float], now: float) -> tuple[dict[str, float], list[str]]:
        """The goals that may be sent, and a note per goal that was changed."""
        out, notes = {}, []
        for joint, g in goal.items():
            want = g
            lo, hi = self.envelope.get(joint, (-float("inf"), float("inf")))
            m = self.limits.envelope_margin
            g = min(max(g, lo + m), hi - m)
            if joint in present:
                step = self.limits.of("max_step", joint)
                g = min(max(g, present[joint] - step), present[joint] + step)
            if joint in self._last:
                prev, t = self._last[joint]
                dv = self.limits.of("max_velocity", joint) * max(now - t, 1e-3)
                g = min(max(g, prev - dv), prev + dv)
            if abs(g - want) > 1e-6:
                notes.append(f"{joint} {want:.1f} -> {g:.1f}")
            self._last[joint] = (g, now)
            out[joint] = g
        return out, notes


@dataclass
class StallDetector:
    limits: SafetyLimits
    since: dict[str, tuple[float, float]] = field(default_factory=dict)  # joint -> (time, position) it began
    latched: str | None = None

    def update(self, current_units: dict[str, int], error: dict[str, float], now: float,
               position: dict[str, float] | None = None) -> str | None:
        """The joint that has stalled (latched until `reset()`), or None."""
        if self.latched:
            return self.latched
        for joint, units in current_units.items():
            ma = abs(units) * CURRENT_MA_PER_UNIT
            pos = (position or {}).get(joint, 0.0)
            if ma > self.limits.of("stall_current_ma", joint) and abs(error.get(joint, 0.0)) > self.limits.stall_error:
                t0, p0 = self.since.setdefault(joint, (now, pos))
                if abs(pos - p0) > self.limits.stall_motion:  # still moving toward its goal: start again
                    self.since[joint] = (now, pos)
                elif now - t0 >= self.limits.stall_seconds:
                    self.latched = joint
                    return joint
            else:
                self.since.pop(joint, None)
        return None

    def reset(self) -> None:
        self.since.clear()
        self.latched = None


# The supply each STS3215 variant runs on in SO-ARM kits: 7.4 V motors on the kit's 5 V supply (up to a 2S
# battery's 8.4 V), 12 V motors on a 12 V supply.
SUPPLY_WINDOW = {7.4: (4.8, 8.4), 12.0: (10.5, 12.9)}


@dataclass
class HealthThresholds:
    motor_voltage: float = 7.4  # the motors' variant: 7.4 (the SO-101 kit's) or 12
    temperature_warn_c: float = 55.0
    temperature_stop_c: float = 65.0

    def __post_init__(self) -> None:
        if self.motor_voltage not in SUPPLY_WINDOW:
            raise SmolMemError(f"motor voltage {self.motor_voltage} V: STS3215 servos come as 7.4 V or 12 V")

    def judge(self, voltage: float, temperature: float) -> tuple[str, str]:
        """('ok' | 'warn' | 'stop', why)."""
        lo, hi = SUPPLY_WINDOW[self.motor_voltage]
        variant = f"{self.motor_voltage:g} V servo"
        if temperature >= self.temperature_stop_c:
            return "stop", (f"{temperature:.0f} C (stops at {self.temperature_stop_c:.0f} C): let it cool, check for a "
                            "stiff joint")
        if voltage > hi + 0.5:
            return "stop", (f"{voltage:.1f} V on a {variant} (at most {hi:g} V): a supply for the other motor variant? "
                            "7.4 V motors take the kit's 5 V supply, 12 V motors a 12 V one; set the variant with "
                            "motor_voltage if these are 12 V motors")
        if voltage < 4.0:
            return "stop", f"{voltage:.1f} V on a {variant}: the supply is off, overloaded or badly connected"
        if temperature >= self.temperature_warn_c:
            return "warn", f"{temperature:.0f} C (warns at {self.temperature_warn_c:.0f} C)"
        if not lo <= voltage <= hi:
            return "warn", f"{voltage:.1f} V on a {variant} (expected {lo:g}-{hi:g} V)"
        return "ok", ""


def no_status_message(motor: str, servo_id: int, port: str) -> str:
    return (f"servo '{motor}' (ID {servo_id}) on {port} does not answer. Likely causes: " + "; ".join(NO_STATUS_CAUSES)
            + f". `smolmem hw doctor --port {port}` lists which IDs answer.")
