"""The two arms (SO-101, SO-100): joint tables and the conversion between MuJoCo radians and LeRobot units.

LeRobot's `so100_follower` / `so101_follower` report body joints in degrees with zero at the middle
of each joint's calibrated range (`use_degrees=True`), and the gripper as 0-100 over its range. The
twins' MJCF puts joint zero at mid-range, so a body joint converts by a plain rad/deg change; the
gripper is a linear map of the jaw's range onto 0-100.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from smolmem.errors import SmolMemError
from smolmem.paths import data_dir
from smolmem.schema import GRIPPER, MOTOR_NAMES


@dataclass(frozen=True)
class ArmSpec:
    """One arm model: its MJCF file, the LeRobot robot type it twins and its joint ranges (radians)."""

    name: str
    mjcf: str
    lerobot_type: str
    joint_range: dict[str, tuple[float, float]]
    rest_pose_deg: tuple[float, ...]

    @property
    def mjcf_path(self) -> Path:
        return data_dir("sim") / self.mjcf

    @property
    def gripper_range(self) -> tuple[float, float]:
        return self.joint_range[GRIPPER]

    def to_lerobot(self, q: np.ndarray) -> np.ndarray:
        """MuJoCo joint angles (rad, MOTOR_NAMES order) -> LeRobot units (deg, gripper 0-100)."""
        q = np.asarray(q, dtype=np.float64)
        out = np.rad2deg(q)
        lo, hi = self.gripper_range
        out[..., 5] = (q[..., 5] - lo) / (hi - lo) * 100.0
        return out.astype(np.float32)

    def from_lerobot(self, values: np.ndarray) -> np.ndarray:
        """LeRobot units (deg, gripper 0-100) -> MuJoCo joint angles (rad)."""
        values = np.asarray(values, dtype=np.float64)
        q = np.deg2rad(values)
        lo, hi = self.gripper_range
        q[..., 5] = lo + values[..., 5] / 100.0 * (hi - lo)
        return q

    def action_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Lower and upper bounds of a joint-target action in LeRobot units."""
        lo = np.array([self.joint_range[n][0] for n in MOTOR_NAMES])
        hi = np.array([self.joint_range[n][1] for n in MOTOR_NAMES])
        return self.to_lerobot(lo), self.to_lerobot(hi)


_SO101 = ArmSpec(
    name="so101",
    mjcf="so101.xml",
    lerobot_type="so101_follower",
    joint_range={
        "shoulder_pan": (-1.91986, 1.91986),
        "shoulder_lift": (-1.74533, 1.74533),
        "elbow_flex": (-1.69, 1.69),
        "wrist_flex": (-1.65806, 1.65806),
        "wrist_roll": (-2.74385, 2.84121),
        "gripper": (-0.174533, 1.74533),
    },
    rest_pose_deg=(0.0, -60.0, 55.0, 75.0, 0.0, 10.0),
)
_SO100 = ArmSpec(
    name="so100",
    mjcf="so100.xml",
    lerobot_type="so100_follower",
    joint_range={
        "shoulder_pan": (-1.91986, 1.91986),
        "shoulder_lift": (-1.7472, 1.7472),
        "elbow_flex": (-1.6579, 1.6579),
        "wrist_flex": (-1.65806, 1.65806),
        "wrist_roll": (-2.79253, 2.79253),
        "gripper": (-0.174533, 1.74533),
    },
    rest_pose_deg=(0.0, -60.0, 55.0, 75.0, 0.0, 10.0),
)
ARMS: dict[str, ArmSpec] = {"so101": _SO101, "so100": _SO100}


def get_arm(name: str) -> ArmSpec:
    """Look up an arm by name ('so101' or 'so100'), with a clear error for anything else."""
    key = name.lower().replace("-", "").replace("_follower", "").replace("_twin", "")
    if key not in ARMS:
        raise SmolMemError(f"unknown robot '{name}': choose one of {', '.join(ARMS)} (e.g. --robot so101)")
    return ARMS[key]
