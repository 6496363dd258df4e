"""`--robot.type=so101_twin` / `so100_twin`: the twin as a LeRobot robot, feature-compatible with so10x_follower.

Observations are `<motor>.pos` (degrees, gripper 0-100) plus one HxWx3 image per camera; actions are
`<motor>.pos` targets, as for the real follower, so `lerobot-teleoperate`, `lerobot-record` and
`lerobot-rollout` run against the twin unchanged. Each `send_action` advances physics by one frame
(1/30 s). When the task ends (success, failure or time limit) the twin starts the next seeded scene.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np
from lerobot.robots.config import RobotConfig
from lerobot.robots.robot import Robot

from smolmem.errors import SmolMemError
from smolmem.schema import MOTOR_NAMES, motor_feature
from smolmem.sim.env import TwinEnv

logger = logging.getLogger(__name__)

# Connected twins by robot id, so the expert teleoperator can find the scene it should drive.
CONNECTED_TWINS: dict[str, SOTwin] = {}


@dataclass(kw_only=True)
class SOTwinConfig(RobotConfig):
    task: str = "PickPlace"
    image_size: int = 128
    # Named `camera_names`, not `cameras`: RobotConfig treats `cameras` as real camera configs.
    camera_names: list[str] = field(default_factory=lambda: ["top", "wrist"])
    domain_randomization: bool = True
    seed: int = 0
    # Same meaning as on so101_follower: cap on how far one action may move a joint (degrees).
    max_relative_target: float | None = None


@RobotConfig.register_subclass("so101_twin")
@dataclass(kw_only=True)
class SO101TwinConfig(SOTwinConfig):
    pass


@RobotConfig.register_subclass("so100_twin")
@dataclass(kw_only=True)
class SO100TwinConfig(SOTwinConfig):
    pass


class TwinCamera:
    """A twin camera as LeRobot's recorder sees a robot camera: `read()` gives the latest rendered frame."""

    def __init__(self, twin: SOTwin, name: str):
        self.twin = twin
        self.name = name

    @property
    def is_connected(self) -> bool:
        return self.twin.is_connected

    def read(self) -> np.ndarray:
        self.twin._require_connected()
        return self.twin._obs["pixels"][self.name]

    async_read = read


class SOTwin(Robot):
    """A MuJoCo SO-arm twin behind LeRobot's Robot interface."""

    arm_name = ""

    def __init__(self, config: SOTwinConfig):
        super().__init__(config)
        self.config = config
        self.env: TwinEnv | None = None
        self.episode_index = 0
        self._obs: dict | None = None
        self.outcomes: list[dict] = []  # one per finished episode: seed, success, steps
        self.cameras = {name: TwinCamera(self, name) for name in config.camera_names}

    @property
    def _motors_ft(self) -> dict[str, type]:
        return {motor_feature(m): float for m in MOTOR_NAMES}

    @cached_property
    def observation_features(self) -> dict:
        size = self.config.image_size
        return {**self._motors_ft, **dict.fromkeys(self.config.camera_names, (size, size, 3))}

    @cached_property
    def action_features(self) -> dict:
        return self._motors_ft

    @property
    def is_connected(self) -> bool:
        return self.env is not None

    @property
    def is_calibrated(self) -> bool:
        return True  # the twin's joints are calibrated by construction (zero at mid-range)

    def connect(self, calibrate: bool = True) -> None:
        if self.env is not None:
            raise SmolMemError(f"{self} is already connected")
        self.env = TwinEnv(task=self.config.task, robot=self.arm_name, image_size=self.config.image_size,
                           cameras=tuple(self.config.camera_names), domain_randomization=self.config.domain_randomization)
        self._new_episode()
        CONNECTED_TWINS[self.id or self.name] = self
        logger.info("%s connected (task %s)", self, self.config.task)

    def calibrate(self) -> None:
        pass

    def configure(self) -> None:
        pass

    @property
    def task_instruction(self) -> str:
        return self.env.instruction if self.env else ""

    def get_observation(self) -> dict:
        self._require_connected()
        obs = {motor_feature(m): float(v) for m, v in zip(MOTOR_NAMES, self._obs["agent_pos"], strict=True)}
        obs.update(self._obs["pixels"])
        return obs

    def send_action(self, action: dict) -> dict:
        self._require_connected()
        missing = [motor_feature(m) for m in MOTOR_NAMES if motor_feature(m) not in action]
        if missing:
            raise SmolMemError(f"action is missing {missing}; the twin takes {list(self.action_features)}")
        goal = np.array([float(action[motor_feature(m)]) for m in MOTOR_NAMES], dtype=np.float32)
        if self.config.max_relative_target is not None:
            present = self._obs["agent_pos"]
            cap = self.config.max_relative_target
            goal = np.clip(goal, present - cap, present + cap)
        goal = np.clip(goal, self.env.action_space.low, self.env.action_space.high)
        self._obs, _, terminated, truncated, info = self.env.step(goal)
        if terminated or truncated:
            logger.info("twin episode %d ended (success=%s)", self.episode_index, info["is_success"])
            self.outcomes.append({"seed": self.config.seed + self.episode_index, "success": bool(info["is_success"]),
                                  "steps": int(self.env.step_count)})
            self.episode_index += 1
            self._new_episode()
        return {motor_feature(m): float(v) for m, v in zip(MOTOR_NAMES, goal, strict=True)}

    def disconnect(self) -> None:
        if self.env is not None:
            self.env.close()
            self.env = None
        CONNECTED_TWINS.pop(self.id or self.name, None)

    def _new_episode(self) -> None:
        self._obs, _ = self.env.reset(seed=self.config.seed + self.episode_index)

    def _require_connected(self) -> None:
        if self.env is None:
            raise SmolMemError(f"{self} is not connected: call connect() first")


class SO101Twin(SOTwin):
    config_class = SO101TwinConfig
    name = "so101_twin"
    arm_name = "so101"


class SO100Twin(SOTwin):
    config_class = SO100TwinConfig
    name = "so100_twin"
    arm_name = "so100"
