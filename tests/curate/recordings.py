"""Hand-built LeRobot v3 datasets as a real SO-101 would record them: encoder-quantised joints in either unit
convention, odd camera names, placeholder tasks and planted faults."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

MOTORS = ["shoulder_pan", "shoulder_lift", "elbow_flex", "wrist_flex", "wrist_roll", "gripper"]
# A plausible SO-101 calibration (encoder steps), as LeRobot writes it.
CALIBRATION = {
    "shoulder_pan": {"id": 1, "drive_mode": 0, "homing_offset": -1470, "range_min": 758, "range_max": 3292},
    "shoulder_lift": {"id": 2, "drive_mode": 0, "homing_offset": 157, "range_min": 812, "range_max": 3210},
    "elbow_flex": {"id": 3, "drive_mode": 0, "homing_offset": -1101, "range_min": 870, "range_max": 3091},
    "wrist_flex": {"id": 4, "drive_mode": 0, "homing_offset": 1096, "range_min": 801, "range_max": 3200},
    "wrist_roll": {"id": 5, "drive_mode": 0, "homing_offset": 1460, "range_min": 160, "range_max": 3930},
    "gripper": {"id": 6, "drive_mode": 0, "homing_offset": 1407, "range_min": 2016, "range_max": 3400},
}


def read_as(raw: np.ndarray, units: str) -> np.ndarray:
    """What LeRobot's motor bus reports for raw encoder positions (frames x 6) in a unit convention."""
    out = np.zeros(raw.shape, dtype=np.float32)
    for j, m in enumerate(MOTORS):
        c = CALIBRATION[m]
        lo, hi = c["range_min"], c["range_max"]
        r = np.clip(raw[:, j], lo, hi)
        if m == "gripper":
            out[:, j] = (r - lo) / (hi - lo) * 100
        elif units == "degrees":
            out[:, j] = (raw[:, j] - (lo + hi) / 2) * 360 / 4095
        else:
            out[:, j] = (r - lo) / (hi - lo) * 200 - 100
    return out


@dataclass
class Episode:
    frames: int = 40
    task: str = "pick up the cube"
    fault: str | None = None  # nan, black, frozen, jump, short, idle


@dataclass
class Recording:
    cameras: dict[str, tuple[int, int]] = field(default_factory=lambda: {"laptop": (48, 64), "hand": (48, 64)})
    episodes: list[Episode] = field(default_factory=lambda: [Episode(), Episode()])
    units: str = "range_m100_100"
    robot_type: str = "so101_follower"
    fps: int = 30


def _raw_trajectory(n: int, seed: int, fault: str | None) -> np.ndarray:
    rng = np.random.default_rng(seed)
    t = np.linspace(0, 1, n)[:, None]
    mids = np.array([(CALIBRATION[m]["range_min"] + CALIBRATION[m]["range_max"]) / 2 for m in MOTORS])
    amp = np.array([500, 400, 400, 300, 600, 500]) * (0.6 + 0.4 * rng.random(6))
    raw = mids + amp * np.sin(2 * np.pi * (t + rng.random(6)))
    if fault == "idle":
        raw[: int(0.6 * n)] = raw[int(0.6 * n)]
    return np.round(raw)


def _image(h: int, w: int, i: int, cam: int) -> np.ndarray:
    y, x = np.mgrid[0:h, 0:w]
    img = np.stack([(x * 4 + i * 7 + cam * 40) % 256, (y * 4 + i * 3) % 256, ((x + y) * 2 + i * 5) % 256], axis=-1)
    return img.astype(np.uint8)


def build(root: Path, rec: Recording, repo_id: str = "local/real"):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    names = [f"{m}.pos" for m in MOTORS]
    features = {"observation.state": {"dtype": "float32", "shape": (6,), "names": names},
                "action": {"dtype": "float32", "shape": (6,), "names": names}}
    for cam, (h, w) in rec.cameras.items():
        features[f"observation.images.{cam}"] = {"dtype": "video", "shape": (h, w, 3),
                                                 "names": ["height", "width", "channels"]}
    ds = LeRobotDataset.create(repo_id, fps=rec.fps, features=features, root=root, robot_type=rec.robot_type,
                               use_videos=True)
    for e, ep in enumerate(rec.episodes):
        raw = _raw_trajectory(ep.frames, e, ep.fault)
        state = read_as(raw, rec.units)
        action = read_as(np.vstack([raw[1:], raw[-1:]]), rec.units)
        if ep.fault == "nan":
            state[5, 1] = np.nan
        if ep.fault == "jump":
            action[ep.frames // 2, 0] += 60.0
        for i in range(ep.frames):
            frame = {"observation.state": state[i], "action": action[i], "task": ep.task}
            for c, (cam, (h, w)) in enumerate(rec.cameras.items()):
                img = _image(h, w, i, c)
                if ep.fault == "black" and c == 0:
                    img = np.zeros_like(img)
                if ep.fault == "frozen" and c == 1:
                    img = _image(h, w, 0, c)
                frame[f"observation.images.{cam}"] = img
            ds.add_frame(frame)
        ds.save_episode()
    ds.finalize()
    return ds


def tree_state(root: Path) -> dict[str, tuple[int, int]]:
    """Every file under root with its size and mtime: equal before and after means nothing was touched."""
    return {str(p.relative_to(root)): (p.stat().st_size, p.stat().st_mtime_ns) for p in Path(root).rglob("*")
            if p.is_file()}
