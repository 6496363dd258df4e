"""`--teleop.type=smolmem_expert`: a teleoperator that drives a connected twin with its scripted expert.

With it `lerobot-record --robot.type=so101_twin --teleop.type=smolmem_expert ...` records expert
demonstrations through LeRobot's own recorder. The twin starts a new scene when a task ends, so set
`--dataset.reset_time_s=0` and `--dataset.episode_time_s` to the task's length (PickPlace ~7 s,
CueRecall ~5 s, Conveyor ~7 s); `smolmem sim record` aligns episodes exactly.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

from lerobot.teleoperators.config import TeleoperatorConfig
from lerobot.teleoperators.teleoperator import Teleoperator

from smolmem.errors import SmolMemError
from smolmem.schema import MOTOR_NAMES, motor_feature
from smolmem.sim.experts import WaypointExpert, make_expert


@TeleoperatorConfig.register_subclass("smolmem_expert")
@dataclass(kw_only=True)
class SmolMemExpertConfig(TeleoperatorConfig):
    # Id of the twin robot to drive (its --robot.id); None drives the only connected twin.
    twin_id: str | None = None


class SmolMemExpert(Teleoperator):
    """Returns the scripted expert's next joint targets for the twin's current scene."""

    config_class = SmolMemExpertConfig
    name = "smolmem_expert"

    def __init__(self, config: SmolMemExpertConfig):
        super().__init__(config)
        self.config = config
        self._connected = False
        self._twin = None
        self._expert: WaypointExpert | None = None
        self._episode = -1

    @cached_property
    def action_features(self) -> dict:
        return {motor_feature(m): float for m in MOTOR_NAMES}

    @cached_property
    def feedback_features(self) -> dict:
        return {}

    @property
    def is_connected(self) -> bool:
        return self._connected

    @property
    def is_calibrated(self) -> bool:
        return True

    def connect(self, calibrate: bool = True) -> None:
        self._connected = True  # the twin is looked up at the first action: LeRobot connects teleops first

    def calibrate(self) -> None:
        pass

    def configure(self) -> None:
        pass

    def get_action(self) -> dict:
        if not self._connected:
            raise SmolMemError("smolmem_expert is not connected: call connect() first")
        twin = self._find_twin()
        if self._expert is None or twin.episode_index != self._episode:
            self._expert = make_expert(twin.env)
            self._episode = twin.episode_index
        action = self._expert.act()
        return {motor_feature(m): float(v) for m, v in zip(MOTOR_NAMES, action, strict=True)}

    def send_feedback(self, feedback: dict) -> None:
        pass

    def disconnect(self) -> None:
        self._connected = False
        self._expert = None

    def _find_twin(self):
        from smolmem.lerobot_plugins.twin_robot import CONNECTED_TWINS

        if self.config.twin_id is not None:
            twin = CONNECTED_TWINS.get(self.config.twin_id)
        elif len(CONNECTED_TWINS) == 1:
            twin = next(iter(CONNECTED_TWINS.values()))
        else:
            twin = None
        if twin is None or twin.env is None:
            known = ", ".join(CONNECTED_TWINS) or "none"
            raise SmolMemError(
                "smolmem_expert drives a twin robot in the same process: use --robot.type=so101_twin (or "
                f"so100_twin){' and --teleop.twin_id=<robot id>' if len(CONNECTED_TWINS) > 1 else ''}; "
                f"connected twins: {known}"
            )
        return twin
