"""A dataset at a lower frame rate, by keeping every k-th frame (`smolmem curate resample`, `merge --resample`).

Only whole ratios are supported (60 -> 30, 30 -> 15, 30 -> 10): every kept frame is a recorded one, with
its state, its action (the command sent at that instant) and its images, written into a new LeRobot
dataset, whose videos are encoded anew (LeRobot's default encoder). A ratio that is not whole would need
interpolated frames and is refused.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from pathlib import Path

import numpy as np

from smolmem.errors import SmolMemError

logger = logging.getLogger(__name__)

DERIVED = {"timestamp", "frame_index", "episode_index", "index", "task_index"}


def ratio(source_fps: int, target_fps: int) -> int:
    if target_fps <= 0 or source_fps % target_fps:
        raise SmolMemError(f"cannot resample {source_fps} fps to {target_fps} fps: only whole ratios are supported "
                           f"(e.g. {source_fps} -> {source_fps // 2 if source_fps % 2 == 0 else source_fps})")
    if target_fps > source_fps:
        raise SmolMemError(f"{target_fps} fps is above the recording's {source_fps} fps: frames cannot be invented")
    return source_fps // target_fps


def _frame_value(value, feature: dict):
    a = value.detach().cpu().numpy() if hasattr(value, "detach") else np.asarray(value)
    if feature["dtype"] in ("video", "image"):
        if a.ndim == 3 and a.shape[0] in (1, 3) and a.shape[-1] not in (1, 3):
            a = np.moveaxis(a, 0, -1)
        if a.dtype != np.uint8:
            a = (np.clip(a, 0.0, 1.0) * 255).round().astype(np.uint8)
        return a
    return a.astype(np.dtype(feature["dtype"])) if feature["dtype"] in ("float32", "int64", "bool") else a


def resample_into(dataset, work: Path, repo_id: str, target_fps: int,
                  progress: Callable[[int, int], None] | None = None) -> int:
    """Write `dataset` at `target_fps` into `work` (which must not exist); returns the frames kept."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    meta = dataset.meta
    k = ratio(int(meta.fps), int(target_fps))
    features = {key: {kk: vv for kk, vv in ft.items() if kk != "info" or ft["dtype"] != "video"}
                for key, ft in meta.features.items() if key not in DERIVED}
    out = LeRobotDataset.create(repo_id, fps=int(target_fps), features=features, root=work,
                                robot_type=meta.robot_type, use_videos=bool(meta.video_keys))
    kept = 0
    episodes = meta.episodes.select_columns(["episode_index", "dataset_from_index", "dataset_to_index"])
    for n, row in enumerate(episodes):
        start, end = int(row["dataset_from_index"]), int(row["dataset_to_index"])
        for i in range(start, end, k):
            item = dataset[i]
            frame = {key: _frame_value(item[key], ft) for key, ft in features.items()}
            frame["task"] = item["task"]
            out.add_frame(frame)
            kept += 1
        out.save_episode()
        if progress:
            progress(n + 1, len(episodes))
    out.finalize()
    return kept
