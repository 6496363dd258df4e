"""Writes frames (or a dataset episode's camera streams, side by side) to an MP4 with PyAV."""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path

import numpy as np

from smolmem.paths import atomic_file


def write_mp4(frames: Iterable[np.ndarray], path: Path, fps: int = 30) -> Path:
    """Encode uint8 HxWx3 frames as H.264 (yuv420p); written whole or not at all."""
    import av
    import av.logging

    av.logging.set_level(av.logging.ERROR)  # libx264 prints its statistics otherwise
    with atomic_file(path) as tmp:
        count = 0
        with av.open(str(tmp), mode="w", format="mp4") as container:
            stream = None
            for frame in frames:
                frame = np.ascontiguousarray(frame, dtype=np.uint8)
                if stream is None:
                    h, w = frame.shape[:2]
                    stream = container.add_stream("libx264" if "libx264" in av.codecs_available else "mpeg4", rate=fps)
                    stream.width, stream.height = w - w % 2, h - h % 2
                    stream.pix_fmt = "yuv420p"
                img = av.VideoFrame.from_ndarray(frame[: stream.height, : stream.width], format="rgb24")
                for packet in stream.encode(img):
                    container.mux(packet)
                count += 1
            if stream is not None:
                for packet in stream.encode():
                    container.mux(packet)
        if count == 0:
            raise ValueError("no frames to write")
    return Path(path)


def episode_camera_frames(dataset, episode: int) -> Iterable[np.ndarray]:
    """Yield one HxWx3 uint8 image per frame of an episode, its cameras side by side."""
    ep = dataset.meta.episodes[episode]
    keys = list(dataset.meta.camera_keys)
    for idx in range(ep["dataset_from_index"], ep["dataset_to_index"]):
        item = dataset[idx]
        tiles = [(item[k].permute(1, 2, 0).numpy() * 255).clip(0, 255).astype(np.uint8) for k in keys]
        yield np.concatenate(tiles, axis=1)
