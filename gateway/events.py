"""Operator-relevant events: a bounded in-memory ring, and one log line per event.

What an operator or an integrator wants to read back after the fact ("when did the
e-stop open, who reset it, who changed the shaping method") is a handful of events per
move, not the 50 Hz telemetry. Each event is kept here (the newest ``CAPACITY``, for the
dashboard's alarm list and ``GET /api/v1/events``) and logged once through the
``gateway.events`` logger, its structured fields (kind, severity, who, and whatever the
caller adds, such as a fault code) attached to the record so the JSON log format
(``gateway.logs``) writes them as fields of their own.

``who`` says who did it: a token's name for what came over REST, "plc" for what the PLC
did (a reset from the pendant), "gateway" for what the gateway decided itself (a state
change, a fault). On a crane of several axes ``axis`` names the axis an event concerns (a state
change or refusal of one axis, the axis a fault came from); null where it concerns both.
Sequence numbers start at 1 and never repeat while the process runs,
so a client polls with ``after`` = the last ``seq`` it saw (0 at first); ``next_seq`` is
the number the next event will get. A client that polls less often than the ring turns
over sees a gap in the numbers.

Nothing here runs in the control cycle: the cycle's own process writes records, and the
events are derived from them in the API process (``gateway.state_events``).
"""

from __future__ import annotations

import itertools
import logging
import threading
import time
from collections import deque
from collections.abc import Callable
from typing import Any, Literal

from pydantic import BaseModel, Field

from gateway.plc.signal_names import AxisName

CAPACITY = 1000  # a shift of busy operation: ~10 events per move
Kind = Literal[
    "state", "fault", "refusal", "reset", "link", "config", "command", "payload", "cause"
]
Severity = Literal["info", "warning", "alarm"]
LEVEL: dict[Severity, int] = {
    "info": logging.INFO,
    "warning": logging.WARNING,
    "alarm": logging.ERROR,
}
log = logging.getLogger("gateway.events")


class Event(BaseModel):
    seq: int = Field(description="1, 2, ...: increases by one per event")
    time: float = Field(description="when, unix time in seconds")
    kind: Kind
    severity: Severity
    text: str = Field(description="what happened, in the operator's words")
    who: str | None = Field(
        description="a token's name (REST), 'plc' (the PLC did it) or 'gateway' (automatic)"
    )
    axis: AxisName | None = Field(
        default=None,
        description="the travel axis it concerns, on a crane of several axes; null: all of "
        "them, or a one-axis crane",
    )
    data: dict[str, Any] = Field(
        default_factory=dict,
        description="for programs, which should not parse ``text``: the event's own fields, "
        "as its JSON log record has them (state and previous_state, direction, code, target, "
        "payload_id, ...)",
    )


class EventList(BaseModel):
    events: list[Event] = Field(description="oldest first")
    next_seq: int = Field(description="the seq the next event will get")


class EventLog:
    """The ring and the logger; ``record`` may be called from any thread."""

    def __init__(self, capacity: int = CAPACITY, clock: Callable[[], float] = time.time) -> None:
        self._events: deque[Event] = deque(maxlen=capacity)
        self._clock = clock
        self._lock = threading.Lock()
        self._next_seq = 1

    def record(
        self,
        kind: Kind,
        severity: Severity,
        text: str,
        who: str | None,
        axis: AxisName | None = None,
        **fields: Any,
    ) -> Event:
        """Keep the event and log it; ``fields`` (JSON-able) go into the event's ``data``
        and the log record, ``axis`` into both (into the log record only where it is not
        None, so one-axis records stay as they were)."""
        with self._lock:
            event = Event(
                seq=self._next_seq,
                time=self._clock(),
                kind=kind,
                severity=severity,
                text=text,
                who=who,
                axis=axis,
                data=fields,
            )
            self._next_seq += 1
            self._events.append(event)
        structured = {"kind": kind, "severity": severity, "who": who, "seq": event.seq, **fields}
        if axis is not None:
            structured["axis"] = axis
        log.log(LEVEL[severity], "%s: %s", kind, text, extra={"fields": structured})
        return event

    def since(self, after: int = 0, limit: int = CAPACITY) -> EventList:
        """Events with ``seq > after``, oldest first, at most the ``limit`` oldest of them."""
        with self._lock:
            first = self._events[0].seq if self._events else self._next_seq
            # The seqs in the ring are consecutive; an ``after`` beyond them selects none.
            start = min(max(after + 1 - first, 0), len(self._events))
            newer = list(itertools.islice(self._events, start, start + max(limit, 0)))
            return EventList(events=newer, next_seq=self._next_seq)
