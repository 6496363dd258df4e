"""Robot sessions on a policy server: one memory state per robot, resumable, expiring when idle.

A session holds what must survive between requests of one robot's episode: the policy's exported memory
(the bank, the step, the perceived layout), the episode's noise seed, and the memory as it was before the
last request, so that a request retried after a lost reply is answered as the first try was.
"""

from __future__ import annotations

import logging
import secrets
import threading
import time
from dataclasses import dataclass, field

from torch import Tensor

logger = logging.getLogger(__name__)


class SessionNotFound(LookupError):
    """The session id is unknown: never opened, closed, expired, or the server restarted."""


class TooManySessions(RuntimeError):
    """The server holds its maximum number of sessions."""


@dataclass
class Session:
    id: str
    robot_type: str = ""
    task: str = ""
    seed: int = 0
    memory: dict[str, Tensor] | None = None  # None: empty (a new episode)
    last_step: int = -1
    before_last: dict[str, Tensor] | None = None  # the memory before the request of `last_step`
    last_seen: float = field(default_factory=time.monotonic)

    def start_episode(self, seed: int) -> None:
        self.seed = int(seed)
        self.memory = None
        self.before_last = None
        self.last_step = -1


class SessionStore:
    """Sessions by id; `expire()` frees those idle longer than `timeout_s`."""

    def __init__(self, timeout_s: float = 60.0, max_sessions: int = 16):
        self.timeout_s = timeout_s
        self.max_sessions = max_sessions
        self._sessions: dict[str, Session] = {}
        self._lock = threading.Lock()

    def open(self, session_id: str = "", robot_type: str = "", task: str = "") -> tuple[Session, bool]:
        """Resume `session_id` if it is still held (True), else start a new session (False)."""
        self.expire()
        with self._lock:
            if session_id and session_id in self._sessions:
                session = self._sessions[session_id]
                session.last_seen = time.monotonic()
                return session, True
            if len(self._sessions) >= self.max_sessions:
                raise TooManySessions(f"the server holds its maximum of {self.max_sessions} sessions; close one, "
                                      f"wait {self.timeout_s:.0f} s for an idle one to expire, or restart it with "
                                      "a larger --max-sessions")
            session = Session(id=secrets.token_urlsafe(16), robot_type=robot_type, task=task)
            self._sessions[session.id] = session
            return session, False

    def get(self, session_id: str) -> Session:
        with self._lock:
            session = self._sessions.get(session_id)
            if session is None:
                raise SessionNotFound(f"no session {session_id[:8]!r}… on this server (expired after "
                                      f"{self.timeout_s:.0f} s idle, closed, or the server restarted): open a new one")
            session.last_seen = time.monotonic()
            return session

    def close(self, session_id: str) -> bool:
        with self._lock:
            return self._sessions.pop(session_id, None) is not None

    def expire(self) -> list[str]:
        now = time.monotonic()
        with self._lock:
            gone = [sid for sid, s in self._sessions.items() if now - s.last_seen > self.timeout_s]
            for sid in gone:
                del self._sessions[sid]
        for sid in gone:
            logger.info("session %s… expired after %.0f s idle", sid[:8], self.timeout_s)
        return gone

    def __len__(self) -> int:
        with self._lock:
            return len(self._sessions)

    def __contains__(self, session_id: str) -> bool:
        with self._lock:
            return session_id in self._sessions
