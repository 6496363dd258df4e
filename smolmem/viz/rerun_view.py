"""Logs a dataset episode to Rerun: camera streams, joint states and actions on the episode's timeline."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from smolmem.sim.arms import MOTOR_NAMES


def log_episode(dataset, episode: int, save_path: Path | None = None, spawn: bool = False) -> Path | None:
    """Send one episode to a Rerun viewer (`spawn`) or save it as an .rrd file (`save_path`)."""
    import rerun as rr

    rr.init(f"smolmem/{dataset.repo_id}/episode_{episode}", spawn=spawn)
    if save_path is not None:
        save_path = Path(save_path)
        save_path.parent.mkdir(parents=True, exist_ok=True)
        rr.save(str(save_path))
    ep = dataset.meta.episodes[episode]
    keys = list(dataset.meta.camera_keys)
    for idx in range(ep["dataset_from_index"], ep["dataset_to_index"]):
        item = dataset[idx]
        rr.set_time("frame", sequence=int(item["frame_index"]))
        rr.set_time("time", duration=float(item["timestamp"]))
        for k in keys:
            img = (item[k].permute(1, 2, 0).numpy() * 255).clip(0, 255).astype(np.uint8)
            rr.log(k.replace(".", "/"), rr.Image(img))
        for name, value in zip(MOTOR_NAMES, item["observation.state"].tolist(), strict=True):
            rr.log(f"state/{name}", rr.Scalars(value))
        for name, value in zip(MOTOR_NAMES, item["action"].tolist(), strict=True):
            rr.log(f"action/{name}", rr.Scalars(value))
    rr.log("task", rr.TextDocument(str(item["task"])), static=True)
    return save_path
