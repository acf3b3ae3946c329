"""What a REST caller did, recorded in one place: an event (``gateway.events``) and audit
lines (``gateway.audit``) per command and per configuration change, accepted or refused,
with the caller's name and role.

Routes call ``Actions`` after deciding, so every state-changing route records the same
way: ``command`` for stop/reset/payload/ERL solve (with the value before and the one
asked for), ``config_changed`` with the old and the new value of each changed field (a
config PUT, an ERL apply), and ``attempt`` around the deciding, which records the
refusal an HTTP error stands for (its status, the field it names, the value that was
asked for). The audit lines are the outcome of the request being handled
(``gateway.audit.current_request``), whose intent ``gateway.api.audit_door`` wrote when
its body had arrived.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any, Literal

from fastapi import HTTPException
from fastapi.exceptions import RequestValidationError

from gateway.api.auth import Identity
from gateway.api.errors import field_of
from gateway.audit import AuditLog
from gateway.echo import clip_message
from gateway.events import EventLog
from gateway.service import ProfileChange

ActionKind = Literal["command", "config"]
TEXT_VALUES = 6  # fields whose values an event's text spells out; the rest are named


def failed_or_refused(status: int | None) -> Literal["failed", "refused"]:
    """503 (no cycle to take it, restarting) is a refusal: nothing was tried; another 5xx
    means the gateway tried and could not."""
    return "failed" if status is not None and status >= 500 and status != 503 else "refused"


def changed_values(change: ProfileChange) -> dict[str, tuple[Any, Any]]:
    """Per changed field (dotted path), its old and its new value, as JSON data."""
    old = change.previous.model_dump(mode="json")
    new = change.profile.model_dump(mode="json")
    return {field: (_at(old, field), _at(new, field)) for field in change.applies}


def _at(data: Any, dotted: str) -> Any:
    for key in dotted.split("."):
        if isinstance(data, dict):
            data = data.get(key)
        elif isinstance(data, list) and key.isdigit() and int(key) < len(data):
            data = data[int(key)]
        else:
            return None
    return data


def _describe(values: dict[str, tuple[Any, Any]]) -> str:
    """'crane.m2 5.5 -> 6.0, erl changed': scalars with values, tables and lists by name."""
    parts = []
    for field, (old, new) in list(values.items())[:TEXT_VALUES]:
        scalar = not isinstance(old, dict | list) and not isinstance(new, dict | list)
        parts.append(f"{field} {old} -> {new}" if scalar else f"{field} changed")
    if len(values) > TEXT_VALUES:
        parts.append(f"and {len(values) - TEXT_VALUES} more")
    return ", ".join(parts) or "no field changed"


class Actions:
    def __init__(self, events: EventLog, audit: AuditLog) -> None:
        self._events = events
        self.audit = audit

    def command(
        self,
        who: Identity,
        action: str,
        text: str,
        old: Any = None,
        new: Any = None,
        status: int = 202,
    ) -> None:
        self.command_sent(who, action, text)
        self.command_done(who, action, old, new, status)

    def command_sent(self, who: Identity, action: str, text: str) -> None:
        """The event of a command the moment the cycle has it: what the command causes (a
        reset's own event, derived from the cycle's records) must not be told before it,
        even when the answer waits for a verdict (``command_done`` then, or ``refused``)."""
        self._events.record("command", "info", text, who.name, target=action)

    def command_done(
        self, who: Identity, action: str, old: Any = None, new: Any = None, status: int = 202
    ) -> None:
        """The audit's outcome of a command that was answered as accepted."""
        self.audit.append(who, action, action, "done", old, new, status=status)

    def config_changed(
        self, who: Identity, action: str, change: ProfileChange, status: int | None = 200
    ) -> None:
        """One done line per changed field (one naming the route if none changed);
        ``status``: what the request answers (None for a job applying itself)."""
        values = changed_values(change)
        text = f"{action}: {_describe(values)}"
        self._events.record("config", "info", text, who.name, target=action, fields=list(values))
        for field, (old, new) in values.items():
            self.audit.append(who, action, field, "done", old, new, status=status)
        if not values:
            self.audit.append(who, action, action, "done", detail=text, status=status)

    def refused(
        self,
        who: Identity,
        kind: ActionKind,
        action: str,
        detail: str,
        new: Any = None,
        status: int | None = None,
        field: str = "",
    ) -> None:
        """A change the gateway did not make (403, 409, 422, 503...), with why; one it
        could not make (a 5xx other than 503: not saved) is ``failed``."""
        outcome = failed_or_refused(status)
        text = f"{action} {outcome}: {clip_message(detail)}"
        self._events.record(kind, "warning", text, who.name, target=action)
        self.audit.append(who, action, action, outcome, None, new, detail, field, status)

    @contextmanager
    def attempt(
        self, who: Identity, kind: ActionKind, action: str, new: Any = None
    ) -> Iterator[None]:
        """Record the refusal an HTTP error in the block stands for, and let it go on."""
        try:
            yield
        except HTTPException as error:
            self.refused(who, kind, action, str(error.detail), new, error.status_code)
            raise
        except RequestValidationError as error:
            first = error.errors()[0]
            detail = str(first.get("msg", "invalid"))
            self.refused(who, kind, action, detail, new, 422, field_of(first.get("loc", ())))
            raise
