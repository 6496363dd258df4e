"""Records scripted-expert demonstrations from a twin into a LeRobotDataset v3 (resumable, crash-safe).

Episode i always uses seed `seed + i`, so a run that was interrupted and resumed produces the same
dataset as one that was not. Finished episodes are committed (parquet footers and metadata flushed)
every `commit_every` episodes and whenever the run stops, Ctrl-C included, so an interruption loses at
most the episode in progress. A new dataset is built under `<root>.partial` and renamed to `<root>` at
its first commit, so a run that stops before finishing one episode leaves nothing behind.
"""

from __future__ import annotations

import contextlib
import json
import logging
import shutil
import signal
import threading
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import gymnasium as gym

from smolmem.errors import SmolMemError
from smolmem.paths import preflight_folder, write_atomic
from smolmem.schema import (
    ENVIRONMENT_STATE_NAMES,
    MOTOR_FEATURES,
    MOTOR_NAMES,
    environment_state_kind,
    environment_state_names,
)
from smolmem.sim import env_id
from smolmem.sim.arms import get_arm
from smolmem.sim.experts import run_expert_episode
from smolmem.sim.scene import SIM_FPS

logger = logging.getLogger(__name__)

RECORD_STATE = "meta/smolmem_record.json"
MIN_FREE_MB = 200


@dataclass
class RecordConfig:
    """What `smolmem sim record` records."""

    repo_id: str
    root: Path
    robot: str = "so101"
    # One task or several, comma-separated ("CueRecall,PickPlace"): kept episodes take turns; "CueRecall:3"
    # gives a task 3 turns in each round.
    task: str = "CueRecall"
    episodes: int = 10
    image_size: int = 128
    cameras: tuple[str, ...] = ("top", "wrist")
    seed: int = 0
    domain_randomization: bool = True
    resume: bool = False
    keep_failures: bool = False
    # Episodes between commits (parquet footers + metadata on disk). A Ctrl-C always keeps every finished
    # episode; a hard kill (power loss, SIGKILL) can lose at most the episodes since the last commit.
    commit_every: int = 10
    task_kwargs: dict | None = None  # CueRecall's num_spots/cue_steps/delay_steps (ignored by other tasks)
    # CueRecall episodes come in groups of K that share one layout and cue each of its K spots once, so the
    # layout tells nothing about the target: only the cue does (a policy cannot fit them by memorising layouts).
    cue_cycle: bool = False
    # Also record the task's privileged state as observation.environment_state (position labels for
    # perception, or an upper-bound policy). Off by default: LeRobot's ACT and Diffusion read it as an input.
    environment_state: str | None = None  # "layout" (held from the first frame) or "live"

    @property
    def turns(self) -> list[str]:
        """The task of each kept episode in one round of turns."""
        out = []
        for item in (t.strip() for t in self.task.split(",")):
            if not item:
                continue
            name, _, weight = item.partition(":")
            if weight and not (weight.isdigit() and int(weight) > 0):
                raise SmolMemError(f"task weight in {item!r} must be a positive whole number, e.g. CueRecall:3")
            out += [name.strip()] * (int(weight) if weight else 1)
        return out

    @property
    def tasks(self) -> list[str]:
        return list(dict.fromkeys(self.turns))


def dataset_features(image_size: int, cameras: tuple[str, ...], environment_state: str | None = None) -> dict:
    """LeRobot feature schema of a twin dataset (the same keys a real so10x_follower records, and optionally the
    sim's privileged observation.environment_state)."""
    features = {
        "observation.state": {"dtype": "float32", "shape": (len(MOTOR_NAMES),), "names": MOTOR_FEATURES},
        "action": {"dtype": "float32", "shape": (len(MOTOR_NAMES),), "names": MOTOR_FEATURES},
    }
    if environment_state:
        features["observation.environment_state"] = {"dtype": "float32", "shape": (len(ENVIRONMENT_STATE_NAMES),),
                                                     "names": environment_state_names(environment_state)}
    for cam in cameras:
        features[f"observation.images.{cam}"] = {
            "dtype": "video", "shape": (image_size, image_size, 3), "names": ["height", "width", "channels"],
        }
    return features


def check_output_root(root: Path, resume: bool) -> None:
    """Fail before any work if the dataset root cannot be written (or would be overwritten)."""
    if root.exists() and not resume:
        raise SmolMemError(f"dataset root {root} already exists: pass --resume to add episodes, or choose another --root")
    if resume and not (root / "meta" / "info.json").is_file():
        raise SmolMemError(f"--resume was given but {root} holds no LeRobot dataset (meta/info.json is missing)")
    preflight_folder(root if root.exists() else root.parent, MIN_FREE_MB, "--root", "recording")


def record_dataset(cfg: RecordConfig, progress: Callable[[int, int, bool], None] | None = None):
    """Record expert episodes until the dataset holds `cfg.episodes`; returns the LeRobotDataset (read mode)."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    arm = get_arm(cfg.robot)
    root = Path(cfg.root)
    check_output_root(root, cfg.resume)
    envs = {task: gym.make(env_id(arm.name, task), image_size=cfg.image_size, cameras=cfg.cameras,
                           domain_randomization=cfg.domain_randomization, environment_state=cfg.environment_state,
                           **((cfg.task_kwargs or {}) if task == "CueRecall" else {})) for task in cfg.tasks}
    turns = cfg.turns
    features = dataset_features(cfg.image_size, cfg.cameras, cfg.environment_state)
    queue_size = max(env.unwrapped.max_episode_steps for env in envs.values()) + 2  # an episode's frames + sentinel
    done = 0
    attempt = 0
    if cfg.resume:
        existing = LeRobotDataset(cfg.repo_id, root=root)
        _check_compatible(existing.meta, features, root)
        done = existing.meta.total_episodes
        attempt = int(_read_record_state(root).get("next_seed_offset", done))
        del existing
    partial = root.with_name(root.name + ".partial")
    ds = None

    def commit() -> None:
        nonlocal ds
        ds.finalize()
        _write_record_state(ds.root, cfg, attempt)
        if ds.root == partial:
            partial.rename(root)
        ds = None

    try:
        while done < cfg.episodes:
            task = turns[done % len(turns)]  # a function of the kept episodes, so a resume continues the turns
            if cfg.cue_cycle and task == "CueRecall":
                seed, options = _cue_cycle_episode(cfg, turns, done, envs[task].unwrapped.task_spec.num_spots)
                frames, success = _run_episode(envs[task], seed, options)
                if not success:
                    raise SmolMemError(f"the CueRecall expert failed on seed {seed} with {options}; a cue-cycled "
                                       "dataset cannot skip it: record without cue cycling")
            else:
                seed, options = cfg.seed + attempt, None
                frames, success = _run_episode(envs[task], seed)
                attempt += 1
            if not success and not cfg.keep_failures:
                logger.warning("expert failed on seed %d; episode skipped", seed)
                if progress:
                    progress(done, cfg.episodes, False)
                continue
            with _interrupts_deferred():  # a Ctrl-C while an episode is written lands after it
                # streaming encoding: the videos are encoded in threads while the frames are added, not at the
                # save. Its queue drops a frame that waits 0.1 s for room (LeRobot 0.6.1), which left a video one
                # frame short on this loaded 2-core machine; a queue that holds a whole episode never waits.
                stream = {"streaming_encoding": True, "encoder_queue_maxsize": queue_size}
                if ds is None and not root.exists():
                    shutil.rmtree(partial, ignore_errors=True)
                    ds = LeRobotDataset.create(cfg.repo_id, fps=SIM_FPS, features=features, root=partial,
                                               robot_type=f"{arm.name}_twin", use_videos=True, **stream)
                elif ds is None:
                    ds = LeRobotDataset.resume(cfg.repo_id, root=root, **stream)
                for frame in frames:
                    ds.add_frame(frame)
                ds.save_episode()
                done += 1
                if done % cfg.commit_every == 0 or done == cfg.episodes:
                    commit()
            if progress:
                progress(done, cfg.episodes, True)
    finally:
        for env in envs.values():
            env.close()
        if ds is not None:  # interrupted or failed: keep every episode saved so far
            with _interrupts_deferred():
                commit()
        shutil.rmtree(partial, ignore_errors=True)
    return LeRobotDataset(cfg.repo_id, root=root)


@contextlib.contextmanager
def _interrupts_deferred():
    """Hold SIGINT/SIGTERM until the block ends, then raise KeyboardInterrupt (main thread only)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    received: list[int] = []
    previous = {sig: signal.signal(sig, lambda s, _f: received.append(s)) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    if received:
        raise KeyboardInterrupt


def _cue_cycle_episode(cfg: RecordConfig, turns: list[str], done: int, num_spots: int) -> tuple[int, dict]:
    """Seed and cue of the next cue-cycled CueRecall episode, from how many CueRecall episodes are kept."""
    kept = sum(1 for i in range(done) if turns[i % len(turns)] == "CueRecall")
    return cfg.seed + kept // num_spots, {"cue_index": kept % num_spots}


def _run_episode(env: gym.Env, seed: int, options: dict | None = None) -> tuple[list[dict], bool]:
    """One expert episode as LeRobot frames (observation before each action, the action, the instruction)."""
    frames: list[dict] = []

    def keep(obs: dict, action, info: dict) -> None:
        frame = {"observation.state": obs["agent_pos"], "action": action, "task": info["task"]}
        frame.update({f"observation.images.{cam}": img for cam, img in obs["pixels"].items()})
        if "environment_state" in obs:
            frame["observation.environment_state"] = obs["environment_state"]
        frames.append(frame)

    return frames, run_expert_episode(env, seed, options=options, on_step=keep)


def _write_record_state(root: Path, cfg: RecordConfig, next_seed_offset: int) -> None:
    """Remember how the dataset was made and how many seeds were consumed, so a resume continues them."""
    state = {"robot": cfg.robot, "task": cfg.task, "seed": cfg.seed, "next_seed_offset": next_seed_offset,
             "domain_randomization": cfg.domain_randomization, "task_kwargs": cfg.task_kwargs or {},
             "cue_cycle": cfg.cue_cycle, "environment_state": cfg.environment_state}
    write_atomic(root / RECORD_STATE, json.dumps(state, indent=2))


def _read_record_state(root: Path) -> dict:
    path = root / RECORD_STATE
    return json.loads(path.read_text()) if path.is_file() else {}


def _check_compatible(meta, features: dict, root: Path) -> None:
    env_key = "observation.environment_state"
    def kind(feats: dict) -> str:
        return (environment_state_kind(feats[env_key].get("names")) or "of unknown kind") if env_key in feats else "none"

    if kind(meta.features) != kind(features):
        raise SmolMemError(f"cannot resume {root}: it records {env_key} {kind(meta.features)}, this run "
                           f"{kind(features)}; resume with the same --environment-state setting as the first run, "
                           "or record to a new --root")
    for key, feat in features.items():
        have = meta.features.get(key)
        if have is None or tuple(have["shape"]) != tuple(feat["shape"]):
            raise SmolMemError(
                f"cannot resume {root}: its feature '{key}' is {have and tuple(have['shape'])}, this run records "
                f"{tuple(feat['shape'])}; use the same --image-size/--cameras as the first run, or a new --root"
            )
