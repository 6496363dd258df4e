"""The robot's control loop: one action per tick at the robot's fps, from a queue of predicted chunks.

Synchronous: when the queue is empty the loop asks for a chunk and waits (the arm stands still meanwhile).
Asynchronous (SmolVLA's scheme): when the queue falls to `chunk_threshold` of a chunk, the current frame goes
to the policy in a worker thread while the arm keeps executing the queue; the new chunk's actions are
aggregated with the queued ones for the same steps (`AGGREGATES`). The queue counts the actions the arm has
executed, not ticks (as LeRobot's robot client does): a chunk's first action is the one after the last action
executed when its frame was taken, and only actions the arm executed meanwhile are dropped. A chunk that took
longer than the queue lasted, on a slow CPU, still moves the arm on from where it stood, instead of arriving
stale every time and starving it; and once chunks take longer than a chunk lasts, the loop asks only when the
queue is empty (asking earlier would only cost actions), so async is never slower than sync. A frame too
similar to the last one sent (joint state within `state_atol` degrees and mean image difference within
`image_atol` grey levels) is not sent while the queue still outlasts a request's recent latency. A memory
policy also gets memory-only frames at multiples of its `observe_every` step. A tick with an empty queue holds
the last action (the arm holds still) and is counted.
"""

from __future__ import annotations

import logging
import queue
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from smolmem.errors import SmolMemError
from smolmem.serve.engine import IMAGE_PREFIX, STATE_KEY, Reply

logger = logging.getLogger(__name__)

AGGREGATES: dict[str, Callable[[np.ndarray, np.ndarray], np.ndarray]] = {
    "weighted_average": lambda old, new: 0.3 * old + 0.7 * new,
    "latest_only": lambda old, new: new,
    "average": lambda old, new: 0.5 * old + 0.5 * new,
    "conservative": lambda old, new: 0.7 * old + 0.3 * new,
}
MODES = ("sync", "async")


@dataclass
class LoopConfig:
    fps: float = 30.0
    mode: str = "async"
    chunk_threshold: float = 0.5  # async: ask for the next chunk when queue <= threshold * chunk size
    aggregate: str = "weighted_average"
    skip_similar: bool = True
    state_atol: float = 1.0
    image_atol: float = 2.0
    realtime: bool = True  # pace ticks at fps (off: as fast as the robot and policy allow, e.g. a twin in CI)
    max_steps: int = 0  # 0: until the robot ends the episode (a twin) - required for a real arm

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise SmolMemError(f"--mode must be one of {MODES}, got {self.mode!r}")
        if self.aggregate not in AGGREGATES:
            raise SmolMemError(f"--aggregate must be one of {sorted(AGGREGATES)}, got {self.aggregate!r}")
        if not 0.0 <= self.chunk_threshold < 1.0:
            raise SmolMemError(f"--chunk-threshold must be in [0, 1), got {self.chunk_threshold}")
        if self.fps <= 0:
            raise SmolMemError(f"--fps must be positive, got {self.fps}")


@dataclass
class EpisodeResult:
    episode: int
    seed: int
    steps: int
    success: bool | None  # None where the robot cannot tell (a real arm)
    seconds: float
    empty_ticks: int = 0  # ticks after the first action with nothing queued
    late_ticks: int = 0  # ticks that started after their slot (realtime only)
    chunk_latency_s: list[float] = field(default_factory=list)
    chunks: int = 0
    memory_frames: int = 0
    skipped_similar: int = 0
    session_resets: int = 0
    actions: list[list[float]] = field(default_factory=list)
    last_gate: float | None = None

    def summary(self) -> dict:
        lat = np.array(self.chunk_latency_s) if self.chunk_latency_s else np.zeros(1)
        return {"episode": self.episode, "seed": self.seed, "steps": self.steps, "success": self.success,
                "seconds": round(self.seconds, 3), "empty_tick_fraction": self.empty_ticks / max(1, self.steps),
                "late_ticks": self.late_ticks, "chunks": self.chunks, "memory_frames": self.memory_frames,
                "skipped_similar": self.skipped_similar, "session_resets": self.session_resets,
                "chunk_latency_p50_s": float(np.percentile(lat, 50)), "chunk_latency_p95_s": float(np.percentile(lat, 95)),
                "chunk_latency_max_s": float(lat.max())}


class ActionQueue:
    """Actions by their index among the actions executed; a new chunk fills indices not yet executed and
    aggregates where it overlaps."""

    def __init__(self, aggregate: str):
        self._fn = AGGREGATES[aggregate]
        self._actions: dict[int, np.ndarray] = {}
        self._lock = threading.Lock()

    def add(self, first_step: int, chunk: np.ndarray, now: int) -> None:
        with self._lock:
            for i, action in enumerate(chunk):
                s = first_step + i
                if s < now:
                    continue
                old = self._actions.get(s)
                self._actions[s] = action if old is None else self._fn(old, action)

    def pop(self, step: int) -> np.ndarray | None:
        with self._lock:
            for s in [s for s in self._actions if s < step]:
                del self._actions[s]
            return self._actions.pop(step, None)

    def remaining(self, step: int) -> int:
        with self._lock:
            return sum(1 for s in self._actions if s >= step)

    def clear(self) -> None:
        with self._lock:
            self._actions.clear()


def robot_frame(robot, observation: dict, features: dict | None = None) -> dict[str, np.ndarray]:
    """The policy frame of a LeRobot robot's observation (`observation.state`, `observation.images.<cam>`)."""
    from lerobot.utils.feature_utils import build_dataset_frame, hw_to_dataset_features

    features = features or hw_to_dataset_features(robot.observation_features, "observation")
    return build_dataset_frame(features, observation, prefix="observation")


def similar(a: dict[str, np.ndarray] | None, b: dict[str, np.ndarray], state_atol: float, image_atol: float) -> bool:
    if a is None:
        return False
    if STATE_KEY in b and np.linalg.norm(a[STATE_KEY] - b[STATE_KEY]) > state_atol:
        return False
    return all(float(np.abs(a[k].astype(np.int16) - b[k].astype(np.int16)).mean()) <= image_atol
               for k in b if k.startswith(IMAGE_PREFIX) and k in a)


class ControlLoop:
    """Runs episodes of `robot` (a connected LeRobot robot) with `policy` (LocalPolicy or RemotePolicy)."""

    def __init__(self, robot, policy, config: LoopConfig, task: str = "",
                 on_tick: Callable[[int, dict, dict], None] | None = None):
        from lerobot.utils.feature_utils import hw_to_dataset_features

        self.robot = robot
        self.policy = policy
        self.config = config
        self.task = task
        self.on_tick = on_tick
        self._slow_warned = False
        self._obs_features = hw_to_dataset_features(robot.observation_features, "observation")
        self._action_names = list(hw_to_dataset_features(robot.action_features, "action")["action"]["names"])
        spec = policy.spec
        if spec.action_dim != len(self._action_names):
            raise SmolMemError(f"the policy predicts {spec.action_dim} actions, the robot takes "
                               f"{len(self._action_names)} ({self._action_names})")

    # ------------------------------------------------------------------ episodes
    def run(self, episodes: int, seed: int = 0, progress: Callable[[EpisodeResult], None] | None = None
            ) -> list[EpisodeResult]:
        results = []
        for k in range(episodes):
            result = self.run_episode(k, seed + k)
            results.append(result)
            if progress is not None:
                progress(result)
        return results

    def run_episode(self, index: int, seed: int) -> EpisodeResult:
        cfg = self.config
        spec = self.policy.spec
        chunk = max(1, spec.chunk_size)
        actions = ActionQueue(cfg.aggregate)
        result = EpisodeResult(episode=index, seed=seed, steps=0, success=None, seconds=0.0)
        start_episode_index = getattr(self.robot, "episode_index", None)
        worker = _Worker(self.policy, actions, result) if cfg.mode == "async" else None
        last_sent: dict[str, np.ndarray] | None = None
        hold: np.ndarray | None = None
        period = 1.0 / cfg.fps
        started = t0 = time.perf_counter()
        step = 0  # ticks (the episode's frames)
        executed = 0  # actions taken from the queue (a tick that holds still takes none)
        try:
            while True:
                tick_start = t0 + step * period
                if cfg.realtime:
                    late = time.perf_counter() - tick_start
                    if late > period:  # after a stall the schedule restarts: the arm never hurries to catch up
                        result.late_ticks += 1
                        t0 += late
                    elif late < 0:
                        time.sleep(-late)
                obs = self.robot.get_observation()
                frame = robot_frame(self.robot, obs, self._obs_features)
                if hold is None:
                    hold = frame[STATE_KEY].copy() if STATE_KEY in frame else None
                remaining = actions.remaining(executed)
                sent = False
                if step == 0 or (worker is None and remaining == 0):
                    # the first chunk and every synchronous chunk: wait for it
                    self._act_now(actions, result, frame, step, executed, step == 0, seed)
                    last_sent, sent = frame, True
                elif (worker is not None and remaining <= self._ask_at(result, chunk)
                      and not worker.act_pending):
                    # a similar frame is skipped only while the queue outlasts a request's latency
                    latency = max(result.chunk_latency_s[-5:], default=0.5)
                    margin = int(np.ceil(2 * latency * cfg.fps)) + 2
                    if (remaining > margin and cfg.skip_similar
                            and similar(last_sent, frame, cfg.state_atol, cfg.image_atol)):
                        result.skipped_similar += 1
                    else:
                        worker.submit("act", frame, step, seed, executed)
                        last_sent, sent = frame, True
                if not sent and spec.observe_every and step % spec.observe_every == 0:
                    if worker is None:
                        self._observe_now(result, frame, step, seed)
                    else:
                        worker.submit("observe", frame, step, seed)
                action = actions.pop(executed)
                if action is None:
                    result.empty_ticks += 1
                    action = hold
                else:
                    executed += 1
                    if worker is not None:
                        worker.executed = executed
                hold = action
                self.robot.send_action(dict(zip(self._action_names, (float(a) for a in action), strict=True)))
                result.actions.append([float(a) for a in action])
                if self.on_tick is not None:
                    self.on_tick(step, obs, {"queue": actions.remaining(executed),
                                             "latency_s": result.chunk_latency_s[-1] if result.chunk_latency_s else None,
                                             "gate": result.last_gate})
                step += 1
                if start_episode_index is not None and getattr(self.robot, "episode_index", None) != start_episode_index:
                    break  # the twin ended the episode (success, failure or time limit) and reset itself
                if cfg.max_steps and step >= cfg.max_steps:
                    break
        finally:
            if worker is not None:
                worker.stop()
        result.steps = step
        result.seconds = time.perf_counter() - started
        result.session_resets = getattr(self.policy, "session_resets", 0)
        outcomes = getattr(self.robot, "outcomes", None)
        if start_episode_index is not None and outcomes:
            result.success = bool(outcomes[-1]["success"])
        return result

    def _ask_at(self, result: EpisodeResult, chunk: int) -> float:
        """Async: how few queued actions trigger the next request. `chunk_threshold` of a chunk while chunks come
        faster than a chunk lasts; once they take longer, none (ask when the queue is empty, as sync does): what
        the arm executes while a chunk is computed is dropped from it, so asking early only costs actions."""
        recent = sorted(result.chunk_latency_s[-3:])
        if recent and recent[len(recent) // 2] * self.config.fps > chunk:
            if not self._slow_warned:
                logger.warning("a chunk takes %.1f s, longer than the %.1f s it lasts at %g fps: asking for the next "
                               "one when the queue is empty. A faster policy keeps the arm moving (the nano "
                               "backbone, fewer --denoise-steps, a GPU) or a lower --fps",
                               recent[len(recent) // 2], chunk / self.config.fps, self.config.fps)
                self._slow_warned = True
            return 0.0
        return self.config.chunk_threshold * chunk

    def _act_now(self, actions: ActionQueue, result: EpisodeResult, frame, step: int, executed: int,
                 episode_start: bool, seed: int) -> None:
        start = time.perf_counter()
        reply = self.policy.act(frame, step, episode_start=episode_start, seed=seed, task=self.task)
        _take_chunk(actions, result, reply, time.perf_counter() - start, executed, executed)

    def _observe_now(self, result: EpisodeResult, frame, step: int, seed: int) -> None:
        self.policy.observe(frame, step, seed=seed, task=self.task)
        result.memory_frames += 1


def _take_chunk(actions: ActionQueue, result: EpisodeResult, reply: Reply, latency: float, first: int,
                now: int) -> None:
    """`reply`'s chunk into the queue from action index `first` (the next action when its frame was taken);
    `now` actions have been executed since."""
    actions.add(first, reply.actions, now)
    result.chunks += 1
    result.chunk_latency_s.append(latency)
    result.last_gate = reply.memory_gate


class _Worker:
    """The asynchronous half: sends frames in order (chunk requests and memory frames) in its own thread."""

    def __init__(self, policy, actions: ActionQueue, result: EpisodeResult):
        self.policy = policy
        self.actions = actions
        self.result = result
        self.act_pending = False
        self.error: BaseException | None = None
        self.executed = 0  # actions the arm has executed, kept current by the control thread
        self._jobs: queue.Queue = queue.Queue()
        self._thread = threading.Thread(target=self._loop, daemon=True)
        self._thread.start()

    def submit(self, kind: str, frame, step: int, seed: int, executed: int = 0) -> None:
        """Send `frame` (tick `step`); for "act", its chunk starts at action index `executed`."""
        if self.error is not None:
            raise SmolMemError(f"the policy failed: {self.error}") from self.error
        if kind == "act":
            self.act_pending = True
        self._jobs.put((kind, frame, step, seed, executed, time.perf_counter()))

    def _loop(self) -> None:
        while True:
            job = self._jobs.get()
            if job is None:
                return
            kind, frame, step, seed, first, submitted = job
            try:
                if kind == "act":
                    reply = self.policy.act(frame, step, seed=seed)
                    _take_chunk(self.actions, self.result, reply, time.perf_counter() - submitted, first,
                                self.executed)
                else:
                    self.policy.observe(frame, step, seed=seed)
                    self.result.memory_frames += 1
            except BaseException as exc:  # noqa: BLE001 - handed to the control thread
                self.error = exc
            finally:
                if kind == "act":
                    self.act_pending = False
                self._jobs.task_done()

    def stop(self) -> None:
        self._jobs.put(None)
        self._thread.join(timeout=30)
