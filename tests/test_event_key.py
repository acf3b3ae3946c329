"""The event key of a record (``RecordLayout.event_key``) and the polls it lets the API
process skip (``StateEvents.watch``).

The key must change whenever the events derived from a record would: every field an
event is built from (``state_events.Observed``), changed alone on a record drawn by
hypothesis, changes the key; and it must not change with what moves every cycle (times,
speeds, swing, counters other than the link's errors), or it would save nothing. The
watch, given a key, reads in full after every change of it and once more, and then not
until it changes again; a change back within one read is not missed.
"""

from __future__ import annotations

import asyncio
import dataclasses
import functools
import tempfile
from pathlib import Path
from typing import Any

from hypothesis import given, settings
from hypothesis import strategies as st

from gateway.codes import FaultCode, GatewayState
from gateway.control.cycle_record import CycleCounters, RecordLayout, RecordWriter
from gateway.control.present_causes import CAUSE_BITS, PresentCause
from gateway.control.supervisor import SupervisorStatus
from gateway.control.telemetry import Sample
from gateway.events import EventLog
from gateway.plc.link import LinkCounters, LinkState
from gateway.service import ServiceSnapshot
from gateway.state_events import EventKey, Observed, StateEvents
from tests.api_support import offline_service
from tests.test_cycle_record import COUNTERS, LINK, ring
from tests.test_cycle_record_axes import numbers, records, short_text


def payload_of(
    status: SupervisorStatus,
    sample: Sample,
    link_state: LinkState = LinkState.CONNECTED,
    link: LinkCounters = LINK,
    counters: CycleCounters = COUNTERS,
) -> tuple[RecordLayout, bytes]:
    layout = RecordLayout(tuple(status.axes))
    writer, reader, _ = ring(layout=layout)
    RecordWriter(writer, layout).write(sample.t, sample, status, link_state, link, counters)
    [(_seq, payload)], _next = reader.read_since(0)
    return layout, payload


@functools.cache
def base_snapshot() -> ServiceSnapshot:
    return offline_service(Path(tempfile.mkdtemp())).snapshot()


def observed(layout: RecordLayout, payload: bytes) -> Observed:
    """What events see of a record, through the snapshot the service builds of it."""
    record = layout.decode(0, payload)
    base = base_snapshot()
    link = base.link.model_copy(
        update={"state": record.link_state, "last_error": record.link.last_error}
    )
    return Observed.of(base.model_copy(update={"supervisor": record.status, "link": link}))


def key(layout: RecordLayout, payload: bytes) -> tuple[Any, ...]:
    return layout.event_key(payload)


@settings(max_examples=150, deadline=None)
@given(records(), st.data())
def test_numbers_and_counters_leave_the_key_as_it_was(
    record: tuple[SupervisorStatus, Sample], data: st.DataObject
) -> None:
    status, sample = record
    layout, payload = payload_of(status, sample)
    moved = sample.model_copy(update={"t": data.draw(numbers), "lateness_ms": data.draw(numbers)})
    status_moved = status.model_copy(update={"plc_heartbeat_age_s": data.draw(numbers)})
    counters = CycleCounters(cycles=COUNTERS.cycles + 50, late_cycles=7, missed_slots=11)
    link = dataclasses.replace(LINK, requests=LINK.requests + 100, timeouts=9)
    _, later = payload_of(status_moved, moved, link=link, counters=counters)
    assert key(layout, later) == key(layout, payload)
    assert observed(layout, later) == observed(layout, payload)


def _axis_change(status: SupervisorStatus, name: str, **change: Any) -> SupervisorStatus:
    axes = dict(status.axes)
    axes[name] = axes[name].model_copy(update=change)
    return status.model_copy(update={"axes": axes})


@st.composite
def one_change(draw: st.DrawFn, status: SupervisorStatus) -> tuple[str, SupervisorStatus]:
    """One field events are built from, changed on ``status``: (its name, the new status)."""
    axis = draw(st.sampled_from(tuple(status.axes)))
    kind = draw(
        st.sampled_from(
            (
                "fault",
                "fault_text",
                "fault_axis",
                "payload_id",
                "payload_name",
                "resets_blocked",
                "present",
                "state",
                "direction",
                "refusal",
                "refusal_text",
            )
        )
    )
    match kind:
        case "fault":
            change: dict[str, Any] = {"fault": draw(st.sampled_from(FaultCode))}
        case "fault_text":
            change = {"fault_text": draw(short_text(384))}
        case "fault_axis":
            change = {"fault_axis": draw(st.sampled_from((None, *status.axes)))}
        case "payload_id":
            change = {"payload_id": draw(st.integers(0, 255))}
        case "payload_name":
            change = {"payload_name": draw(short_text(128))}
        case "resets_blocked":
            change = {"resets_blocked": draw(st.integers(0, 1000))}
        case "present":
            code = draw(st.sampled_from(CAUSE_BITS))
            cause = PresentCause(code=code, text="", axes=(axis,), since_s=1.0, age_s=0.5)
            change = {"present": (cause,)}
        case _:
            values = {
                "state": st.sampled_from(GatewayState),
                "direction": st.sampled_from((-1, 0, 1)),
                "refusal": st.sampled_from(FaultCode),
                "refusal_text": short_text(128),
            }
            return kind, _axis_change(status, axis, **{kind: draw(values[kind])})
    return kind, status.model_copy(update=change)


@settings(max_examples=300, deadline=None)
@given(records(), st.data())
def test_every_field_events_are_built_from_changes_the_key(
    record: tuple[SupervisorStatus, Sample], data: st.DataObject
) -> None:
    status, sample = record
    layout, payload = payload_of(status, sample)
    kind, changed = data.draw(one_change(status))
    _, other = payload_of(changed, sample)
    if observed(layout, other) != observed(layout, payload):
        assert key(layout, other) != key(layout, payload), kind


@given(records(), st.sampled_from(LinkState), short_text(320))
@settings(max_examples=100, deadline=None)
def test_the_links_state_error_and_error_count_change_the_key(
    record: tuple[SupervisorStatus, Sample], link_state: LinkState, last_error: str
) -> None:
    status, sample = record
    layout, payload = payload_of(status, sample)
    link = dataclasses.replace(LINK, last_error=last_error)
    _, other = payload_of(status, sample, link_state=link_state, link=link)
    if observed(layout, other) != observed(layout, payload):
        assert key(layout, other) != key(layout, payload)
    failing = dataclasses.replace(LINK, requests=LINK.requests + 1, errors=LINK.errors + 1)
    _, erred = payload_of(status, sample, link=failing)
    assert key(layout, erred) != key(layout, payload)


# -- the watch -------------------------------------------------------------------------------


class Polled:
    """A snapshot source and its key, as the service gives them, with the reads counted.
    ``race_on_read``: that read returns ``racing`` (one record newer than the key the
    watch read before it), and one more record, with the key as it was, arrives before
    the read returns."""

    def __init__(self, snapshot: ServiceSnapshot) -> None:
        self.snapshot = snapshot
        self.seq = 0
        self.key_value: tuple[Any, ...] = ("idle",)
        self.reads = 0
        self.race_on_read = 0
        self.racing = snapshot

    def read(self) -> ServiceSnapshot:
        self.reads += 1
        if self.reads == self.race_on_read:
            self.seq += 2
            return self.racing
        return self.snapshot

    def key(self) -> EventKey:
        return self.seq, self.key_value


async def polls(count: int) -> None:
    for _ in range(count):
        await asyncio.sleep(0)


def refused(snapshot: ServiceSnapshot) -> ServiceSnapshot:
    status = snapshot.supervisor.model_copy(
        update={"refusal": FaultCode.NOT_ENABLED, "refusal_text": "remote enable off"}
    )
    return snapshot.model_copy(update={"supervisor": status})


def kinds(log: EventLog) -> list[tuple[str, str]]:
    return [(event.kind, event.severity) for event in log.since().events]


async def test_the_watch_reads_after_a_change_and_once_more_then_skips() -> None:
    base = base_snapshot()
    source = Polled(base)
    log = EventLog()
    watch = StateEvents(log, payload_from_plc=False, transport="modbus")
    task = asyncio.create_task(watch.watch(source.read, period_s=0, key=source.key))
    try:
        await polls(20)
        assert source.reads == 2  # the first, and the one that settles it
        source.seq += 1
        source.snapshot, source.key_value = refused(base), ("refused",)
        await polls(20)
        assert source.reads == 4
        assert kinds(log)[-1] == ("refusal", "warning")
        source.seq += 1
        source.snapshot, source.key_value = base, ("idle",)
        await polls(20)
        assert source.reads == 6
        assert kinds(log)[-1] == ("refusal", "info")
    finally:
        task.cancel()


async def test_a_change_and_its_return_within_one_read_are_not_missed() -> None:
    """The read that would settle the watch returned a refusal that was over by the time
    the key was read again: the key before and after are equal, but two records apart,
    so the next poll reads again and records the refusal's end."""
    base = base_snapshot()
    source = Polled(base)
    source.race_on_read, source.racing = 2, refused(base)
    log = EventLog()
    watch = StateEvents(log, payload_from_plc=False, transport="modbus")
    task = asyncio.create_task(watch.watch(source.read, period_s=0, key=source.key))
    try:
        await polls(20)
        assert kinds(log)[-2:] == [("refusal", "warning"), ("refusal", "info")]
        assert source.reads == 3  # the first, the race's, and the one after it, which settles
    finally:
        task.cancel()


async def test_without_a_key_every_poll_reads() -> None:
    source = Polled(base_snapshot())
    watch = StateEvents(EventLog(), payload_from_plc=False, transport="modbus")
    task = asyncio.create_task(watch.watch(source.read, period_s=0))
    try:
        await polls(20)
        assert source.reads >= 9
    finally:
        task.cancel()
