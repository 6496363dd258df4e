"""How a robot's control loop reaches its policy: in this process (`LocalPolicy`) or over the wire
(`RemotePolicy`). Both answer `act` and `observe` for one robot session with the same `Reply`.

`RemotePolicy` reconnects by itself: while the server is unreachable it retries until `reconnect_s`; when the
server no longer holds the session (a restart, an expiry) it opens a new one, and the next frame starts the
session's memory afresh (`Reply.extra["session_reset"]`), since the old memory is gone.
"""

from __future__ import annotations

import contextlib
import logging
import time

import grpc
import numpy as np

from smolmem.errors import SmolMemError
from smolmem.serve import wire_pb2 as wire
from smolmem.serve.codec import decode_tensor, encode_image, encode_tensor
from smolmem.serve.engine import IMAGE_PREFIX, STATE_KEY, PolicyEngine, PolicySpec, Reply
from smolmem.serve.server import SERVICE

logger = logging.getLogger(__name__)


class LocalPolicy:
    """The engine in this process, one session: `smolmem run` without a server."""

    def __init__(self, engine: PolicyEngine, robot_type: str = "", task: str = ""):
        from smolmem.serve.sessions import Session

        self.engine = engine
        self.spec = engine.spec
        self.session = Session(id="local", robot_type=robot_type, task=task)

    def act(self, frame: dict[str, np.ndarray], step: int, episode_start: bool = False, seed: int = 0,
            task: str = "") -> Reply:
        return self.engine.act(self.session, frame, step, episode_start=episode_start, seed=seed, task=task)

    def observe(self, frame: dict[str, np.ndarray], step: int, episode_start: bool = False, seed: int = 0,
                task: str = "") -> Reply:
        return self.engine.observe(self.session, frame, step, episode_start=episode_start, seed=seed, task=task)

    def close(self) -> None:
        pass


# CANCELLED reaches a robot when a stopping server finds the robot's call no longer active and cancels it before
# the shutdown ends the call (a restart mid-request): asked again, like a request that found no server
RETRYABLE = (grpc.StatusCode.UNAVAILABLE, grpc.StatusCode.DEADLINE_EXCEEDED, grpc.StatusCode.CANCELLED)


def _server_busy(exc: grpc.RpcError) -> bool:
    """gRPC's own refusal when a server has as many calls running as it takes (requests a robot gave up on are
    still being computed): worth asking again shortly, unlike the server's own RESOURCE_EXHAUSTED refusals."""
    return exc.code() == grpc.StatusCode.RESOURCE_EXHAUSTED and "Concurrent RPC limit" in (exc.details() or "")


class RemotePolicy:
    """A session on a `smolmem serve` server."""

    def __init__(self, address: str, token: str | None = None, robot_type: str = "", task: str = "",
                 image_encoding: str = "raw", timeout_s: float = 30.0, reconnect_s: float = 30.0,
                 session_id: str = ""):
        """`session_id`: resume that session (e.g. after this process restarted) if the server still holds it."""
        self.address = address
        self.robot_type = robot_type
        self.task = task
        self.image_encoding = image_encoding
        self.timeout_s = timeout_s
        self.reconnect_s = reconnect_s
        self._metadata = (("authorization", f"Bearer {token}"),) if token else ()
        self._channel: grpc.Channel | None = None
        self.session_id = session_id
        self.session_resets = 0
        self._episode_seed = 0
        self._needs_start = False
        self.resumed = False
        self.spec = self._open(first=True)

    # ------------------------------------------------------------------ connection
    def _connect(self) -> None:
        if self._channel is not None:
            self._channel.close()
        self._channel = grpc.insecure_channel(self.address, options=[("grpc.max_send_message_length", 64 << 20),
                                                                     ("grpc.max_receive_message_length", 64 << 20)])
        self._calls = {name: self._channel.unary_unary(f"/{SERVICE}/{name}", request_serializer=lambda m: m.SerializeToString(),
                                                       response_deserializer=reply.FromString)
                       for name, reply in (("Open", wire.SessionInfo), ("Act", wire.ActionChunk),
                                           ("Observe", wire.ObserveReply), ("Close", wire.CloseReply))}

    def _call(self, name: str, request):
        try:
            return self._calls[name](request, timeout=self.timeout_s, metadata=self._metadata)
        except grpc.RpcError as exc:
            code = exc.code()
            if code in RETRYABLE or code == grpc.StatusCode.NOT_FOUND or _server_busy(exc):
                raise
            raise SmolMemError(f"the policy server at {self.address} refused the request: {code.name}: "
                               f"{exc.details()}") from exc

    def _open(self, first: bool = False) -> PolicySpec:
        if first:
            self._connect()
        deadline = time.monotonic() + self.reconnect_s
        wait = 0.1
        while True:
            try:
                info = self._call("Open", wire.OpenRequest(session_id=self.session_id, robot_type=self.robot_type,
                                                           task=self.task))
                break
            except grpc.RpcError as exc:
                if time.monotonic() > deadline:
                    raise SmolMemError(f"no policy server answers at {self.address} ({exc.code().name}) after "
                                       f"{self.reconnect_s:.0f} s: start one with smolmem serve --policy ... --port "
                                       f"{self.address.rsplit(':', 1)[-1]}") from exc
                time.sleep(wait)
                wait = min(1.0, wait * 2)
                self._connect()
        self.resumed = info.resumed
        if self.session_id and not info.resumed:
            self.session_resets += 1
            self._needs_start = True
            logger.warning("the policy server lost this robot's session (restart or expiry): memory starts empty")
        self.session_id = info.session_id
        inputs = {f.key: tuple(int(s) for s in f.shape) for f in info.inputs}
        return PolicySpec(policy_type=info.policy_type, inputs=inputs, optional=frozenset(),
                          action_dim=info.action_dim, chunk_size=info.chunk_size, observe_every=info.observe_every,
                          memory=info.memory)

    def close(self) -> None:
        if self._channel is None:
            return
        with contextlib.suppress(grpc.RpcError):
            self._calls["Close"](wire.CloseRequest(session_id=self.session_id), timeout=2.0, metadata=self._metadata)
        self._channel.close()
        self._channel = None

    # ------------------------------------------------------------------ requests
    def message(self, frame: dict[str, np.ndarray], step: int, episode_start: bool, seed: int,
                task: str) -> wire.Observation:
        obs = wire.Observation(session_id=self.session_id, step=step, episode_start=episode_start, seed=seed,
                               task=task or self.task)
        for key, value in frame.items():
            if key == STATE_KEY:
                obs.state.CopyFrom(encode_tensor(np.asarray(value, dtype=np.float32)))
            elif key.startswith(IMAGE_PREFIX):
                obs.images[key].CopyFrom(encode_image(np.asarray(value), self.image_encoding))
        return obs

    def _request(self, name: str, frame, step: int, episode_start: bool, seed: int, task: str):
        if episode_start:
            self._episode_seed = seed
        reset = False
        deadline = time.monotonic() + self.reconnect_s
        while True:
            start = episode_start or self._needs_start
            reset = reset or (self._needs_start and not episode_start)
            obs = self.message(frame, step, start, self._episode_seed, task)
            try:
                reply = self._call(name, obs)
                self._needs_start = False
                return reply, reset
            except grpc.RpcError as exc:
                if time.monotonic() > deadline:
                    raise SmolMemError(f"the policy server at {self.address} has not answered step {step} for "
                                       f"{self.reconnect_s:.0f} s ({exc.code().name}: {exc.details()})") from exc
                if exc.code() == grpc.StatusCode.DEADLINE_EXCEEDED:
                    logger.warning("policy server: no reply to step %d in %.0f s; asking again", step, self.timeout_s)
                    continue  # the server drops what no one waits for, and answers a retry as the first try
                if _server_busy(exc):
                    time.sleep(0.05)  # it is still computing requests given up on: ask again once it has room
                    continue
                logger.warning("policy server: %s (%s); reconnecting", exc.code().name, exc.details())
                self._connect()
                self.spec = self._open()

    def act(self, frame: dict[str, np.ndarray], step: int, episode_start: bool = False, seed: int = 0,
            task: str = "") -> Reply:
        start = time.perf_counter()
        msg, reset = self._request("Act", frame, step, episode_start, seed, task)
        actions = decode_tensor(msg.actions, "actions")
        return Reply(step=msg.step, actions=actions, compute_s=msg.compute_s,
                     memory_gate=msg.memory_gate if msg.has_gate else None, memory_entries=msg.memory_entries,
                     extra={"session_reset": reset, "round_trip_s": time.perf_counter() - start})

    def observe(self, frame: dict[str, np.ndarray], step: int, episode_start: bool = False, seed: int = 0,
                task: str = "") -> Reply:
        msg, reset = self._request("Observe", frame, step, episode_start, seed, task)
        return Reply(step=msg.step, actions=None, compute_s=msg.compute_s, memory_entries=msg.memory_entries,
                     extra={"session_reset": reset})
