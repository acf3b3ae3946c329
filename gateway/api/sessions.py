"""Dashboard sessions: log in once with a token, then Stop and Reset with a cookie.

An operator at the dashboard should not paste a 43-character token for every press of
Stop, and a token kept in the page's storage is readable by any script the page runs. So
the dashboard trades the token once (``POST /api/v1/session``) for a session:

- the session id travels only in a cookie that is ``HttpOnly`` (no script reads it),
  ``SameSite=Strict`` (no other site's page makes the browser send it) and ``Secure``
  when the request came over TLS, ``Path=/``;
- this store keeps, per session, the SHA-256 of its id (a memory dump or a log of the
  store names no usable id), the *digest of the token* it was opened with, and a CSRF
  token of its own. The caller's name and role are looked up through the token store
  on every request, so a token rotated or removed from the token file ends its sessions
  at once, and a changed role counts at once;
- a session ends ``IDLE_S`` after its last use, ``LIFETIME_S`` after its login whatever
  its use (a shift), or at logout; at most ``MAX_SESSIONS`` are open, the least recently
  used one closed to make room. Sessions live in the API process's memory: a restart of
  the gateway logs everyone out, which for a crane is the safe side.

Why the token and not a user and password: the token store (``gateway.tokens``) holds
random 256-bit tokens with a name and a role and no passwords; a password store would be
a second credential to manage, rotate and protect against guessing, for the same people.
The operator's token is pasted once per session (or filled in by the browser's password
manager), and the roles stay as they are.

Times are ``clock()`` seconds (monotonic by default), so expiry is tested without waiting.
The store is used from two threads, the main API's event loop and the stop door's
(``gateway.api.stop_door``), so every method holds its lock: expiry walks the sessions
while the other thread may log one in or out.
"""

from __future__ import annotations

import hashlib
import hmac
import secrets
import threading
import time
from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass

COOKIE = "crane_session"
CSRF_HEADER = "X-CSRF-Token"
IDLE_S = 30 * 60.0
LIFETIME_S = 12 * 3600.0
MAX_SESSIONS = 64


def _digest(value: str) -> str:
    return hashlib.sha256(value.encode("utf-8")).hexdigest()


@dataclass
class Session:
    """One open session: what it was opened with and when it ends."""

    token_digest: str  # of the token it was opened with (``gateway.tokens.digest``)
    csrf: str
    opened: float
    last_used: float

    def expires(self, idle_s: float, lifetime_s: float) -> float:
        return min(self.last_used + idle_s, self.opened + lifetime_s)


@dataclass(frozen=True)
class Opened:
    """A new session as the login answers it: the cookie's value and the CSRF token."""

    session_id: str
    csrf: str


class SessionStore:
    def __init__(
        self,
        clock: Callable[[], float] = time.monotonic,
        idle_s: float = IDLE_S,
        lifetime_s: float = LIFETIME_S,
        capacity: int = MAX_SESSIONS,
    ) -> None:
        self.clock = clock
        self.idle_s = idle_s
        self.lifetime_s = lifetime_s
        self._capacity = capacity
        self._sessions: OrderedDict[str, Session] = OrderedDict()  # least recently used first
        self._lock = threading.Lock()

    def open(self, token_digest: str) -> Opened:
        """A fresh session for the token whose digest is ``token_digest``."""
        session_id, csrf = secrets.token_urlsafe(32), secrets.token_urlsafe(32)
        with self._lock:
            self._expire()
            while len(self._sessions) >= self._capacity:
                self._sessions.popitem(last=False)
            now = self.clock()
            self._sessions[_digest(session_id)] = Session(token_digest, csrf, now, now)
        return Opened(session_id, csrf)

    def find(self, session_id: str) -> Session | None:
        """The open session with this id, or None (unknown, expired or logged out)."""
        key = _digest(session_id)
        with self._lock:
            self._expire()
            return self._sessions.get(key)

    def used(self, session_id: str) -> None:
        """A request of this session was let through: its idle time starts again."""
        key = _digest(session_id)
        with self._lock:
            session = self._sessions.get(key)
            if session is not None:
                session.last_used = self.clock()
                self._sessions.move_to_end(key)

    def close(self, session_id: str) -> bool:
        """Log out: whether there was such a session."""
        key = _digest(session_id)
        with self._lock:
            return self._sessions.pop(key, None) is not None

    def remaining_s(self, session: Session) -> float:
        return max(session.expires(self.idle_s, self.lifetime_s) - self.clock(), 0.0)

    def __len__(self) -> int:
        with self._lock:
            self._expire()
            return len(self._sessions)

    def _expire(self) -> None:
        """Drop the sessions that have ended (the caller holds the lock)."""
        now = self.clock()
        for key in [k for k, s in self._sessions.items() if self._ended(s, now)]:
            del self._sessions[key]

    def _ended(self, session: Session, now: float) -> bool:
        return now >= session.expires(self.idle_s, self.lifetime_s)


def csrf_matches(session: Session, sent: str | None) -> bool:
    """The CSRF token sent with a request is the session's (compared in constant time)."""
    return sent is not None and hmac.compare_digest(sent.encode(), session.csrf.encode())
