"""Faults in a dataset's episodes, found by reading its frame tables and streaming its videos once, and the
repair that removes the episodes that hold them (`smolmem curate validate | repair`).

Errors (the episode is not usable): empty or too short, NaN/inf in state or action, joints out of range
for the dataset's unit convention, a video whose length differs from the frame table's, a black video, a
camera that froze while the arm moved. Warnings (often a teleoperation slip, removed only when asked):
a sudden action jump, an idle stretch at the start or end.
"""

from __future__ import annotations

import logging
import time
from collections import defaultdict
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from smolmem.curate.units import DEGREES, RANGE, body_joints, infer_units

logger = logging.getLogger(__name__)

ERROR, WARNING = "error", "warning"
KINDS = {"empty": ERROR, "short": ERROR, "nan": ERROR, "out_of_range": ERROR, "video_length": ERROR,
         "black_video": ERROR, "frozen_video": ERROR, "jump": WARNING, "idle": WARNING}
THUMB = 24  # frames are compared on a THUMB x THUMB grey thumbnail


@dataclass
class ValidateSettings:
    min_seconds: float = 1.0
    max_jump: float = 30.0  # per frame, in the dataset's joint units (degrees or -100..100)
    idle_seconds: float = 2.0  # an idle stretch longer than this at the start or end is reported
    idle_tolerance: float = 0.5  # how far the action may drift and still count as idle
    black_level: float = 8.0  # mean grey level (0..255) under which a frame is black
    frozen_seconds: float = 1.0
    frozen_arm_motion: float = 2.0  # the joints moved at least this much while the image did not change
    videos: bool = True


@dataclass
class Fault:
    episode: int
    kind: str
    detail: str
    camera: str | None = None

    @property
    def severity(self) -> str:
        return KINDS[self.kind]


@dataclass
class ValidationReport:
    episodes: int
    frames: int
    faults: list[Fault] = field(default_factory=list)
    video_frames_decoded: int = 0
    video_seconds: float = 0.0

    @property
    def bad_episodes(self) -> list[int]:
        return sorted({f.episode for f in self.faults if f.severity == ERROR})

    def episodes_with(self, kinds: set[str]) -> list[int]:
        return sorted({f.episode for f in self.faults if f.kind in kinds})

    @property
    def decode_fps(self) -> float:
        return self.video_frames_decoded / self.video_seconds if self.video_seconds else 0.0

    def to_dict(self) -> dict:
        return {"episodes": self.episodes, "frames": self.frames, "bad_episodes": self.bad_episodes,
                "faults": [{**asdict(f), "severity": f.severity} for f in self.faults],
                "video_frames_decoded": self.video_frames_decoded, "video_decode_fps": round(self.decode_fps, 1)}


def _frame_tables(root: Path, keys: list[str]):
    import pandas as pd

    files = sorted((Path(root) / "data").glob("*/*.parquet"))
    return pd.concat([pd.read_parquet(f, columns=["episode_index", *keys]) for f in files], ignore_index=True)


def _idle_run(a: np.ndarray, tol: float) -> int:
    """Frames from the start of `a` (frames x dims) during which it stays within `tol` of its first value."""
    moved = np.nonzero(np.abs(a - a[0]).max(axis=1) > tol)[0]
    return int(moved[0]) if len(moved) else len(a)


def _check_numbers(ep: int, state: np.ndarray | None, action: np.ndarray | None, names: list[str], units: str,
                   fps: float, s: ValidateSettings) -> list[Fault]:
    faults = []
    limit = {DEGREES: 200.0, RANGE: 100.0 + 1e-3}.get(units, 360.0)
    body = body_joints(names) if names else list(range((state if state is not None else action).shape[1]))
    grip = [j for j in range(len(names)) if j not in body]
    for key, arr in (("observation.state", state), ("action", action)):
        if arr is None:
            continue
        bad = ~np.isfinite(arr)
        if bad.any():
            faults.append(Fault(ep, "nan", f"{key}: {int(bad.any(axis=1).sum())} frames hold NaN or inf"))
            continue
        over = np.abs(arr[:, body]).max(axis=0) if body else np.zeros(0)
        for j, v in zip(body, over, strict=True):
            if v > limit:
                faults.append(Fault(ep, "out_of_range", f"{key} {names[j] if names else j} reaches {v:.1f} "
                                                        f"(limit {limit:.0f} for {units})"))
        for j in grip:
            lo, hi = float(arr[:, j].min()), float(arr[:, j].max())
            if lo < -1.0 or hi > 101.0:
                faults.append(Fault(ep, "out_of_range", f"{key} {names[j]} spans {lo:.1f}..{hi:.1f} (gripper is 0..100)"))
    if action is not None and np.isfinite(action).all() and len(action) > 1 and body:
        step = np.abs(np.diff(action[:, body], axis=0))
        worst = np.unravel_index(int(np.argmax(step)), step.shape)
        if step[worst] > s.max_jump:
            faults.append(Fault(ep, "jump", f"action {names[body[worst[1]]] if names else worst[1]} jumps "
                                            f"{step[worst]:.1f} at frame {worst[0] + 1}"))
    if action is not None and np.isfinite(action).all() and len(action) > 1:
        limit_frames = s.idle_seconds * fps
        head = _idle_run(action, s.idle_tolerance)
        tail = _idle_run(action[::-1], s.idle_tolerance)
        if head >= len(action):
            faults.append(Fault(ep, "idle", "the action never changes"))
        else:
            if head > limit_frames:
                faults.append(Fault(ep, "idle", f"idle for the first {head / fps:.1f} s"))
            if tail > limit_frames:
                faults.append(Fault(ep, "idle", f"idle for the last {tail / fps:.1f} s"))
    return faults


def _decode_thumbnails(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """(times, thumbnails) of every frame of a video file, decoded in one pass."""
    import av

    times, thumbs = [], []
    with av.open(str(path)) as container:
        stream = container.streams.video[0]
        stream.thread_type = "AUTO"
        for frame in container.decode(stream):
            g = frame.to_ndarray(format="gray")
            ys = np.linspace(0, g.shape[0] - 1, THUMB).astype(int)
            xs = np.linspace(0, g.shape[1] - 1, THUMB).astype(int)
            times.append(float(frame.time))
            thumbs.append(g[np.ix_(ys, xs)].astype(np.float32))
    return np.asarray(times), np.asarray(thumbs).reshape(-1, THUMB, THUMB)


def _check_videos(meta, lengths: dict[int, int], state_by_ep: dict[int, np.ndarray], s: ValidateSettings,
                  report: ValidationReport, progress: Callable[[int, int], None] | None) -> None:
    fps = float(meta.fps)
    eps = meta.episodes
    by_file: dict[tuple[str, int, int], list[tuple[int, float, float]]] = defaultdict(list)
    for key in meta.video_keys:
        for row in eps.select_columns(["episode_index", f"videos/{key}/chunk_index", f"videos/{key}/file_index",
                                       f"videos/{key}/from_timestamp", f"videos/{key}/to_timestamp"]):
            by_file[(key, int(row[f"videos/{key}/chunk_index"]), int(row[f"videos/{key}/file_index"]))].append(
                (int(row["episode_index"]), float(row[f"videos/{key}/from_timestamp"]),
                 float(row[f"videos/{key}/to_timestamp"])))
    t0 = time.perf_counter()
    for done, ((key, chunk, file), episodes) in enumerate(sorted(by_file.items())):
        cam = key.removeprefix("observation.images.")
        path = Path(meta.root) / meta.video_path.format(video_key=key, chunk_index=chunk, file_index=file)
        if not path.is_file():
            for ep, _, _ in episodes:
                report.faults.append(Fault(ep, "video_length", f"video file {path.name} is missing", cam))
            continue
        times, thumbs = _decode_thumbnails(path)
        report.video_frames_decoded += len(times)
        for ep, start, end in episodes:
            sel = (times >= start - 0.5 / fps) & (times < end - 0.5 / fps)
            frames = thumbs[sel]
            if abs(len(frames) - lengths[ep]) > 1:
                report.faults.append(Fault(ep, "video_length", f"{len(frames)} video frames for {lengths[ep]} rows", cam))
            if not len(frames):
                continue
            level = frames.reshape(len(frames), -1).mean(axis=1)
            if np.mean(level < s.black_level) > 0.5:
                report.faults.append(Fault(ep, "black_video", f"{int((level < s.black_level).sum())} of {len(frames)} "
                                                               "frames are black", cam))
                continue
            change = np.abs(np.diff(frames, axis=0)).reshape(len(frames) - 1, -1).max(axis=1) if len(frames) > 1 else []
            run_start, need = 0, int(s.frozen_seconds * fps)
            state = state_by_ep.get(ep)
            for i in range(len(change) + 1):
                if i == len(change) or change[i] > 2.0:
                    if i - run_start >= need and state is not None:
                        seg = state[run_start:i + 1]
                        if len(seg) and np.abs(seg - seg[0]).max() > s.frozen_arm_motion:
                            report.faults.append(Fault(ep, "frozen_video", f"image unchanged for {(i - run_start) / fps:.1f}"
                                                       f" s from frame {run_start} while the arm moved", cam))
                            break
                    run_start = i + 1
        if progress:
            progress(done + 1, len(by_file))
    report.video_seconds += time.perf_counter() - t0


def validate_dataset(meta, settings: ValidateSettings | None = None,
                     progress: Callable[[int, int], None] | None = None) -> ValidationReport:
    """Every fault of every episode of a LeRobotDatasetMetadata's dataset."""
    s = settings or ValidateSettings()
    fps = float(meta.fps)
    feats = meta.features
    keys = [k for k in ("observation.state", "action") if k in feats]
    names = list((feats.get("observation.state") or feats.get("action") or {}).get("names") or [])
    units = infer_units(feats, Path(meta.root), meta.robot_type).convention
    lengths = {int(r["episode_index"]): int(r["length"]) for r in meta.episodes.select_columns(["episode_index", "length"])}
    report = ValidationReport(episodes=len(lengths), frames=int(meta.total_frames))
    table = _frame_tables(meta.root, keys)
    state_by_ep: dict[int, np.ndarray] = {}
    for ep, length in lengths.items():
        rows = table[table["episode_index"] == ep]
        if length == 0 or rows.empty:
            report.faults.append(Fault(ep, "empty", "no frames"))
            continue
        if len(rows) != length:
            report.faults.append(Fault(ep, "video_length", f"{len(rows)} rows in the frame table, {length} in metadata"))
        if length < s.min_seconds * fps:
            report.faults.append(Fault(ep, "short", f"{length} frames ({length / fps:.2f} s < {s.min_seconds} s)"))
        arrays = {k: np.asarray(rows[k].tolist(), dtype=np.float64) for k in keys}
        state, action = arrays.get("observation.state"), arrays.get("action")
        if state is not None:
            state_by_ep[ep] = state
        report.faults += _check_numbers(ep, state, action, names, units, fps, s)
    if s.videos and meta.video_keys:
        _check_videos(meta, lengths, state_by_ep, s, report, progress)
    report.faults.sort(key=lambda f: (f.episode, f.kind))
    return report


def format_validation(r: ValidationReport) -> str:
    lines = [f"{r.episodes} episodes, {r.frames} frames; {len(r.bad_episodes)} episodes with errors, "
             f"{len({f.episode for f in r.faults if f.severity == WARNING})} with warnings"]
    if r.video_frames_decoded:
        lines.append(f"videos: {r.video_frames_decoded} frames decoded at {r.decode_fps:.0f} frames/s")
    for f in r.faults:
        cam = f" [{f.camera}]" if f.camera else ""
        lines.append(f"  episode {f.episode:>4}  {f.severity:<7} {f.kind:<13}{cam} {f.detail}")
    return "\n".join(lines)


def remove_episodes(dataset, episodes: list[int], work: Path, repo_id: str) -> None:
    """LeRobot's delete_episodes into `work`, then numeric stats recomputed from the kept frames."""
    from lerobot.datasets.dataset_tools import delete_episodes, recompute_stats

    out = delete_episodes(dataset, episodes, output_dir=work, repo_id=repo_id)
    recompute_stats(out)
