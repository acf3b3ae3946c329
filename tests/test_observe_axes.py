"""What observes the axes, on a two-axis crane: events, readiness and metrics per axis.

The statuses are a real supervisor's on the two-axis lab profile (bridge on zv-zv), driven
through a refusal, moves of both axes and a drive fault of the bridge, and served in the
snapshot of a real (never started) gateway service on that profile. A one-axis crane's
events, readiness and metrics stay as they were (tests/test_events.py, test_health.py,
test_cycle_record.py), besides the per-axis metric families shown here.
"""

from __future__ import annotations

import multiprocessing
from pathlib import Path

import pytest
from prometheus_client import generate_latest
from prometheus_client.parser import text_string_to_metric_families

from gateway.codes import FaultCode, GatewayState
from gateway.control import shared_block
from gateway.control.cycle_host import CycleProcessStatus
from gateway.control.cycle_record import RecordLayout
from gateway.control.metrics import CycleMetrics
from gateway.control.supervisor import Supervisor, SupervisorStatus
from gateway.events import EventLog
from gateway.health import readiness
from gateway.service import GatewayService, ServiceSnapshot
from gateway.state_events import StateEvents
from tests.api_support import two_axis_profile_copy
from tests.test_cycle_record_axes import MOVES, drive
from tests.test_supervisor_axes import two_axis


@pytest.fixture
def base(tmp_path: Path) -> ServiceSnapshot:
    """A never-started two-axis gateway's snapshot, its process running and link up."""
    snapshot = GatewayService(two_axis_profile_copy(tmp_path, 5020)).snapshot()
    running = CycleProcessStatus(running=True, pid=1, restarts=0, last_exit="", realtime=None)
    return snapshot.model_copy(
        update={
            "process": running,
            "cycle": snapshot.cycle.model_copy(update={"last_cycle_age_s": 0.01}),
            "link": snapshot.link.model_copy(update={"state": "connected"}),
        }
    )


def served(base: ServiceSnapshot, status: SupervisorStatus) -> ServiceSnapshot:
    return base.model_copy(update={"supervisor": status})


def statuses() -> list[SupervisorStatus]:
    return drive(Supervisor(two_axis(), rope_full_scale_m=65.535), MOVES)


def test_a_never_started_two_axis_gateway_shows_both_axes(base: ServiceSnapshot) -> None:
    assert base.axes == ["trolley", "bridge"]
    axes = base.supervisor.axes
    assert {name: axis.method for name, axis in axes.items()} == {
        "trolley": "erl",
        "bridge": "zv-zv",
    }
    assert {axis.state for axis in axes.values()} == {GatewayState.DISABLED}


def test_state_changes_and_refusals_are_each_axis_s_and_a_fault_names_its_axis(
    base: ServiceSnapshot,
) -> None:
    log = EventLog(clock=lambda: 1.0)
    watch = StateEvents(log, payload_from_plc=False, transport="modbus")
    for status in statuses():
        watch.update(served(base, status))
    events = log.since().events
    by_axis = {
        axis: [(e.kind, e.text) for e in events if e.axis == axis and e.kind != "fault"]
        for axis in ("trolley", "bridge")
    }
    for axis, seen in by_axis.items():
        assert all(text.startswith(axis) for _kind, text in seen), seen
    changes = {
        axis: [
            (e.data["previous_state"], e.data["state"])
            for e in events
            if e.axis == axis and e.kind == "state"
        ]
        for axis in ("trolley", "bridge")
    }
    assert ("IDLE", "ACCELERATING") in changes["bridge"]
    assert ("CRUISING", "DECELERATING") in changes["bridge"]
    assert ("state", "bridge slowing down to rest") in by_axis["bridge"]
    assert ("IDLE", "ACCELERATING") in changes["trolley"]
    assert not any(now == "CRUISING" for _before, now in changes["trolley"])  # only 1 s
    refusals = [e for e in events if e.kind == "refusal"]
    assert [(e.severity, e.axis) for e in refusals] == [("warning", "bridge"), ("info", "bridge")]
    assert f"refusal {FaultCode.ROPE_IMPLAUSIBLE.value}: " in refusals[0].text
    [fault] = [e for e in events if e.kind == "fault"]
    assert fault.axis == "bridge" and fault.severity == "alarm"
    assert fault.text == f"fault {FaultCode.DRIVE_FAULT.value}: drive fault (bridge)"
    after = [
        (e.text, e.data["previous_state"])
        for e in events
        if e.seq > fault.seq and e.kind == "state"
    ]
    assert sorted(after) == [
        ("bridge stopped: drive fault (bridge)", "DECELERATING"),
        ("trolley stopped: drive fault (bridge)", "ACCELERATING"),
    ]
    assert all(e.axis is None for e in events if e.kind == "link")


def test_the_reset_of_a_bridge_fault_names_the_bridge(base: ServiceSnapshot) -> None:
    log = EventLog(clock=lambda: 1.0)
    watch = StateEvents(log, payload_from_plc=False, transport="modbus")
    sup = Supervisor(two_axis(), rope_full_scale_m=65.535)
    for status in drive(sup, MOVES):
        watch.update(served(base, status))
    watch.reset_asked("alice")
    sup.request_reset()
    for status in drive(sup, [(0.2, {"bridge_drive_fault": False})]):
        watch.update(served(base, status))
    [reset] = [e for e in log.since().events if e.kind == "reset"]
    assert (reset.who, reset.axis) == ("alice", "bridge")
    assert "(drive fault (bridge))" in reset.text


def test_readiness_names_the_axis_a_latched_fault_came_from(base: ServiceSnapshot) -> None:
    faulted = next(s for s in statuses() if s.fault is FaultCode.DRIVE_FAULT)
    assert faulted.fault_axis == "bridge"
    verdict = readiness(served(base, faulted))
    assert verdict.reasons == [
        f"fault {FaultCode.DRIVE_FAULT.value} latched: drive fault (bridge) (needs a reset); "
        f"present now: code {FaultCode.DRIVE_FAULT.value}: drive fault (bridge)"
    ]


def exposition(metrics: CycleMetrics) -> dict[tuple[str, frozenset[tuple[str, str]]], float]:
    """Every sample served, keyed by name and labels (the parser's, not a label order)."""
    text = generate_latest(metrics.registry).decode()
    return {
        (sample.name, frozenset(sample.labels.items())): sample.value
        for family in text_string_to_metric_families(text)
        for sample in family.samples
    }


def series(name: str, **labels: str) -> tuple[str, frozenset[tuple[str, str]]]:
    return name, frozenset(labels.items())


def test_per_axis_gauges_carry_an_axis_label_one_series_per_axis_of_the_crane() -> None:
    """The cycle process and the gateway lay the slots out from the same axis list."""
    context = multiprocessing.get_context("spawn")
    block = shared_block.allocate(context, RecordLayout(("trolley", "bridge")))
    cycle_side = CycleMetrics(shared_block.metrics_view(block), axes=("trolley", "bridge"))
    two = CycleMetrics(shared_block.metrics_view(block), "rig-2", ("trolley", "bridge"))
    one_block = shared_block.allocate(context, RecordLayout(("trolley",)))
    one = CycleMetrics(shared_block.metrics_view(one_block), "rig-1")
    cycle_side.axis_state.set("trolley", GatewayState.CRUISING)
    cycle_side.axis_state.set("bridge", GatewayState.FAULT)
    cycle_side.axis_fault.set("bridge", FaultCode.DRIVE_FAULT)
    cycle_side.axis_setpoint.set("trolley", -0.176)
    cycle_side.axis_setpoint.set("bridge", 0.12)
    got = exposition(two)
    crane = "rig-2"
    assert got[series("crane_axis_state", crane=crane, axis="trolley")] == 2.0
    assert got[series("crane_axis_state", crane=crane, axis="bridge")] == 5.0
    assert got[series("crane_axis_fault_code", crane=crane, axis="bridge")] == 4.0
    assert got[series("crane_axis_fault_code", crane=crane, axis="trolley")] == 0.0
    setpoint = "crane_axis_setpoint_meters_per_second"
    assert got[series(setpoint, crane=crane, axis="bridge")] == 0.12
    assert got[series(setpoint, crane=crane, axis="trolley")] == -0.176
    unlabelled = ("crane_state", "crane_fault_code", "crane_setpoint_meters_per_second")
    assert not [key for key in got if key[0] in unlabelled], "the axis label on every axis series"
    per_axis = {key for key in exposition(one) if key[0].startswith("crane_axis_")}
    assert per_axis == {
        series(f"crane_axis_{family}", crane="rig-1", axis="trolley")
        for family in (
            "state",
            "fault_code",
            "setpoint_meters_per_second",
            "swing_estimate_degrees",
            "swing_uncertainty_degrees",
        )
    }
    text = generate_latest(two.registry).decode()
    assert {"# TYPE crane_axis_state gauge", "# TYPE crane_axis_fault_code gauge"} <= set(
        text.splitlines()
    )
