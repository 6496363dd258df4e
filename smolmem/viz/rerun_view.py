"""Logs a dataset episode to Rerun: camera streams, joint states and actions on the episode's timeline."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from smolmem.schema import MOTOR_NAMES


def log_episode(dataset, episode: int, save_path: Path | None = None, spawn: bool = False) -> Path | None:
    """Send one episode to a Rerun viewer (`spawn`) or save it as an .rrd file (`save_path`, complete on return)."""
    import rerun as rr

    rec = rr.RecordingStream(f"smolmem/{dataset.repo_id}/episode_{episode}")
    if spawn:
        rec.spawn()
    if save_path is not None:
        save_path = Path(save_path)
        save_path.parent.mkdir(parents=True, exist_ok=True)
        rec.save(str(save_path))
    ep = dataset.meta.episodes[episode]
    keys = list(dataset.meta.camera_keys)
    for idx in range(ep["dataset_from_index"], ep["dataset_to_index"]):
        item = dataset[idx]
        rec.set_time("frame", sequence=int(item["frame_index"]))
        rec.set_time("time", duration=float(item["timestamp"]))
        for k in keys:
            img = (item[k].permute(1, 2, 0).numpy() * 255).clip(0, 255).astype(np.uint8)
            rec.log(k.replace(".", "/"), rr.Image(img))
        for name, value in zip(MOTOR_NAMES, item["observation.state"].tolist(), strict=True):
            rec.log(f"state/{name}", rr.Scalars(value))
        for name, value in zip(MOTOR_NAMES, item["action"].tolist(), strict=True):
            rec.log(f"action/{name}", rr.Scalars(value))
    rec.log("task", rr.TextDocument(str(item["task"])), static=True)
    rec.flush()  # the file is written by a background thread: without this a caller can see it half written
    if save_path is not None:
        rec.disconnect()
    return save_path


class RolloutRecording:
    """Logs a policy rollout to an .rrd file: both cameras, joint positions and the memory gate per step."""

    def __init__(self, path: Path, name: str):
        import rerun as rr

        self._rr = rr
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.rec = rr.RecordingStream(f"smolmem/{name}")
        self.rec.save(str(self.path))

    def log(self, step: int, images: dict[str, np.ndarray], joints: np.ndarray, gate: float | None) -> None:
        rr = self._rr
        self.rec.set_time("frame", sequence=step)
        for cam, img in images.items():
            self.rec.log(f"camera/{cam}", rr.Image(img))
        for name, value in zip(MOTOR_NAMES, np.asarray(joints).tolist(), strict=True):
            self.rec.log(f"state/{name}", rr.Scalars(value))
        if gate is not None:
            self.rec.log("memory/gate", rr.Scalars(gate))

    def log_control(self, step: int, queue: int, latency_s: float | None) -> None:
        """A control loop's action queue length and latest chunk latency (`smolmem run`)."""
        self.rec.set_time("frame", sequence=step)
        self.rec.log("control/queue", self._rr.Scalars(queue))
        if latency_s is not None:
            self.rec.log("control/chunk_latency_s", self._rr.Scalars(latency_s))

    def close(self) -> Path:
        self.rec.flush()
        self.rec.disconnect()
        return self.path
