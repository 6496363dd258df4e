"""`python -m smolmem.training.prefill <lerobot-train args>`: lerobot-train, with SmolMem's frozen prefix of
every dataset frame encoded before the first step, and no video decoded after it.

With a frozen connector (`--policy.freeze_connector=true --policy.cache_vision_features=true`, the
`nano-cpu` preset) a frame's whole prefix is a fixed function of the frame. Left to training, each frame is
encoded at its first draw, and the data loader decodes every sampled frame from the videos at every step:
random access into AV1 costs ~5 ms per camera-frame on a 2-core CPU, more than the training step itself
when memory is off (`benchmarks/prefill_throughput.py`). Here every episode is decoded once, in order
(~0.3 ms per camera-frame), run through the run's own preprocessor and encoded in batches; training then
reads prefixes from RAM and the data loader skips the videos. Everything else is lerobot-train unchanged:
arguments, logs, checkpoints, resume. Other policies and settings run as plain lerobot-train.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from typing import Any

import torch
from lerobot.datasets.dataset_reader import DatasetReader
from lerobot.datasets.lerobot_dataset import LeRobotDataset
from lerobot.datasets.video_utils import decode_video_frames

logger = logging.getLogger(__name__)

FRAMES_PER_BATCH = 32


class _ReaderWithoutVideos(DatasetReader):
    """A DatasetReader whose items carry no camera frames (their prefixes are cached in the policy)."""

    def _query_videos(self, query_timestamps: dict[str, list[float]], ep_idx: int) -> dict[str, torch.Tensor]:
        return {}


class PrefixCachedDataset(LeRobotDataset):
    """A LeRobotDataset whose items skip video decoding: every frame's prefix is in the policy's cache."""

    def _ensure_reader(self) -> DatasetReader:
        reader = super()._ensure_reader()
        if type(reader) is DatasetReader:
            reader.__class__ = _ReaderWithoutVideos
        return reader


def wants_prefill(policy: Any, dataset: Any) -> bool:
    """A SmolMem policy-stage run with the whole prefix cached, on a map-style dataset that fits the cache."""
    cfg = getattr(policy, "config", None)
    return (getattr(policy, "name", None) == "smolmem" and cfg.cache_vision_features and cfg.freeze_connector
            and cfg.training_stage == "policy" and type(dataset) is LeRobotDataset
            and dataset.num_frames <= cfg.max_cached_frames)


def episode_frames(dataset: LeRobotDataset, ep_idx: int) -> dict[str, Any]:
    """Every frame of one episode as a batch of single frames: decoded cameras, state, task, indices."""
    ep = dataset.meta.episodes[ep_idx]
    start, stop = ep["dataset_from_index"], ep["dataset_to_index"]
    rel = dataset.absolute_to_relative_idx
    lo, hi = (rel[start], rel[stop - 1] + 1) if rel else (start, stop)
    rows = dataset.hf_dataset[lo:hi]
    batch: dict[str, Any] = {k: torch.stack(list(v)) for k, v in rows.items() if isinstance(v[0], torch.Tensor)}
    ts = batch["timestamp"].tolist()
    for key in dataset.meta.video_keys:
        path = dataset.root / dataset.meta.get_video_file_path(ep_idx, key)
        shift = ep[f"videos/{key}/from_timestamp"]
        batch[key] = decode_video_frames(path, [shift + t for t in ts], dataset.tolerance_s, dataset._video_backend)
    batch["task"] = [dataset.meta.tasks.iloc[int(i)].name for i in batch["task_index"]]
    return batch


def prefill_prefix_cache(policy: Any, dataset: LeRobotDataset, preprocessor: Callable[[dict], dict],
                         progress: Callable[[int, int], None] | None = None) -> int:
    """Encode every frame of `dataset` into the policy's prefix cache; returns the frames cached."""
    episodes = dataset.episodes if dataset.episodes is not None else range(dataset.meta.total_episodes)
    total, done = dataset.num_frames, 0
    device = next(policy.parameters()).device
    amp = torch.autocast(device.type, dtype=torch.bfloat16, enabled=bool(policy.config.use_amp))
    for ep_idx in episodes:
        frames = episode_frames(dataset, ep_idx)
        n = len(frames["index"])
        for lo in range(0, n, FRAMES_PER_BATCH):
            part = {k: v[lo:lo + FRAMES_PER_BATCH] for k, v in frames.items()}
            with torch.no_grad(), amp:
                cached = policy.fill_prefix_cache(preprocessor(part))
        done += n
        if progress is not None:
            progress(done, total)
    return cached


def _prefill(policy: Any, dataset: Any, preprocessor: Callable[[dict], dict]) -> None:
    if not wants_prefill(policy, dataset):
        return
    start, last = time.perf_counter(), [0.0]

    def report(done: int, total: int) -> None:
        now = time.perf_counter()
        if now - last[0] > 5 or done == total:
            last[0] = now
            logger.info(f"prefill: encoded {done}/{total} frames ({now - start:.0f} s)")

    cached = prefill_prefix_cache(policy, dataset, preprocessor, report)
    if cached >= dataset.num_frames:
        dataset.__class__ = PrefixCachedDataset
        logger.info(f"prefill: all {cached} frames cached in {time.perf_counter() - start:.0f} s; "
                    "the data loader skips the videos")


def main() -> None:
    from lerobot.scripts import lerobot_train

    seen: dict[str, Any] = {}
    make_datasets, make_policy, make_processors = (lerobot_train.make_train_eval_datasets, lerobot_train.make_policy,
                                                   lerobot_train.make_pre_post_processors)

    def datasets(*args, **kwargs):
        seen["dataset"], evals = make_datasets(*args, **kwargs)
        return seen["dataset"], evals

    def policy(*args, **kwargs):
        seen["policy"] = make_policy(*args, **kwargs)
        return seen["policy"]

    def processors(*args, **kwargs):
        pre, post = make_processors(*args, **kwargs)
        if "policy" in seen and "dataset" in seen:
            _prefill(seen["policy"], seen["dataset"], pre)
        return pre, post

    lerobot_train.make_train_eval_datasets, lerobot_train.make_policy = datasets, policy
    lerobot_train.make_pre_post_processors = processors
    lerobot_train.main()


if __name__ == "__main__":
    main()
