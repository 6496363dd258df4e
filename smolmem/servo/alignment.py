"""One real arm's alignment with the twin: per-joint offsets and the gripper's scale (`smolmem hw align`).

LeRobot's zero is the middle of each arm's own calibration sweep, so a real arm held in the twin's zero pose
(LeRobot's calibration pose: upper arm up, forearm and gripper pointing forward, wrist level) reads a few
degrees off zero, and its gripper's 0..100 spans another angle than the twin's. The alignment stores what
it reads there (`twin = real + offset` for body joints; the gripper mapped from its closed and open
readings onto the twin's 0..100), beside LeRobot's calibration file, and converts either way: a twin policy
driving the real arm, a real dataset evaluated in the twin.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from smolmem.errors import SmolMemError
from smolmem.paths import write_atomic
from smolmem.schema import motor_of

SUFFIX = ".twin_alignment.json"


@dataclass
class TwinAlignment:
    offsets: dict[str, float]  # body joint -> degrees added to a real reading to get the twin's
    gripper_closed: float = 0.0  # the real gripper's reading, fully closed
    gripper_open: float = 100.0  # ... fully open

    @classmethod
    def from_readings(cls, zero_pose: dict[str, float], gripper_closed: float, gripper_open: float) -> TwinAlignment:
        if abs(gripper_open - gripper_closed) < 5:
            raise SmolMemError(f"the gripper read {gripper_closed:.1f} closed and {gripper_open:.1f} open: move it "
                               "fully closed, then fully open, when asked")
        return cls({motor_of(j): -float(v) for j, v in zero_pose.items() if "gripper" not in j},
                   float(gripper_closed), float(gripper_open))

    def to_twin(self, values: dict[str, float]) -> dict[str, float]:
        """Real readings (keys `<motor>` or `<motor>.pos`) in the twin's frame."""
        out = {}
        for key, v in values.items():
            motor = motor_of(key)
            if motor == "gripper":
                out[key] = (v - self.gripper_closed) / (self.gripper_open - self.gripper_closed) * 100.0
            else:
                out[key] = v + self.offsets.get(motor, 0.0)
        return out

    def to_real(self, values: dict[str, float]) -> dict[str, float]:
        out = {}
        for key, v in values.items():
            motor = motor_of(key)
            if motor == "gripper":
                out[key] = self.gripper_closed + v / 100.0 * (self.gripper_open - self.gripper_closed)
            else:
                out[key] = v - self.offsets.get(motor, 0.0)
        return out

    def to_twin_array(self, values: np.ndarray, names: list[str]) -> np.ndarray:
        """Frames x motors (a dataset's state or action columns) in the twin's frame."""
        out = values.astype(np.float64).copy()
        for j, name in enumerate(names):
            if "gripper" in name:
                out[:, j] = (out[:, j] - self.gripper_closed) / (self.gripper_open - self.gripper_closed) * 100.0
            else:
                out[:, j] += self.offsets.get(motor_of(name), 0.0)
        return out

    def save(self, path: Path) -> Path:
        return write_atomic(path, json.dumps(asdict(self), indent=2))

    @classmethod
    def load(cls, path: Path) -> TwinAlignment:
        path = Path(path)
        if not path.is_file():
            raise SmolMemError(f"no twin alignment at {path}: run `smolmem hw align` with this arm first")
        try:
            return cls(**json.loads(path.read_text()))
        except (json.JSONDecodeError, TypeError) as err:
            raise SmolMemError(f"{path} is not a twin alignment file ({err}): run `smolmem hw align` again") from err


def alignment_path(calibration_fpath: Path) -> Path:
    """Where an arm's alignment lives: beside its LeRobot calibration file."""
    p = Path(calibration_fpath)
    return p.with_name(p.stem + SUFFIX)
