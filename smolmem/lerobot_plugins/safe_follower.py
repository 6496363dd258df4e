"""`--robot.type=smolmem_so101_follower` / `smolmem_so100_follower`: LeRobot's SO follower with the safety a
classroom needs, with the same features, units and calibration files (`robot_type` stays LeRobot's).

Added to LeRobot's class: every command is held inside the calibrated envelope, within a step of the
present position and a velocity limit (`smolmem.servo.safety`); a torque limit on every joint, not only the
gripper; stall protection (over-current while missing the goal: torque off on every joint, latched, an
error naming the joint); voltage, temperature, load and current read once a second with warnings and a stop
(and shown in Rerun when a viewer is open); torque off on
any exception or Ctrl-C in a command; on disconnect, back to the pose the arm had at connect, then torque
off; and a servo that does not answer is named with its ID, port and likely causes. A port that does not
exist or that another driver holds (`smolmem.servo.port_lock`), and a calibration file that is missing or was
made for other servos, are one-line errors at connect where no one can answer LeRobot's calibration prompts.
"""

from __future__ import annotations

import logging
import sys
import time
from dataclasses import dataclass

from lerobot.robots.config import RobotConfig
from lerobot.robots.so_follower import SOFollower, SOFollowerRobotConfig
from lerobot.utils.decorators import check_if_already_connected, check_if_not_connected

from smolmem.errors import SmolMemError
from smolmem.schema import POSITION_SUFFIX, motor_feature, motor_of
from smolmem.servo.control_table import CURRENT_MA_PER_UNIT, FIELDS, RESOLUTION
from smolmem.servo.port_lock import PortLock
from smolmem.servo.protocol import error_text
from smolmem.servo.safety import CommandLimiter, HealthThresholds, SafetyLimits, StallDetector, no_status_message

logger = logging.getLogger(__name__)


def load_percent(raw: int) -> float:
    """Present_Load as a signed percentage of the servo's maximum torque: sign-magnitude, bit 10 the sign,
    0.1 % a unit (a value LeRobot already decoded keeps its sign)."""
    if raw < 0:
        return raw / 10
    return (-1 if raw & 0x400 else 1) * (raw & 0x3FF) / 10


@RobotConfig.register_subclass("smolmem_so101_follower")
@RobotConfig.register_subclass("smolmem_so100_follower")
@dataclass(kw_only=True)
class SmolMemSOFollowerConfig(SOFollowerRobotConfig):
    max_step: float = 15.0  # degrees (gripper: percent) one command may lead the present position
    max_velocity: float = 240.0  # degrees per second between commands
    torque_limit: int = 700  # of 1000, every joint
    stall_current_ma: float = 1200.0
    stall_seconds: float = 0.5
    motor_voltage: float = 7.4  # the STS3215 variant: 7.4 (the SO-101 kit's, on its 5 V supply) or 12
    health_every_s: float = 1.0
    return_to_rest: bool = True  # on disconnect, back to the pose at connect before torque goes off
    # Observations and actions in the twin's frame, through this arm's `smolmem hw align` file (beside its
    # calibration): a twin-trained policy drives it, and what it records is evaluated in the twin.
    twin_alignment: bool = False


class SmolMemSOFollower(SOFollower):
    config_class = SmolMemSOFollowerConfig
    name = SOFollower.name  # the same calibration files and dataset robot_type as LeRobot's SO followers

    def __init__(self, config: SmolMemSOFollowerConfig):
        super().__init__(config)
        self.limits = SafetyLimits(max_step=config.max_step, max_velocity=config.max_velocity,
                                   torque_limit=config.torque_limit, stall_current_ma=config.stall_current_ma,
                                   stall_seconds=config.stall_seconds)
        self.stall = StallDetector(self.limits)
        self.health_thresholds = HealthThresholds(motor_voltage=config.motor_voltage)
        self.health: dict[str, dict[str, float]] = {}
        self._limiter: CommandLimiter | None = None
        self._rest: dict[str, float] | None = None
        self._goal: dict[str, float] = {}
        self._last_health = 0.0
        self._warned: set[tuple[str, str]] = set()
        self._current_ma: dict[str, float] = {}
        self.alignment = None
        self.port_lock = PortLock(config.port)
        self._connecting = False

    @check_if_already_connected  # before the lock: a second connect must not tear down the first
    def connect(self, calibrate: bool = True) -> None:
        if self.config.twin_alignment:
            from smolmem.servo.alignment import TwinAlignment, alignment_path

            self.alignment = TwinAlignment.load(alignment_path(self.calibration_fpath))
        self.port_lock.acquire()
        try:
            self._connect_bus(calibrate)
        except BaseException:
            self._close_quietly()
            self.port_lock.release()
            raise

    def _connect_bus(self, calibrate: bool) -> None:
        for attempt in (1, 2):  # one retry: a reply lost once is not a broken arm
            try:
                self._connecting = True
                super().connect(calibrate)
                break
            except (ConnectionError, RuntimeError) as err:
                why = None if attempt == 1 and self._all_answer() else self._diagnose(err)
                self._close_quietly()
                if why is not None:
                    raise SmolMemError(why) from err
                logger.info("%s: a servo missed a reply while connecting; trying once more", self)
            finally:
                self._connecting = False
        self._limiter = CommandLimiter(self.limits, self.envelope())
        for motor in self.bus.motors:
            self.bus.write("Torque_Limit", motor, int(self.limits.of("torque_limit", motor)))
        self._rest = self._read("Present_Position")
        self._goal = dict(self._rest)
        self.stall.reset()
        self.check_health(force=True)

    def calibrate(self) -> None:
        """LeRobot's interactive calibration. Reached from `connect` (no calibration file, or one the servos do
        not hold): with no terminal to answer its prompts, an error that says which and how to calibrate; in a
        terminal, LeRobot's prompts, after a warning that says what differs."""
        if self._connecting:
            problem = self.calibration_problem()
            if not sys.stdin or not sys.stdin.isatty():
                raise SmolMemError(f"{problem}. Calibrate this arm once, in a terminal: lerobot-calibrate "
                                   f"--robot.type=so101_follower --robot.port={self.config.port} --robot.id={self.id} "
                                   "(so100_follower for an SO-100; or pass the --robot.id it was calibrated under)")
            logger.warning("%s", problem)
        super().calibrate()

    def calibration_problem(self) -> str:
        """Why the calibration file cannot be used as it is: missing, or what the servos hold instead."""
        if not self.calibration:
            return f"{self} has no calibration: {self.calibration_fpath} does not exist"
        held = self.bus.read_calibration()
        differ = []
        for motor, cal in self.calibration.items():
            servo = held.get(motor)
            for what, name in (("homing_offset", "homing offset"), ("range_min", "range min"),
                               ("range_max", "range max")):
                if servo is not None and getattr(cal, what) != getattr(servo, what):
                    differ.append(f"{motor} {name} {getattr(cal, what)} in the file, {getattr(servo, what)} on "
                                  "the servo")
                    break
        shown = "; ".join(differ[:3]) + (f"; and {len(differ) - 3} more" if len(differ) > 3 else "")
        return (f"the calibration file {self.calibration_fpath} does not match the servos on {self.config.port} "
                f"({shown or 'other motors'}): it was made for another arm, or these servos were calibrated "
                "again since")

    def configure(self) -> None:
        """LeRobot's configuration, and the goals set to where the joints are: enabling torque never jumps to a
        goal left over from an earlier session."""
        with self.bus.torque_disabled():
            present = self._read("Present_Position", normalize=False)
            self.bus.sync_write("Goal_Position", present, normalize=False)
            super().configure()  # switches torque on at its end: the goals are already where the joints are

    def envelope(self) -> dict[str, tuple[float, float]]:
        """Each joint's calibrated range in the follower's units."""
        out = {}
        for motor, cal in self.calibration.items():
            if motor == "gripper":
                out[motor] = (0.0, 100.0)
            elif self.config.use_degrees:
                mid = (cal.range_min + cal.range_max) / 2
                out[motor] = ((cal.range_min - mid) * 360 / (RESOLUTION - 1), (cal.range_max - mid) * 360 / (RESOLUTION - 1))
            else:
                out[motor] = (-100.0, 100.0)
        return out

    def _diagnose(self, err: Exception) -> str:
        """Which servo failed (at connect or mid-run), and why: no status packet at all, or status error bits."""
        ph, port = self.bus.packet_handler, self.bus.port_handler
        try:
            for motor, m in self.bus.motors.items():
                _, comm, error = ph.ping(port, m.id)
                if comm != 0:
                    _, comm, error = ph.ping(port, m.id)  # one retry: a single lost packet is not a dead servo
                if comm != 0:
                    return no_status_message(motor, m.id, self.config.port)
                if error:
                    volts, _, _ = ph.read1ByteTxRx(port, m.id, FIELDS["Present_Voltage"].address)
                    temp, _, _ = ph.read1ByteTxRx(port, m.id, FIELDS["Present_Temperature"].address)
                    _, why = self.health_thresholds.judge(volts / 10, float(temp))
                    return (f"servo '{motor}' (ID {m.id}) on {self.config.port} reports {error_text(error)}"
                            + (f": {why}" if why else ""))
        except Exception:  # the port itself cannot be used: LeRobot's message says so
            logger.debug("diagnosis failed", exc_info=True)
        return f"{self} on {self.config.port}: {err}"

    def _all_answer(self) -> bool:
        """Every servo answers a ping now, without error bits."""
        try:
            return all(self.bus.packet_handler.ping(self.bus.port_handler, m.id)[1:] == (0, 0)
                       for m in self.bus.motors.values())
        except Exception:
            return False

    def _close_quietly(self) -> None:
        try:
            if self.bus.is_connected:
                self.bus.disconnect(disable_torque=True)
        except Exception:
            logger.debug("switching torque off after a failed connect failed too", exc_info=True)
        if self.bus.port_handler.is_open:
            self.bus.port_handler.closePort()

    def torque_off(self) -> None:
        """Best effort, whatever state the bus is in: servo by servo, so one that no longer answers does not
        keep the others holding."""
        failed = []
        for motor in self.bus.motors:
            try:
                self.bus.disable_torque(motor, num_retry=2)
            except Exception:
                failed.append(motor)
        if failed:
            logger.error("could not switch torque off on %s (%s): switch the arm's power off", ", ".join(failed),
                         self.config.port)

    def check_health(self, force: bool = False) -> None:
        now = time.monotonic()
        if not force and now - self._last_health < self.config.health_every_s:
            return
        self._last_health = now
        volts = self._read("Present_Voltage", normalize=False)
        temps = self._read("Present_Temperature", normalize=False)
        loads = self._read("Present_Load", normalize=False)
        for motor in self.bus.motors:
            v, t = volts[motor] / 10.0, float(temps[motor])
            verdict, why = self.health_thresholds.judge(v, t)
            if verdict == "stop":  # read that servo once more: one garbled reply must not stop a class
                v = self.bus.read("Present_Voltage", motor, normalize=False) / 10.0
                t = float(self.bus.read("Present_Temperature", motor, normalize=False))
                verdict, why = self.health_thresholds.judge(v, t)
            self.health[motor] = {"voltage": v, "temperature": t, "load_pc": load_percent(loads[motor]),
                                  "current_ma": self._current_ma.get(motor, 0.0)}
            if verdict == "stop":
                self.torque_off()
                raise SmolMemError(f"'{motor}' (ID {self.bus.motors[motor].id}): {why}; torque is off on every joint")
            if verdict == "warn" and (motor, why.split()[0]) not in self._warned:
                self._warned.add((motor, why.split()[0]))
                logger.warning("'%s': %s", motor, why)
        self._show_health()

    def _show_health(self) -> None:
        """The health readings in the Rerun viewer, where one is open (`--display_data=true` of
        lerobot-teleoperate and lerobot-record), under `health/<motor>/<reading>`."""
        rr = sys.modules.get("rerun")
        if rr is None or rr.get_data_recording() is None:
            return
        for motor, readings in self.health.items():
            for name, value in readings.items():
                rr.log(f"health/{motor}/{name}", rr.Scalars(float(value)))

    @check_if_not_connected
    def get_observation(self) -> dict:
        try:
            obs = super().get_observation()
        except ConnectionError as err:
            raise self._lost(err) from err
        if self.alignment is None:
            return obs
        motors = {k: v for k, v in obs.items() if k.endswith(POSITION_SUFFIX)}
        return {**obs, **self.alignment.to_twin(motors)}

    @check_if_not_connected
    def send_action(self, action: dict) -> dict:
        if self.alignment is not None:
            sent = self._send_action(self.alignment.to_real({k: v for k, v in action.items() if k.endswith(POSITION_SUFFIX)}))
            return self.alignment.to_twin(sent)
        return self._send_action(action)

    def _send_action(self, action: dict) -> dict:
        if self.stall.latched:
            raise SmolMemError(f"'{self.stall.latched}' stalled earlier and torque is off: free the joint, then "
                               "reconnect the robot")
        try:
            now = time.monotonic()
            goal = {motor_of(k): float(v) for k, v in action.items() if k.endswith(POSITION_SUFFIX)}
            present = self._read("Present_Position")
            current = self._read("Present_Current", normalize=False)
            self._current_ma = {m: c * CURRENT_MA_PER_UNIT for m, c in current.items()}
            error = {m: self._goal.get(m, present[m]) - present[m] for m in present}
            stalled = self.stall.update(current, error, now, present)
            if stalled:
                self.torque_off()
                raise SmolMemError(f"'{stalled}' (ID {self.bus.motors[stalled].id}) stalled: over "
                                   f"{self.limits.of('stall_current_ma', stalled):.0f} mA while {error[stalled]:.1f} "
                                   f"from its goal and not moving for {self.limits.stall_seconds} s (blocked, gripping "
                                   "too hard or a stripped gear); torque is off on every joint")
            self.check_health()
            goal, notes = self._limiter.limit(goal, present, now)
            if notes:
                logger.debug("limited: %s", ", ".join(notes))
            self.bus.sync_write("Goal_Position", goal)
            self._goal.update(goal)
            return {motor_feature(m): v for m, v in goal.items()}
        except SmolMemError:
            raise
        except ConnectionError as err:
            raise self._lost(err) from err
        except BaseException:
            self.torque_off()
            raise

    def _lost(self, err: Exception) -> SmolMemError:
        """A read or write that failed mid-run: torque off on every servo that still listens, and which one
        stopped answering (LeRobot's own message names none)."""
        self.torque_off()
        return SmolMemError(f"mid-run, {self._diagnose(err)}; torque is off on every servo that still answers")

    def disconnect(self) -> None:
        try:
            if self.config.return_to_rest and self._rest and not self.stall.latched and self.bus.is_connected:
                self._return_to_rest()
        finally:
            try:
                super().disconnect()
            finally:
                self.port_lock.release()

    def _read(self, register: str, normalize: bool = True) -> dict:
        """One register of every servo, asked again on a lost reply (LeRobot's `num_read_retries`): a packet lost
        now and then is a cable's noise, not a broken arm."""
        return self.bus.sync_read(register, normalize=normalize, num_retry=self.config.num_read_retries)

    def _return_to_rest(self, timeout_s: float = 4.0) -> None:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            present = self._read("Present_Position")
            if all(abs(present[m] - self._rest[m]) < 2.0 for m in self._rest):
                return
            goal, _ = self._limiter.limit(dict(self._rest), present, time.monotonic())
            self.bus.sync_write("Goal_Position", goal)
            time.sleep(1 / 30)
        logger.warning("%s did not reach its rest pose in %.0f s; torque goes off where it is", self, timeout_s)
