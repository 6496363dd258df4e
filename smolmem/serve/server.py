"""`smolmem serve`: the policy on a gRPC socket, for robots that should not carry the policy themselves.

Typed protobuf messages (`wire.proto`), parsed here from raw bytes so that a malformed message is an
INVALID_ARGUMENT that says what is wrong, not a server error. Loopback by default; any other address needs a
token, checked on every call (`authorization: Bearer <token>` metadata, constant-time comparison).
Message sizes are capped from the policy's own inputs. Nothing a client sends is ever executed or unpickled.
"""

from __future__ import annotations

import hmac
import ipaddress
import logging
import secrets
import threading
from concurrent import futures
from pathlib import Path

import grpc
import numpy as np
from google.protobuf.message import DecodeError

from smolmem.errors import SmolMemError
from smolmem.serve import wire_pb2 as wire
from smolmem.serve.codec import WireError, decode_image, decode_tensor, encode_tensor
from smolmem.serve.engine import IMAGE_PREFIX, STATE_KEY, NoLongerWanted, PolicyEngine
from smolmem.serve.sessions import SessionNotFound, SessionStore, TooManySessions

logger = logging.getLogger(__name__)

SERVICE = "smolmem.serve.v1.PolicyService"
DEFAULT_PORT = 8765


def is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def require_token_off_loopback(host: str, has_token: bool) -> None:
    if not is_loopback(host) and not has_token:
        raise SmolMemError(f"--host {host} is reachable from other machines: add --token-file FILE (robots pass "
                           "the same file) or serve on 127.0.0.1")


def read_token(path: str | Path, create: bool = False) -> str:
    """The token in `path`; with `create`, a missing file gets a fresh random token (mode 0600)."""
    path = Path(path)
    if not path.exists():
        if not create:
            raise SmolMemError(f"token file {path} does not exist: copy the server's token file to this machine")
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(secrets.token_urlsafe(32) + "\n")
        path.chmod(0o600)
        logger.warning("wrote a new token to %s: give robots a copy of this file", path)
    token = path.read_text().strip()
    if len(token) < 16:
        raise SmolMemError(f"token file {path} holds {len(token)} characters; use at least 16 (delete the file and "
                           "let smolmem serve write a random one)")
    return token


def frame_from_message(obs: wire.Observation, max_elements: int) -> dict[str, np.ndarray]:
    frame: dict[str, np.ndarray] = {}
    if obs.HasField("state"):
        frame[STATE_KEY] = decode_tensor(obs.state, STATE_KEY, max_elements).astype(np.float32)
    for name, image in obs.images.items():
        key = name if name.startswith(IMAGE_PREFIX) else IMAGE_PREFIX + name
        frame[key] = decode_image(image, key)
    return frame


class _Refused(Exception):
    def __init__(self, code: grpc.StatusCode, message: str):
        super().__init__(message)
        self.code = code


class PolicyService:
    """The four RPCs, on one engine and one session store."""

    def __init__(self, engine: PolicyEngine, sessions: SessionStore, max_message_bytes: int):
        self.engine = engine
        self.sessions = sessions
        self.max_message_bytes = max_message_bytes
        self.max_elements = max(1024, max(int(np.prod(s)) for s in engine.spec.inputs.values()) * 2)

    # each handler takes the request's raw bytes so that a message that does not parse is refused clearly
    def open(self, raw: bytes, context) -> bytes:
        req = self._parse(wire.OpenRequest, raw)
        try:
            session, resumed = self.sessions.open(req.session_id, req.robot_type, req.task)
        except TooManySessions as exc:
            raise _Refused(grpc.StatusCode.RESOURCE_EXHAUSTED, str(exc)) from exc
        spec = self.engine.spec
        logger.info("session %s… %s (%s, %r)", session.id[:8], "resumed" if resumed else "opened", req.robot_type,
                    req.task)
        return wire.SessionInfo(
            session_id=session.id, resumed=resumed, policy_type=spec.policy_type,
            inputs=[wire.Feature(key=k, shape=list(s)) for k, s in spec.inputs.items()],
            action_dim=spec.action_dim, chunk_size=spec.chunk_size, observe_every=spec.observe_every,
            memory=spec.memory, session_timeout_s=self.sessions.timeout_s,
            max_message_bytes=self.max_message_bytes).SerializeToString()

    def act(self, raw: bytes, context) -> bytes:
        obs, session, frame = self._observation(raw)
        reply = self._engine_call(self.engine.act, session, frame, obs, context)
        return wire.ActionChunk(step=reply.step, actions=encode_tensor(reply.actions.astype(np.float32)),
                                compute_s=reply.compute_s, has_gate=reply.memory_gate is not None,
                                memory_gate=reply.memory_gate or 0.0,
                                memory_entries=reply.memory_entries).SerializeToString()

    def observe(self, raw: bytes, context) -> bytes:
        obs, session, frame = self._observation(raw)
        reply = self._engine_call(self.engine.observe, session, frame, obs, context)
        return wire.ObserveReply(step=reply.step, compute_s=reply.compute_s,
                                 memory_entries=reply.memory_entries).SerializeToString()

    def close(self, raw: bytes, context) -> bytes:
        req = self._parse(wire.CloseRequest, raw)
        return wire.CloseReply(closed=self.sessions.close(req.session_id)).SerializeToString()

    # ------------------------------------------------------------------ helpers
    @staticmethod
    def _parse(kind, raw: bytes):
        msg = kind()
        try:
            msg.ParseFromString(raw)
        except (DecodeError, RuntimeError, ValueError) as exc:
            raise _Refused(grpc.StatusCode.INVALID_ARGUMENT,
                           f"not a {kind.DESCRIPTOR.full_name} message ({exc})") from exc
        return msg

    def _observation(self, raw: bytes):
        obs = self._parse(wire.Observation, raw)
        try:
            session = self.sessions.get(obs.session_id)
        except SessionNotFound as exc:
            raise _Refused(grpc.StatusCode.NOT_FOUND, str(exc)) from exc
        try:
            frame = frame_from_message(obs, self.max_elements)
        except WireError as exc:
            raise _Refused(grpc.StatusCode.INVALID_ARGUMENT, str(exc)) from exc
        return obs, session, frame

    @staticmethod
    def _engine_call(fn, session, frame, obs, context):
        try:
            return fn(session, frame, obs.step, episode_start=obs.episode_start, seed=obs.seed, task=obs.task,
                      wanted=context.is_active)
        except SmolMemError as exc:
            raise _Refused(grpc.StatusCode.INVALID_ARGUMENT, str(exc)) from exc
        except NoLongerWanted as exc:
            raise _Refused(grpc.StatusCode.CANCELLED, str(exc)) from exc


def _handler(fn):
    def call(raw: bytes, context):
        try:
            return fn(raw, context)
        except _Refused as exc:
            context.abort(exc.code, str(exc))
        except Exception as exc:  # a bug must cost one request, never the server
            logger.exception("request failed")
            context.abort(grpc.StatusCode.INTERNAL, f"{type(exc).__name__}: {exc}")

    return grpc.unary_unary_rpc_method_handler(call)  # no (de)serializers: raw bytes in and out


class TokenCheck(grpc.ServerInterceptor):
    """Refuses every call whose `authorization` metadata is not `Bearer <token>`."""

    def __init__(self, token: str):
        self._expected = f"Bearer {token}".encode()

        def refuse(request, context):
            context.abort(grpc.StatusCode.UNAUTHENTICATED, "missing or wrong token: pass the server's token file "
                                                           "(smolmem run --token-file)")

        self._refusal = grpc.unary_unary_rpc_method_handler(refuse)

    def intercept_service(self, continuation, handler_call_details):
        given = dict(handler_call_details.invocation_metadata or ()).get("authorization", "")
        given = given.encode() if isinstance(given, str) else bytes(given)
        if hmac.compare_digest(given, self._expected):
            return continuation(handler_call_details)
        return self._refusal


class PolicyServer:
    """A running server: `start()`, `port`, `stop()`; use as a context manager in tests."""

    def __init__(self, engine: PolicyEngine, host: str = "127.0.0.1", port: int = DEFAULT_PORT,
                 token: str | None = None, session_timeout_s: float = 60.0, max_sessions: int = 16,
                 max_message_bytes: int | None = None, workers: int = 8):
        require_token_off_loopback(host, bool(token))
        self.engine = engine
        self.host = host
        self.sessions = SessionStore(session_timeout_s, max_sessions)
        limit = max_message_bytes or max(1 << 20, 2 * engine.spec.frame_bytes() + (64 << 10))
        self.service = PolicyService(engine, self.sessions, limit)
        options = [("grpc.max_receive_message_length", limit), ("grpc.max_send_message_length", 64 << 20),
                   ("grpc.so_reuseport", 0)]
        self._server = grpc.server(futures.ThreadPoolExecutor(max_workers=workers), options=options,
                                   interceptors=[TokenCheck(token)] if token else [],
                                   maximum_concurrent_rpcs=workers * 4)
        self._server.add_generic_rpc_handlers([grpc.method_handlers_generic_handler(SERVICE, {
            "Open": _handler(self.service.open), "Act": _handler(self.service.act),
            "Observe": _handler(self.service.observe), "Close": _handler(self.service.close)})])
        address = f"[{host}]:{port}" if ":" in host else f"{host}:{port}"
        try:
            self.port = self._server.add_insecure_port(address)
        except RuntimeError as exc:
            raise SmolMemError(f"cannot listen on {address} ({exc}): is another server on that port? pick another "
                               "with --port") from exc
        if self.port == 0:
            raise SmolMemError(f"cannot listen on {address}: is another server on that port? pick another with --port")
        self._stop = threading.Event()
        self._reaper = threading.Thread(target=self._reap, daemon=True)

    @property
    def address(self) -> str:
        host = "127.0.0.1" if self.host in ("0.0.0.0", "localhost") else self.host
        return f"[{host}]:{self.port}" if ":" in host else f"{host}:{self.port}"

    def start(self) -> PolicyServer:
        self._server.start()
        self._reaper.start()
        logger.info("serving %s on %s", self.engine.path, self.address)
        return self

    def _reap(self) -> None:
        while not self._stop.wait(max(0.05, self.sessions.timeout_s / 4)):
            self.sessions.expire()

    def wait(self) -> None:
        self._server.wait_for_termination()

    def stop(self, grace: float = 0.5) -> None:
        self._stop.set()
        self._server.stop(grace).wait()

    def __enter__(self) -> PolicyServer:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

