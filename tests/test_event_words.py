"""Events in the operator's words, with the machine-readable fields beside them.

Driven through ``StateEvents`` (the path every derived event takes) with a never-started
service's snapshot changed field by field as a running cycle changes it: a move forward
and one in reverse, a fault in the middle of a move, a crane of two axes.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from gateway.codes import FAULT_TEXT, FaultCode, GatewayState
from gateway.events import EventLog
from gateway.service import ServiceSnapshot
from gateway.state_events import StateEvents
from tests.api_support import offline_service
from tests.test_events import changed

S = GatewayState


def moves(base: ServiceSnapshot, direction: int) -> list[ServiceSnapshot]:
    idle = changed(base, link="connected", state=S.IDLE)
    phases = (S.ACCELERATING, S.CRUISING, S.DECELERATING)
    moving = [changed(idle, state=state, direction=direction) for state in phases]
    return [*moving, idle]


def states(log: EventLog) -> list[tuple[str, dict[str, Any]]]:
    return [(e.text, e.data) for e in log.since().events if e.kind == "state"]


def test_a_move_reads_as_sentences_and_keeps_its_states_as_data(tmp_path: Path) -> None:
    base = offline_service(tmp_path).snapshot()
    idle = changed(base, link="connected", state=S.IDLE)
    log = EventLog(clock=lambda: 0.0)
    watch = StateEvents(log, payload_from_plc=False, transport="modbus")
    for snapshot in [idle, *moves(base, 1), *moves(base, -1)]:
        watch.update(snapshot)
    got = states(log)
    assert [text for text, _ in got] == [
        "trolley ready, at rest",
        "trolley accelerating forward",
        "trolley moving forward at cruise speed",
        "trolley slowing down to rest",
        "trolley at rest",
        "trolley accelerating in reverse",
        "trolley moving in reverse at cruise speed",
        "trolley slowing down to rest",
        "trolley at rest",
    ]
    assert got[1][1] == {"state": "ACCELERATING", "previous_state": "IDLE", "direction": 1}
    assert got[5][1] == {"state": "ACCELERATING", "previous_state": "IDLE", "direction": -1}
    assert got[0][1]["previous_state"] is None  # the first snapshot: no state before it


def test_a_fault_in_a_move_says_why_it_stopped(tmp_path: Path) -> None:
    base = offline_service(tmp_path).snapshot()
    log = EventLog(clock=lambda: 0.0)
    watch = StateEvents(log, payload_from_plc=False, transport="opcua")
    cruising = changed(base, link="connected", state=S.CRUISING, direction=1)
    lost = {"fault": FaultCode.LINK_LOST, "fault_text": FAULT_TEXT[FaultCode.LINK_LOST]}
    for snapshot in [
        cruising,
        changed(cruising, link="disconnected", state=S.FAULT, direction=0, **lost),
        changed(cruising, state=S.STOPPING, direction=1),
    ]:
        watch.update(snapshot)
    texts = [(e.kind, e.text) for e in log.since().events]
    assert ("state", "trolley stopped: PLC link lost") in texts
    assert ("link", "PLC link lost") in texts
    assert texts[-1] == ("state", "trolley stopping")
    fault = next(e for e in log.since().events if e.kind == "fault")
    assert fault.data == {"code": 1}


def test_each_axis_of_a_two_axis_crane_is_named(tmp_path: Path) -> None:
    base = offline_service(tmp_path).snapshot()
    trolley = base.supervisor.axes["trolley"]
    bridge = trolley.model_copy(update={"state": S.ACCELERATING, "direction": -1})
    status = base.supervisor.model_copy(
        update={"axes": {"trolley": trolley.model_copy(update={"state": S.IDLE}), "bridge": bridge}}
    )
    log = EventLog(clock=lambda: 0.0)
    StateEvents(log, payload_from_plc=False, transport="modbus").update(
        base.model_copy(update={"supervisor": status})
    )
    by_axis = {e.axis: e.text for e in log.since().events if e.kind == "state"}
    assert by_axis == {
        "trolley": "trolley ready, at rest",
        "bridge": "bridge accelerating in reverse",
    }
