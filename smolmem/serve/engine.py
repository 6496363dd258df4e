"""The policy behind `smolmem serve` and `smolmem run`: a LeRobot checkpoint, its processors and robot sessions.

`PolicyEngine` turns one robot frame (`observation.state` and `observation.images.<camera>` as LeRobot's
`build_dataset_frame` makes them from a robot's observation) into a chunk of actions in the robot's units,
or, for a memory policy, into a memory write. One policy serves every session: before each request the
session's memory is restored into it and afterwards exported again, so robots never see each other's
memory. Sampling noise is seeded from the session's episode seed and the frame's step, so a chunk depends
on the episode and the frame only, not on other sessions, workers or retries.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import torch

from smolmem.errors import SmolMemError
from smolmem.serve.sessions import Session

logger = logging.getLogger(__name__)

STATE_KEY = "observation.state"
IMAGE_PREFIX = "observation.images."
ENV_STATE_KEY = "observation.environment_state"


class ObservationError(SmolMemError):
    """A frame that does not fit the policy: missing or extra keys, wrong shapes, non-finite values."""


class NoLongerWanted(RuntimeError):
    """The robot gave up on this request (deadline, disconnect) while it waited for the policy."""


@dataclass(frozen=True)
class PolicySpec:
    """What a robot must send and what it gets back."""

    policy_type: str
    inputs: dict[str, tuple[int, ...]]  # key -> shape the robot sends: (H, W, C) images, (D,) state
    optional: frozenset[str]
    action_dim: int
    chunk_size: int  # actions per chunk returned (the policy's n_action_steps)
    observe_every: int  # memory-only frames at multiples of this step (0: the policy has no memory)
    memory: bool

    @property
    def cameras(self) -> list[str]:
        return [k for k in self.inputs if k.startswith(IMAGE_PREFIX)]

    def frame_bytes(self) -> int:
        return sum(int(np.prod(s)) * (1 if k.startswith(IMAGE_PREFIX) else 8) for k, s in self.inputs.items())


@dataclass
class Reply:
    step: int
    actions: np.ndarray | None  # (chunk_size, action_dim) float32; None for a memory-only frame
    compute_s: float
    memory_gate: float | None = None
    memory_entries: int = 0
    extra: dict = field(default_factory=dict)


def noise_seed(episode_seed: int, step: int) -> int:
    return (int(episode_seed) * 1_000_003 + int(step)) % (2**63 - 1)


class PolicyEngine:
    """One loaded policy and its processors; `act` and `observe` run one session's frame through it."""

    def __init__(self, policy_path: str, device: str = "cpu", rename_map: dict[str, str] | None = None,
                 overrides: dict | None = None):
        from lerobot.policies.factory import get_policy_class, make_pre_post_processors

        from smolmem.policy.checkpoint import load_policy_config, perceives_layout

        cfg = load_policy_config(policy_path)
        for key, value in (overrides or {}).items():
            if not hasattr(cfg, key):
                raise SmolMemError(f"a {cfg.type} checkpoint has no setting {key!r} to override")
            setattr(cfg, key, value)
        cfg.device = device
        steps = getattr(cfg, "n_action_steps", None)
        if steps is not None and steps > getattr(cfg, "chunk_size", steps):
            raise SmolMemError(f"n_action_steps {steps} is more than the checkpoint's chunk_size {cfg.chunk_size}")
        if ENV_STATE_KEY in cfg.input_features and not perceives_layout(cfg):
            raise SmolMemError(f"{policy_path} reads the simulator's privileged {ENV_STATE_KEY}, which no robot "
                               "sends: serve a checkpoint trained on cameras and joint state only")
        self.path = policy_path
        self.config = cfg
        self.rename_map = dict(rename_map or {})
        self.policy = get_policy_class(cfg.type).from_pretrained(cfg.pretrained_path, config=cfg)
        self.policy.eval()
        self.preprocessor, self.postprocessor = make_pre_post_processors(
            policy_cfg=cfg, pretrained_path=cfg.pretrained_path,
            preprocessor_overrides={"device_processor": {"device": device}})
        self.device = torch.device(device)
        self.spec = self._spec()
        self._lock = threading.Lock()

    # ------------------------------------------------------------------ what robots send
    def _spec(self) -> PolicySpec:
        cfg = self.config
        back = {v: k for k, v in self.rename_map.items()}  # the policy's key -> the key a robot sends
        inputs: dict[str, tuple[int, ...]] = {}
        for key, feature in cfg.input_features.items():
            if key == ENV_STATE_KEY:
                continue  # produced inside the checkpoint by its layout perception
            shape = tuple(int(s) for s in feature.shape)
            if key.startswith(IMAGE_PREFIX):
                shape = (shape[1], shape[2], shape[0])
            inputs[back.get(key, key)] = shape
        optional = frozenset(back.get(f"{IMAGE_PREFIX}{c}", f"{IMAGE_PREFIX}{c}")
                             for c in getattr(cfg, "optional_cameras", []) or [])
        memory = bool(getattr(cfg, "memory_on", False))
        return PolicySpec(
            policy_type=cfg.type, inputs=inputs, optional=optional, action_dim=int(cfg.output_features["action"].shape[0]),
            chunk_size=int(getattr(cfg, "n_action_steps", 1) or 1),
            observe_every=int(getattr(cfg, "observe_every", 0) or 0) if memory else 0, memory=memory)

    def check_frame(self, frame: dict[str, np.ndarray]) -> None:
        spec = self.spec
        missing = sorted(set(spec.inputs) - set(frame) - spec.optional)
        extra = sorted(set(frame) - set(spec.inputs))
        if missing or extra:
            parts = [f"missing {missing}" if missing else "", f"unexpected {extra}" if extra else ""]
            hint = (f"; rename the robot's keys on the server with --rename-map '{{\"{extra[0]}\": "
                    f"\"{self.rename_map.get(missing[0], missing[0])}\"}}'") if missing and extra else ""
            raise ObservationError(f"the frame does not match the policy: {', '.join(p for p in parts if p)} "
                                   f"(it takes {sorted(spec.inputs)}){hint}")
        for key, array in frame.items():
            want = spec.inputs[key]
            if tuple(array.shape) != want:
                what = "camera" if key.startswith(IMAGE_PREFIX) else "state"
                raise ObservationError(f"{key}: shape {tuple(array.shape)}, the policy takes {want} ({what} as "
                                       "it was trained; resize on the robot or retrain at this size)")
            if key.startswith(IMAGE_PREFIX):
                if array.dtype != np.uint8:
                    raise ObservationError(f"{key}: a camera frame must be uint8, got {array.dtype}")
            elif not np.isfinite(array).all():
                raise ObservationError(f"{key}: has NaN or infinite values {array.tolist()}")

    # ------------------------------------------------------------------ requests
    def act(self, session: Session, frame: dict[str, np.ndarray], step: int, *, episode_start: bool = False,
            seed: int = 0, task: str = "", wanted: Callable[[], bool] | None = None) -> Reply:
        return self._run(session, frame, step, episode_start, seed, task, chunk=True, wanted=wanted)

    def observe(self, session: Session, frame: dict[str, np.ndarray], step: int, *, episode_start: bool = False,
                seed: int = 0, task: str = "", wanted: Callable[[], bool] | None = None) -> Reply:
        return self._run(session, frame, step, episode_start, seed, task, chunk=False, wanted=wanted)

    def _run(self, session: Session, frame, step: int, episode_start: bool, seed: int, task: str,
             chunk: bool, wanted: Callable[[], bool] | None = None) -> Reply:
        from lerobot.policies.utils import prepare_observation_for_inference

        self.check_frame(frame)
        step = int(step)
        if step < 0:
            raise ObservationError(f"step must be >= 0, got {step}")
        with self._lock:
            if wanted is not None and not wanted():  # it waited behind other robots' requests; skip the work
                raise NoLongerWanted(f"step {step}: the robot stopped waiting")
            start = time.perf_counter()
            if episode_start:
                session.start_episode(seed)
            if step == session.last_step:  # a retry after a lost reply: answer from the same memory
                memory = session.before_last
            elif step < session.last_step:
                raise ObservationError(f"step {step} comes before the session's step {session.last_step}: mark the "
                                       "first frame of a new episode with episode_start")
            else:
                memory = session.memory
            self._restore(memory, step)
            batch = {self.rename_map.get(k, k): np.array(v) for k, v in frame.items()}
            batch = prepare_observation_for_inference(batch, self.device, task or session.task, session.robot_type)
            batch = self.preprocessor(batch)
            actions = None
            with torch.inference_mode(), torch.random.fork_rng():
                torch.manual_seed(noise_seed(session.seed, step))
                if chunk:
                    out = self.policy.predict_action_chunk(batch)  # (1, T, A)
                    out = out[:, : self.spec.chunk_size]
                    actions = self.postprocessor(out).reshape(-1, self.spec.action_dim).float().cpu().numpy()
                elif self.spec.memory:
                    self.policy.observe(batch)
            session.before_last = memory
            session.memory = self._export()
            session.last_step = step
            return Reply(step=step, actions=actions, compute_s=time.perf_counter() - start,
                         memory_gate=self._gate(), memory_entries=int(getattr(self.policy, "memory_entries", 0)))

    def _restore(self, memory: dict | None, step: int) -> None:
        if hasattr(self.policy, "restore_memory"):
            self.policy.restore_memory({**(memory or {}), "step": torch.tensor([step])})
        else:
            self.policy.reset()

    def _export(self) -> dict | None:
        return self.policy.export_memory() if hasattr(self.policy, "export_memory") else None

    def _gate(self) -> float | None:
        from smolmem.policy.checkpoint import memory_gate

        return memory_gate(self.policy) if self.spec.memory else None
