"""The emulated servos' goals drive the MuJoCo twin's actuators and their present position, speed, load and
current come from its joints: the real-robot code path (LeRobot's SO follower over a serial port) moves a
simulated arm.

Steps are converted as LeRobot converts them: a body joint's degrees are `(steps - mid) * 360 / 4095`
with `mid` the middle of its calibrated range, the gripper's 0..100 is its calibrated range; the twin's
joint zero is mid-range. The physics advances when the bus is read or written, by the wall time since the
last advance (at most 0.05 s at once, so no reply waits on a long catch-up), and an idle emulator costs
no CPU.
"""

from __future__ import annotations

import threading
import time

import numpy as np

from smolmem.servo import control_table as ct
from smolmem.servo.emulator import SO_ARM_MOTORS, Coupling

MAX_ADVANCE_S = 0.05  # physics run while a reply waits: bounded, so a reply is never late


def twin_calibration(robot: str = "so101") -> dict[str, dict]:
    """A LeRobot calibration file for the twin's joints: ranges centred on 2048 spanning the twin's joint range."""
    from smolmem.sim.arms import get_arm

    arm = get_arm(robot)
    cal = {}
    for i, motor in enumerate(SO_ARM_MOTORS, start=1):
        lo, hi = arm.joint_range[motor]
        half = int(round(np.rad2deg(max(abs(lo), abs(hi))) * (ct.RESOLUTION - 1) / 360))
        if motor == "gripper":
            half = int(round(np.rad2deg(hi - lo) * (ct.RESOLUTION - 1) / 360 / 2))
        cal[motor] = {"id": i, "drive_mode": 0, "homing_offset": 0, "range_min": 2048 - half, "range_max": 2048 + half}
    return cal


class TwinCoupling(Coupling):
    """Couples an emulated SO bus to a twin (task scene without rendering)."""

    def __init__(self, robot: str = "so101", task: str = "PickPlace", calibration: dict[str, dict] | None = None,
                 seed: int = 0):
        import mujoco

        from smolmem.sim.env import TwinEnv

        self.mujoco = mujoco
        self.env = TwinEnv(task, robot=robot, image_size=64, cameras=("top",), domain_randomization=False)
        self.env.reset(seed=seed)
        self.arm = self.env.arm
        self.calibration = calibration or twin_calibration(robot)
        self.model, self.data = self.env.model, self.env.data
        self.qpos = self.env.handles.arm_qpos
        self.qvel = self.env.handles.arm_dof
        self._goal_deg = self.arm.to_lerobot(self.data.qpos[self.qpos]).astype(np.float64)
        self.data.ctrl[:] = self.data.qpos[self.qpos]
        self._t = time.monotonic()
        self._lock = threading.Lock()

    def _mid(self, j: int) -> float:
        c = self.calibration[SO_ARM_MOTORS[j]]
        return (c["range_min"] + c["range_max"]) / 2

    def steps_to_lerobot(self, j: int, steps: float) -> float:
        c = self.calibration[SO_ARM_MOTORS[j]]
        if SO_ARM_MOTORS[j] == "gripper":
            return (steps - c["range_min"]) / (c["range_max"] - c["range_min"]) * 100.0
        return (steps - self._mid(j)) * 360.0 / (ct.RESOLUTION - 1)

    def lerobot_to_steps(self, j: int, value: float) -> float:
        c = self.calibration[SO_ARM_MOTORS[j]]
        if SO_ARM_MOTORS[j] == "gripper":
            return c["range_min"] + value / 100.0 * (c["range_max"] - c["range_min"])
        return value * (ct.RESOLUTION - 1) / 360.0 + self._mid(j)

    def advance(self) -> None:
        with self._lock:
            now = time.monotonic()
            dt = min(MAX_ADVANCE_S, now - self._t)
            self._t = now
            n = int(dt / self.model.opt.timestep)
            if n > 0:
                self.data.ctrl[:] = self.arm.from_lerobot(self._goal_deg)
                self.mujoco.mj_step(self.model, self.data, nstep=n)

    def joints(self) -> list[float]:
        """The twin's joint positions in LeRobot units (degrees, gripper 0-100), brought up to now."""
        self.advance()
        return [float(v) for v in self.arm.to_lerobot(self.data.qpos[self.qpos])]

    def goal(self, servo_id: int, steps: int) -> None:
        self.advance()
        j = servo_id - 1
        if 0 <= j < len(SO_ARM_MOTORS):
            lo, hi = self.env.action_space.low[j], self.env.action_space.high[j]
            self._goal_deg[j] = float(np.clip(self.steps_to_lerobot(j, steps), lo, hi))

    def present(self, servo_id: int) -> tuple[int, int, int, int] | None:
        j = servo_id - 1
        if not 0 <= j < len(SO_ARM_MOTORS):
            return None
        self.advance()
        value = float(self.arm.to_lerobot(self.data.qpos[self.qpos])[j])
        steps = self.lerobot_to_steps(j, value)
        vel = float(np.rad2deg(self.data.qvel[self.qvel][j]) * (ct.RESOLUTION - 1) / 360.0)
        force = float(self.data.actuator_force[j]) if j < self.model.nu else 0.0
        fmax = float(np.max(np.abs(self.model.actuator_forcerange[j]))) if j < self.model.nu else 0.0
        load = int(np.clip(force / fmax * 1000, -1000, 1000)) if fmax > 0 else 0
        current = int(abs(load) * 0.8)  # 6.5 mA per unit: ~5 A at full load
        return int(round(steps)), int(round(vel)), load, current
