"""The audit log: JSON lines of every state-changing request, its intent and its outcome.

Who changed what, when, from which value to which, and who was refused what and why:
every state-changing REST request (stop, reset, payload selection, ERL solve, a config
PUT, an ERL apply) and every change a job makes when it applies itself. Each is a
*request* with its own id, written on every line it gives:

- an ``intent`` line when it has been received whole, before anything is decided: who,
  the route, and a clipped prefix of its body (``gateway.echo``) in ``new``;
- then its outcome: ``done`` (a configuration change: one line per changed field, with
  ``target`` the dotted field and its ``old`` and ``new`` value, so "who changed
  crane.m2" is one ``grep``; a command: one line, ``target`` the route), ``refused`` (the
  HTTP ``status``, ``detail`` why, and ``field`` the first field named where there is
  one) or ``failed`` (the gateway could not do what it was asked: a 5xx).

A request refused at the door (no token or an unknown one: 401, a role that may not:
403, a body over the limit: 413) is one ``refused`` line without an intent: it was never
read. A line::

    {"time": "2026-12-15T15:04:05.123Z", "request": "5f0c1d2e3a4b", "who": "ann",
     "role": "engineer", "action": "config/shaping", "target": "shaping.method",
     "outcome": "done", "status": 200, "field": "", "old": "erl", "new": "zv-zv",
     "detail": ""}

A reader matches the lines of one request by ``request``. An intent without an outcome is
a request the gateway did not finish answering (it was killed, or the host lost power):
whether its change was saved, the profile file says; the audit file never lacks the
intent of a change that was saved.

Durability: each line is appended with ``O_APPEND`` through a file opened for it and
closed after it, so it is in the kernel's hands when the call returns and survives a kill
of the gateway; lines from one process never interleave (they are written under a lock),
and an outside rotation (logrotate's rename, then a new file) is followed at the next
line. The intent of a profile change is also fsynced (``sync``) before the profile file is
written, so a power cut cannot keep the change and lose its intent; other lines are not
fsynced, and a power cut can lose the last seconds of them. Appending a line costs about
0.2 ms, which is why it is written on the event loop directly; the fsync runs in the
worker thread that saves the profile.

A line that cannot be written (a full disk, a read-only folder) is logged as an error
(rate-limited); the request goes on: refusing a stop because the disk is full would be
worse than a gap in the audit, and the error log says there is one.
"""

from __future__ import annotations

import contextlib
import logging
import os
import secrets
import threading
from collections.abc import Iterator
from contextvars import ContextVar
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, Field

from gateway.echo import clip, clip_message
from gateway.logs import rate_limit
from gateway.tokens import Identity

DEFAULT_NAME = "crane-gateway-audit.jsonl"
ANONYMOUS = ("anonymous", "none")  # who and role of a request whose token names nobody
log = logging.getLogger(__name__)
rate_limit(log)

Outcome = Literal["intent", "done", "refused", "failed"]


class AuditRecord(BaseModel):
    time: str = Field(description="ISO 8601, UTC")
    request: str = Field(description="the request's id, the same on its intent and outcomes")
    who: str = Field(description="the token's name")
    role: str
    action: str = Field(description="the route, under /api/v1: stop, config/shaping, ...")
    target: str = Field(description="the changed field (dotted), or the route")
    outcome: Outcome
    status: int | None = Field(default=None, description="the HTTP status answered")
    field: str = Field(default="", description="the first field a refusal names (dotted)")
    old: Any = None
    new: Any = None
    detail: str = Field(default="", description="why it was refused or failed")
    crane: str = Field(
        default="", description="the site's crane it concerns ('': the only one, or the site)"
    )


def now_iso() -> str:
    return datetime.now(UTC).isoformat(timespec="milliseconds").replace("+00:00", "Z")


@dataclass
class AuditRequest:
    """One request's lines: its id, who sent it, and whether its outcome is written."""

    log: AuditLog
    who: Identity | None
    action: str
    id: str = field(default_factory=lambda: secrets.token_hex(6))
    intended: bool = False
    concluded: bool = False

    def intent(self, new: Any = None) -> None:
        """The intent line, once: before anything the request asks for is done."""
        if not self.intended:
            self.intended = True
            self.log.write(self, self.action, "intent", new=new)

    def outcome(self, outcome: Outcome, target: str | None = None, **values: Any) -> None:
        self.concluded = True
        self.log.write(self, target or self.action, outcome, **values)


# The request being handled in this task (set by ``gateway.api.audit_door`` around the
# app, or by ``AuditLog.request`` for a job): the routes and the 422 handler write its
# outcome without each passing it along. A task or thread started from a request copies
# it; a job's own apply opens a request of its own.
_current: ContextVar[AuditRequest | None] = ContextVar("audit_request", default=None)


def current_request() -> AuditRequest | None:
    return _current.get()


@contextlib.contextmanager
def handling(request: AuditRequest) -> Iterator[AuditRequest]:
    """``request`` is the current one inside the block."""
    token = _current.set(request)
    try:
        yield request
    finally:
        _current.reset(token)


class AuditLog:
    def __init__(self, path: Path, crane: str = "", lock: threading.Lock | None = None) -> None:
        self.path = path
        self.crane = crane
        self._lock = lock or threading.Lock()

    def for_crane(self, name: str) -> AuditLog:
        """The same file, its lines naming crane ``name``: a site keeps one audit log for
        all its cranes, each line written whole under the one lock."""
        return AuditLog(self.path, name, self._lock)

    def begin(self, who: Identity | None, action: str) -> AuditRequest:
        """A new request by ``who`` (None: a token that names nobody); nothing written yet."""
        return AuditRequest(self, who, action)

    @contextlib.contextmanager
    def request(self, who: Identity, action: str, new: Any = None) -> Iterator[AuditRequest]:
        """A request that is not an HTTP one (a job applying itself): its intent now, its
        outcome by the block, or ``failed`` if the block raised without writing one."""
        request = self.begin(who, action)
        request.intent(new)
        with handling(request):
            try:
                yield request
            except BaseException as error:
                if not request.concluded:
                    request.outcome("failed", detail=f"{type(error).__name__}: {error}")
                raise

    def append(
        self,
        who: Identity,
        action: str,
        target: str,
        outcome: Outcome,
        old: Any = None,
        new: Any = None,
        detail: str = "",
        field: str = "",
        status: int | None = None,
    ) -> None:
        """An outcome line of the current request (or of a request of its own outside one).
        A request that came without a credential (the dashboard's login) is named by the
        ``who`` its route found."""
        request = current_request() or self.begin(who, action)
        if request.who is None:
            request.who = who
        request.outcome(
            outcome, target, old=old, new=new, detail=detail, field=field, status=status
        )

    def write(
        self,
        request: AuditRequest,
        target: str,
        outcome: Outcome,
        old: Any = None,
        new: Any = None,
        detail: str = "",
        field: str = "",
        status: int | None = None,
    ) -> None:
        who, role = (request.who.name, request.who.role.value) if request.who else ANONYMOUS
        record = AuditRecord(
            time=now_iso(),
            request=request.id,
            who=who,
            role=role,
            action=request.action,
            target=target,
            outcome=outcome,
            status=status,
            field=field,
            old=clip(old),
            new=clip(new),
            detail=clip_message(detail),
            crane=self.crane,
        )
        line = record.model_dump_json() + "\n"
        try:
            with self._lock, self.path.open("a", encoding="utf-8") as file:
                file.write(line)
        except OSError as error:
            log.error("audit log %s not written: %s", self.path, error)

    def sync(self) -> None:
        """Every line written so far on the disk, not only in the kernel's cache."""
        try:
            fd = os.open(self.path, os.O_RDONLY)
        except FileNotFoundError:
            return
        except OSError as error:
            log.error("audit log %s not synced: %s", self.path, error)
            return
        try:
            os.fsync(fd)
        except OSError as error:
            log.error("audit log %s not synced: %s", self.path, error)
        finally:
            os.close(fd)


def read_audit(path: Path) -> list[AuditRecord]:
    """Every record of an audit file, oldest first (for tests and tools)."""
    lines = path.read_text(encoding="utf-8").splitlines()
    return [AuditRecord.model_validate_json(line) for line in lines if line.strip()]
