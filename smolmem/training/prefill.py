"""`python -m smolmem.training.prefill <lerobot-train args>`: lerobot-train, with SmolMem's frozen prefix of
every dataset frame encoded before the first step, and no video decoded after it.

With a frozen connector (`--policy.freeze_connector=true --policy.cache_vision_features=true`, the
`nano-cpu` preset) a frame's whole prefix is a fixed function of the frame. Left to training, each frame is
encoded at its first draw, and the data loader decodes every sampled frame from the videos at every step:
random access into AV1 costs ~5 ms per camera-frame on a 2-core CPU, more than the training step itself
when memory is off (`benchmarks/prefill_throughput.py`). Here every episode is decoded once, in order
(~0.3 ms per camera-frame), run through the run's own preprocessor and encoded in batches; training then
reads prefixes from RAM and the data loader skips the videos. With `SMOLMEM_PREFIX_CACHE_DIR` set, the
prefixes are also saved there (one safetensors file per fingerprint of the frozen weights and the
dataset), and a later run with the same frozen parts reads them instead of encoding. Everything else is
lerobot-train unchanged: arguments, logs, checkpoints, resume. Other policies and settings run as plain
lerobot-train.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch
from lerobot.datasets.dataset_reader import DatasetReader
from lerobot.datasets.lerobot_dataset import LeRobotDataset
from lerobot.datasets.video_utils import decode_video_frames

from smolmem.errors import SmolMemError
from smolmem.policy.frame_cache import load_prefix_items, save_prefix_items
from smolmem.training import progress

logger = logging.getLogger(__name__)

FRAMES_PER_BATCH = 32
# A folder where runs with the same frozen parts share their encoded prefixes (the demo's two variants).
SHARED_CACHE_ENV = "SMOLMEM_PREFIX_CACHE_DIR"


class _ReaderWithoutVideos(DatasetReader):
    """A DatasetReader whose items carry no camera frames (their prefixes are cached in the policy) and whose
    delta-timestamp windows are read from in-memory columns.

    LeRobot reads each window through the Arrow table, ~6 ms per item; in the data-loader worker that competes
    with the training step for the same two cores. The columns (states, actions) are a few MB.
    """

    _columns: dict[str, torch.Tensor] | None = None

    def _get_query_timestamps(self, current_ts: float, query_indices: dict[str, list[int]] | None = None
                              ) -> dict[str, list[float]]:
        return {}  # only video frames are looked up by timestamp: with none asked for, no video is decoded

    def _query_hf_dataset(self, query_indices: dict[str, list[int]]) -> dict:
        if self._columns is None:  # once per data-loader worker
            self._columns = {key: torch.stack(list(self.hf_dataset[key])) for key in query_indices
                             if key not in self._meta.video_keys}
        rel = self._absolute_to_relative_idx
        return {key: self._columns[key][q if rel is None else [rel[i] for i in q]]
                for key, q in query_indices.items() if key in self._columns}


class PrefixCachedDataset(LeRobotDataset):
    """A LeRobotDataset whose items skip video decoding: every frame's prefix is in the policy's cache."""

    def _ensure_reader(self) -> DatasetReader:
        reader = super()._ensure_reader()
        if type(reader) is DatasetReader:
            reader.__class__ = _ReaderWithoutVideos
        return reader


def frames_to_cache(dataset: LeRobotDataset, every: int) -> int:
    """How many of the dataset's frames have their prefix cached: every `every`th of each episode, from its first."""
    if every == 1:
        return dataset.num_frames
    episodes = dataset.episodes if dataset.episodes is not None else range(dataset.meta.total_episodes)
    lengths = [int(dataset.meta.episodes[i]["length"]) for i in episodes]
    return sum(-(-n // every) for n in lengths)


def wants_prefill(policy: Any, dataset: Any) -> bool:
    """A SmolMem policy-stage run with the whole prefix cached, on a map-style dataset that fits the cache."""
    cfg = getattr(policy, "config", None)
    if not (getattr(policy, "name", None) == "smolmem" and cfg.cache_vision_features and cfg.freeze_connector
            and cfg.training_stage == "policy" and type(dataset) is LeRobotDataset):
        return False
    needed = frames_to_cache(dataset, cfg.prefix_cache_every)
    if needed > cfg.max_cached_frames and cfg.prefix_cache_every > 1:
        raise SmolMemError(f"the dataset needs {needed} cached prefixes (every {cfg.prefix_cache_every}th of "
                           f"{dataset.num_frames} frames), more than --policy.max_cached_frames="
                           f"{cfg.max_cached_frames}: raise it (~290 KB of RAM each for nano at 128 px) or "
                           "--policy.prefix_cache_every")
    return needed <= cfg.max_cached_frames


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
        try:
            batch[key] = decode_video_frames(path, [shift + t for t in ts], dataset.tolerance_s,
                                             dataset._video_backend)
        except (IndexError, RuntimeError) as err:  # e.g. a video shorter than its episode
            raise SmolMemError(f"episode {ep_idx}: cannot decode its {len(ts)} frames of {key} from {path} ({err}); "
                               "the dataset's videos do not match its frames: record the episodes again (a "
                               "recorder that dropped frames leaves videos short)") from err
    batch["task"] = [dataset.meta.tasks.iloc[int(i)].name for i in batch["task_index"]]
    return batch


def prefill_prefix_cache(policy: Any, dataset: LeRobotDataset, preprocessor: Callable[[dict], dict],
                         progress: Callable[[int, int], None] | None = None) -> int:
    """Encode every frame of `dataset` into the policy's prefix cache; returns the frames cached."""
    episodes = dataset.episodes if dataset.episodes is not None else range(dataset.meta.total_episodes)
    total, done, cached = dataset.num_frames, 0, len(policy.prefix_cache)
    every = policy.config.prefix_cache_every
    device = next(policy.parameters()).device
    amp = torch.autocast(device.type, dtype=torch.bfloat16, enabled=bool(policy.config.use_amp))
    for ep_idx in episodes:
        frames = episode_frames(dataset, ep_idx)
        n = len(frames["index"])
        if every > 1:
            keep = (frames["frame_index"] % every == 0).nonzero().flatten()
            frames = {k: v[keep] if isinstance(v, torch.Tensor) else [v[i] for i in keep.tolist()]
                      for k, v in frames.items()}
        for lo in range(0, len(frames["index"]), FRAMES_PER_BATCH):
            part = {k: v[lo:lo + FRAMES_PER_BATCH] for k, v in frames.items()}
            with torch.no_grad(), amp:
                cached = policy.fill_prefix_cache(preprocessor(part))
        done += n
        if progress is not None:
            progress(done, total)
    return cached


def prefix_fingerprint(policy: Any, dataset: LeRobotDataset) -> str:
    """Hash of what a frame's cached prefix depends on: the frozen weights, the encoding settings, the state
    normalisation and the dataset's files (a re-recorded dataset at the same path gets another hash)."""
    h = hashlib.sha256()
    cfg = policy.config
    frozen = ("model.backbone.", "model.state_proj.") + (("model.world_model.",) if cfg.use_world_model else ())
    for name, t in sorted(policy.state_dict().items()):
        if name.startswith(frozen):
            h.update(name.encode())
            h.update(t.detach().float().contiguous().cpu().numpy().tobytes())
    settings = {k: getattr(cfg, k) for k in ("backbone", "vlm_model_name", "image_size", "vlm_layers",
                                             "tokenizer_max_length", "use_world_model", "world_model_horizon",
                                             "spatial_stride", "prefix_cache_every")}
    h.update(json.dumps(settings, sort_keys=True).encode())
    for stat in ("mean", "std"):
        h.update(np.asarray(dataset.meta.stats.get("observation.state", {}).get(stat, [])).tobytes())
    for f in sorted(p for p in Path(dataset.root).rglob("*") if p.is_file()):
        h.update(f"{f.relative_to(dataset.root)}:{f.stat().st_size}".encode())
    return h.hexdigest()[:24]


def _load_shared(policy: Any, path: Path, fingerprint: str, frames: int) -> bool:
    try:
        items, meta = load_prefix_items(path)
    except Exception as err:  # a truncated or foreign file: encode again, and overwrite it after
        logger.warning(f"prefill: cannot read the prefix cache {path} ({err}); encoding the frames again")
        return False
    if meta.get("fingerprint") != fingerprint or len(items) < frames:
        logger.warning(f"prefill: {path} was written for other frozen weights or another dataset; encoding again")
        return False
    policy.prefix_cache.items.update(items)
    logger.info(f"prefill: read {len(items)} frames' prefixes from {path}")
    return True


def prefill_for_training(policy: Any, dataset: Any, preprocessor: Callable[[dict], dict]) -> None:
    if not wants_prefill(policy, dataset):
        return
    start, last = time.perf_counter(), [0.0]
    needed = frames_to_cache(dataset, policy.config.prefix_cache_every)
    shared_dir = os.environ.get(SHARED_CACHE_ENV)
    shared = None
    if shared_dir:
        fingerprint = prefix_fingerprint(policy, dataset)
        shared = Path(shared_dir) / f"prefix-{fingerprint}.safetensors"
        if shared.is_file() and _load_shared(policy, shared, fingerprint, needed):
            dataset.__class__ = PrefixCachedDataset
            return

    def report(done: int, total: int) -> None:
        now = time.perf_counter()
        if now - last[0] > 5 or done == total:
            last[0] = now
            logger.info(f"prefill: encoded {done}/{total} frames ({now - start:.0f} s)")
            progress.report(prefill_done=done, prefill_total=total)

    cached = prefill_prefix_cache(policy, dataset, preprocessor, report)
    if cached >= needed:
        dataset.__class__ = PrefixCachedDataset
        logger.info(f"prefill: all {cached} frames cached in {time.perf_counter() - start:.0f} s; "
                    "the data loader skips the videos")
        if shared is not None:
            try:
                save_prefix_items(policy.prefix_cache.items, shared, {"fingerprint": fingerprint})
                logger.info(f"prefill: saved the prefixes to {shared} for runs with the same frozen parts")
            except OSError as err:  # a full disk costs the next run its encoding, not this run
                logger.warning(f"prefill: could not save the prefix cache to {shared} ({err.strerror})")


def _exact_number(num: float, precision: int = 0) -> str:
    """lerobot's format_big_number without the K/M suffixes."""
    return f"{num:.{precision}f}"


def exact_metric_lines() -> None:
    """lerobot-train writes "step:1K" for every step from 1000 to 1499 (and "2K" from 1500); smolmem's progress
    bars and loss curves read the steps from those lines, so in its runs they carry exact counts."""
    from lerobot.utils import logging_utils

    logging_utils.format_big_number = _exact_number


def main() -> None:
    from lerobot.scripts import lerobot_train

    from smolmem.numerics.allocator import keep_freed_memory

    keep_freed_memory()
    exact_metric_lines()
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
            prefill_for_training(seen["policy"], seen["dataset"], pre)
        return pre, post

    init_logging = lerobot_train.init_logging

    def logging_with_progress(*args, **kwargs):  # it clears the root logger's handlers: add ours after it
        init_logging(*args, **kwargs)
        logging.getLogger().addHandler(progress.MetricsProgress())

    lerobot_train.init_logging = logging_with_progress
    lerobot_train.make_train_eval_datasets, lerobot_train.make_policy = datasets, policy
    lerobot_train.make_pre_post_processors = processors
    try:
        lerobot_train.main()
    except SmolMemError as err:
        logger.error(f"smolmem: {err}")
        raise SystemExit(2) from None


if __name__ == "__main__":
    main()
