"""Events derived from the cycle's snapshots: state, fault, refusal, reset, link, payload.

The control cycle runs in its own process and must not spend a cycle on logging, so it
logs nothing of this: it writes its status into shared memory every cycle, and this
module, in the API process, reads the newest snapshot every ``POLL_S`` and records an
event (``gateway.events``) for each difference from the one before:

- state: every change of the gateway state (who: "gateway");
- fault: a latched fault appears ("alarm"); when it clears, that is a *reset*, by the
  token's name if a REST reset was asked for within ``RESET_WINDOW_S``, else by "plc"
  (the pendant's reset, or the PLC's pulse); a stalled cycle (CYCLE_STALLED, reported
  while the cycle is silent) that runs again without having latched it is "over", not reset;
- refusal: one appears ("warning") or clears ("info");
- cause: a latching cause becomes present ("warning") or is no longer ("info"), beside
  whatever fault is latched (``SupervisorStatus.present``); a reset whose pulse ended with
  the fault still latched because of one ("warning", by "plc" unless a REST reset was
  asked within ``RESET_WINDOW_S``: that one's 409 is its own record);
- link: the PLC link comes up or goes down (down is an "alarm");
- payload: the payload the gateway plans for changes, by the token that selected it
  over REST, else "plc" where the PLC's map selects it, else "gateway".

The texts are the operator's sentences ("trolley accelerating forward", "trolley stopped:
PLC link lost"), worded in ``gateway.event_words``; the machine-readable fields (state and
previous_state, direction, code) are each event's ``data``. On a crane of several axes,
state changes and refusals are each axis's, every event naming its axis (``axis`` and the
text, "bridge accelerating forward"); a fault and its reset name the axis the fault came
from (none for a shared cause). A one-axis crane's events are those of its only axis, the
trolley, without an axis field.

A condition shorter than ``POLL_S`` (2.5 cycles of the lab rig) can be missed; a latched
fault cannot (it stays until reset) and a refusal lasts as long as its cause.
"""

from __future__ import annotations

import asyncio
import logging
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from gateway import event_words as words
from gateway.codes import FAULT_TEXT, FaultCode, GatewayState
from gateway.control.present_causes import describe
from gateway.events import EventLog, Severity
from gateway.link_view import LinkTracker
from gateway.logs import rate_limit
from gateway.plc.signal_names import AxisName
from gateway.service import ServiceSnapshot

POLL_S = 0.05
EventKey = tuple[int, tuple[Any, ...]]  # a record's sequence number, its event key
log = logging.getLogger(__name__)
rate_limit(log)
RESET_WINDOW_S = 5.0  # a REST reset clears a fault within a cycle or two; 5 s on a loaded host


@dataclass(frozen=True)
class AxisObserved:
    """One axis's part: its state, direction and refusal."""

    state: GatewayState | None
    direction: int
    refusal: FaultCode
    refusal_text: str


NO_AXIS = AxisObserved(state=None, direction=0, refusal=FaultCode.NONE, refusal_text="")


@dataclass(frozen=True)
class Observed:
    """What events are derived from, out of one snapshot. ``axes``: every axis's state and
    refusal on a crane of several axes (keyed by axis); a one-axis crane's are the top level's."""

    state: GatewayState | None
    direction: int
    fault: FaultCode
    fault_text: str
    fault_axis: AxisName | None
    refusal: FaultCode
    refusal_text: str
    link_up: bool
    last_error: str
    payload_id: int | None
    payload_name: str
    axes: dict[AxisName, AxisObserved]
    stalled: bool = False
    present: frozenset[tuple[FaultCode, tuple[AxisName, ...]]] = frozenset()
    present_text: str = ""
    resets_blocked: int = 0

    @classmethod
    def of(cls, snapshot: ServiceSnapshot) -> Observed:
        status = snapshot.supervisor
        axes = status.axes if len(status.axes) > 1 else {}
        return cls(
            state=status.state,
            direction=status.direction,
            fault=status.fault,
            fault_text=status.fault_text,
            fault_axis=status.fault_axis if axes else None,
            refusal=status.refusal,
            refusal_text=status.refusal_text,
            link_up=snapshot.link.state == "connected",
            last_error=snapshot.link.last_error,
            payload_id=status.payload_id,
            payload_name=status.payload_name,
            axes={
                name: AxisObserved(axis.state, axis.direction, axis.refusal, axis.refusal_text)
                for name, axis in axes.items()
            },
            stalled=snapshot.cycle.stalled,
            present=frozenset((cause.code, cause.axes) for cause in status.present),
            present_text=describe(status.present),
            resets_blocked=status.resets_blocked,
        )

    def axis(self, name: AxisName | None) -> AxisObserved:
        """An axis's part; ``None``: the one axis of a one-axis crane (the top level)."""
        if name is None:
            return AxisObserved(self.state, self.direction, self.refusal, self.refusal_text)
        return self.axes.get(name, NO_AXIS)


NOTHING_YET = Observed(
    state=None,
    direction=0,
    fault=FaultCode.NONE,
    fault_text="",
    fault_axis=None,
    refusal=FaultCode.NONE,
    refusal_text="",
    link_up=False,
    last_error="",
    payload_id=None,
    payload_name="",
    axes={},
)


class StateEvents:
    """Compares each snapshot with the previous one and records what changed."""

    def __init__(self, events: EventLog, payload_from_plc: bool, transport: str) -> None:
        self._events = events
        self._payload_from_plc = payload_from_plc
        self._transport = transport
        self._last = NOTHING_YET
        self._reset_asked: tuple[str, float] | None = None
        self._payload_asked: dict[int, str] = {}
        self.link = LinkTracker()  # the link as it is, and since when (GET state's link_view)

    def reset_asked(self, who: str) -> None:
        """A REST reset was sent: the next fault to clear was cleared by ``who``."""
        self._reset_asked = (who, time.monotonic())

    def payload_asked(self, payload_id: int, who: str) -> None:
        self._payload_asked[payload_id] = who

    def update(self, snapshot: ServiceSnapshot) -> None:
        now, last = Observed.of(snapshot), self._last
        self._last = now
        self.link.observe(snapshot)
        if now.link_up != last.link_up:
            self._link(now)
        if now.fault != last.fault:
            self._fault(last, now)
        names: tuple[AxisName | None, ...] = tuple(now.axes) or (None,)
        for name in names:
            self._axis(name, last.axis(name), now.axis(name), now.fault_text)
        if now.payload_id != last.payload_id and last.payload_id is not None:
            self._payload(last, now)
        if now.present != last.present:
            self._causes(last, now)
        if now.resets_blocked > last.resets_blocked:
            self._reset_blocked(now)

    def _causes(self, last: Observed, now: Observed) -> None:
        for code, axes in sorted(now.present - last.present):
            text = words.cause_appeared(code, FAULT_TEXT[code], axes)
            self._events.record("cause", "warning", text, "gateway", code=code.value)
        for code, axes in sorted(last.present - now.present):
            text = words.cause_cleared(code, FAULT_TEXT[code], axes)
            self._events.record("cause", "info", text, "gateway", code=code.value)

    def _reset_blocked(self, now: Observed) -> None:
        asked = self._reset_asked
        if asked is not None and time.monotonic() - asked[1] <= RESET_WINDOW_S:
            return  # a REST reset: its answer (409) recorded the refusal
        text = words.reset_blocked(now.fault, now.fault_text, now.present_text)
        self._events.record("reset", "warning", text, "plc", code=now.fault.value)

    def _link(self, now: Observed) -> None:
        if now.link_up:
            text = words.link_up(self._transport, now.fault)
            self._events.record("link", "info", text, "gateway", connected=True)
        else:
            text = words.link_down(now.last_error)
            self._events.record("link", "alarm", text, "gateway", connected=False)

    def _fault(self, last: Observed, now: Observed) -> None:
        """The fault text already names its axis on a crane of several axes (" (bridge)")."""
        if now.fault is not FaultCode.NONE:
            text = words.fault_latched(now.fault, now.fault_text)
            self._events.record(
                "fault", "alarm", text, "gateway", now.fault_axis, code=now.fault.value
            )
            return
        if last.stalled:
            text = f"fault {last.fault.value} over, the cycle runs again ({last.fault_text})"
            self._events.record("fault", "info", text, "gateway", code=last.fault.value)
            return
        asked, self._reset_asked = self._reset_asked, None
        fresh = asked is not None and time.monotonic() - asked[1] <= RESET_WINDOW_S
        who = asked[0] if asked is not None and fresh else "plc"
        text = words.fault_reset(last.fault, last.fault_text)
        self._events.record("reset", "info", text, who, last.fault_axis, code=last.fault.value)

    def _axis(
        self, name: AxisName | None, last: AxisObserved, now: AxisObserved, fault_text: str
    ) -> None:
        """One axis's refusal and state changes (``name`` None: a one-axis crane's)."""
        if now.refusal != last.refusal:
            severity: Severity
            if now.refusal is not FaultCode.NONE:
                text = words.refusal_began(name, now.refusal, now.refusal_text)
                code, severity = now.refusal.value, "warning"
            else:
                text = words.refusal_over(name, last.refusal, last.refusal_text)
                code, severity = last.refusal.value, "info"
            self._events.record("refusal", severity, text, "gateway", name, code=code)
        if now.state != last.state and now.state is not None:
            text = words.state_change(name, last.state, now.state, now.direction, fault_text)
            self._events.record(
                "state",
                "info",
                text,
                "gateway",
                name,
                state=now.state.name,
                previous_state=last.state.name if last.state is not None else None,
                direction=now.direction,
            )

    def _payload(self, last: Observed, now: Observed) -> None:
        assert now.payload_id is not None
        who = self._payload_asked.pop(now.payload_id, None)
        if who is None:
            who = "plc" if self._payload_from_plc else "gateway"
        text = words.payload_changed(now.payload_id, now.payload_name, last.payload_id)
        self._events.record("payload", "info", text, who, payload_id=now.payload_id)

    async def watch(
        self,
        read: Callable[[], ServiceSnapshot],
        period_s: float = POLL_S,
        key: Callable[[], EventKey | None] | None = None,
    ) -> None:
        """Poll ``read()`` every ``period_s`` until cancelled. A poll that fails is logged
        (rate-limited) and the next one tried: the events must not stop for good.

        ``key`` (``GatewayService.event_key``) is the cheap stand-in: decoding the newest
        record into a snapshot is most of what an idle gateway's API process does, 20
        times a second per crane. A poll is skipped once it is settled: the last full poll
        had the same key before and after its read, at most one record apart (so its
        snapshot was of a record with that key), and the poll before had it too (so the
        link's "failing", judged by the errors between two polls, has seen a window with
        none added since the key last changed). A key of None reads in full.
        """
        previous: tuple[Any, ...] | None = None
        settled = False
        while True:
            try:
                before = key() if key is not None else None
                if before is None or before[1] != previous or not settled:
                    self.update(read())
                    after = key() if key is not None else None
                    settled = (
                        after is not None
                        and before is not None
                        and before[1] == previous == after[1]
                        and after[0] - before[0] <= 1
                    )
                    previous = None if after is None else after[1]
            except Exception:
                log.exception("events not derived from this snapshot")
            await asyncio.sleep(period_s)
