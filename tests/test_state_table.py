"""The state machine's tables (``gateway.control.state_table``) and the supervisor against them.

Two things are checked. The tables are complete: every (state, event) pair is a row or
explicitly refused, never both, and a refused pair raises. And the supervisor does what
they say: driven cycle by cycle through scripted scenarios and random sequences, each row
it reports taking is a table row, the rows chain from the mode it was in to the mode it
ends in, its gateway states and run bits agree with the modes, each scenario takes the
rows expected of it, and the scenarios between them take every row of both tables.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from gateway.codes import FaultCode, GatewayState
from gateway.control.state_table import (
    AXIS_REFUSED,
    AXIS_TABLE,
    CRANE_REFUSED,
    CRANE_TABLE,
    AxisEvent,
    AxisMode,
    CraneEvent,
    CraneState,
    RefusedTransition,
    axis_row,
    crane_row,
)
from gateway.control.supervisor import Supervisor
from gateway.plc.signal_names import AxisName
from gateway.plc.signals import AxisInputs, AxisOutputs, PlcInputs, PlcOutputs
from gateway.profiles import Profile, load_profile

ROOT = Path(__file__).resolve().parents[1]
LAB = load_profile(ROOT / "plc_profiles" / "lab-rig-modbus.toml")
TWO_AXIS = ROOT / "plc_profiles" / "lab-rig-2axis-modbus.toml"
DT = 0.02

# The two map rows that make each axis's start wait for its drive (register 0 is full:
# the trolley's goes into the bridge's word, whose bits 10 and 11 are free).
_ENABLED_ROWS = {
    '  { signal = "bridge_go_to_target",       address = 40, type = "bit", bit = 9 },': (
        '  { signal = "bridge_drive_enabled",      address = 40, type = "bit", bit = 10 },\n'
        '  { signal = "drive_enabled",             address = 40, type = "bit", bit = 11 },'
    ),
}


def gated_two_axis(directory: Path) -> Profile:
    """The two-axis lab profile whose map carries each drive's "operation enabled"."""
    text = TWO_AXIS.read_text(encoding="utf-8")
    for anchor, row in _ENABLED_ROWS.items():
        assert anchor in text, anchor
        text = text.replace(anchor, f"{anchor}\n{row}")
    path = directory / TWO_AXIS.name
    path.write_text(text, encoding="utf-8")
    profile = load_profile(path)
    assert all(axis.drive_gate.carried for axis in Supervisor(profile).axes.values())
    return profile


def reading(
    heartbeat: int, shared: dict[str, object], axes: dict[str, dict[str, object]]
) -> PlcInputs:
    """The process image from the shared fields and each axis's generic signals: the one
    place these tests spell its layout."""
    return PlcInputs.model_validate(
        {"plc_heartbeat": heartbeat, **shared, "axes": {a: dict(s) for a, s in axes.items()}}
    )


def words(outputs: PlcOutputs, axis: AxisName) -> AxisOutputs:
    return outputs.axes[axis]


MOTION_STATES = {GatewayState.ACCELERATING, GatewayState.CRUISING, GatewayState.DECELERATING}
STATES_OF_MODE = {
    AxisMode.REST: {GatewayState.IDLE, GatewayState.DISABLED},
    AxisMode.ENABLING: {GatewayState.ACCELERATING},
    AxisMode.ENABLING_TO_TARGET: {GatewayState.ACCELERATING},
    AxisMode.MOVING: MOTION_STATES,
    AxisMode.POSITIONING: MOTION_STATES,
    AxisMode.STOPPING: {GatewayState.STOPPING},
    AxisMode.SETTLING: {GatewayState.SETTLING},
}


def check_cycle(
    sup: Supervisor,
    crane_before: CraneState,
    modes_before: dict[AxisName, AxisMode],
    outputs: PlcOutputs,
    had_reading: bool,
) -> None:
    """What the supervisor did in one cycle is what its tables say."""
    chain = sup.crane_transitions
    assert chain and chain[0].state is crane_before
    for step in chain:
        assert crane_row(step.state, step.event).next is step.next
    for a, b in itertools.pairwise(chain):
        assert a.next is b.state
    assert chain[-1].next is sup.crane_state
    caused = any(step.event is CraneEvent.CAUSE for step in chain)
    latched = sup.crane_state is CraneState.LATCHED
    for name, axis in sup.axes.items():
        rows, mode = axis.transitions, modes_before[name]
        for step in rows:
            assert step.mode is mode, (name, rows)
            assert axis_row(step.mode, step.event).next is step.next
            mode = step.next
        assert mode is axis.mode
        for a, b in itertools.pairwise(rows):  # only a completion hands the cycle on
            assert axis_row(a.mode, a.event).then or b.event is AxisEvent.FAULT, rows
        if rows:
            assert not axis_row(rows[-1].mode, rows[-1].event).then, rows
        if caused:
            assert rows and rows[-1].event is AxisEvent.FAULT and axis.mode is AxisMode.REST
        elif latched or not had_reading:
            assert not rows  # nothing may move: the axis only notes its buttons
        else:
            assert rows
        state = sup.status.axes[name].state
        if latched:
            assert state is GatewayState.FAULT
        else:
            assert state in STATES_OF_MODE[axis.mode], (name, axis.mode, state)
        assert words(outputs, name).run == (axis.mode is not AxisMode.REST and not latched)


class Crane:
    """A supervisor fed a reading every DT, each cycle checked against the tables; the
    drives follow the planned speed exactly (positions integrate it)."""

    def __init__(self, profile: Profile, warm: bool = True, **signals: object) -> None:
        self.sup = Supervisor(profile, rope_full_scale_m=65.535)
        self.t = 0.0
        self.heartbeat = 0
        self.shared: dict[str, object] = dict(estop_ok=True, remote_enable=True, rope_length_m=1.0)
        self.axes: dict[str, dict[str, object]] = {
            name: {"drive_ready": True, "position_m": 0.0} for name in profile.axis_names
        }
        self.history: dict[AxisName, list[str]] = {name: [] for name in profile.axis_names}
        self.crane_history: list[str] = []
        self.set(**signals)
        if warm:
            self.run(0.04)  # the buttons seen released: a start needs that first

    def set(self, axis: str = "trolley", **signals: object) -> None:
        for key, value in signals.items():
            target = self.axes[axis] if key in AxisInputs.model_fields else self.shared
            target[key] = value

    def step(self, with_reading: bool = True) -> PlcOutputs:
        sup = self.sup
        crane_before = sup.crane_state
        modes = {name: axis.mode for name, axis in sup.axes.items()}
        self.heartbeat += 1
        inputs = reading(self.heartbeat, self.shared, self.axes) if with_reading else None
        out = sup.step(self.t, inputs)
        check_cycle(sup, crane_before, modes, out, with_reading)
        self._note(
            self.crane_history,
            "+".join(f"{s.state.name}.{s.event.name}" for s in sup.crane_transitions),
        )
        for name, axis in sup.axes.items():
            taken = "+".join(f"{s.mode.name}.{s.event.name}" for s in axis.transitions)
            if taken:
                self._note(self.history[name], taken)
            planned = words(out, name).planned_speed_mps
            self.axes[name]["speed_mps"] = planned  # read back a cycle late
            self.axes[name]["position_m"] += planned * DT  # type: ignore[operator]
        self.t += DT
        return out

    @staticmethod
    def _note(history: list[str], taken: str) -> None:
        if not history or history[-1] != taken:
            history.append(taken)

    def run(self, seconds: float, axis: str = "trolley", **signals: object) -> PlcOutputs:
        self.set(axis, **signals)
        out = None
        for _ in range(round(seconds / DT)):
            out = self.step()
        assert out is not None
        return out

    def mode(self, axis: AxisName = "trolley") -> AxisMode:
        return self.sup.axes[axis].mode


# -- the tables ---------------------------------------------------------------------------


def test_every_axis_pair_is_a_row_or_refused_never_both() -> None:
    pairs = set(itertools.product(AxisMode, AxisEvent))
    assert set(AXIS_TABLE) | AXIS_REFUSED == pairs
    assert not set(AXIS_TABLE) & AXIS_REFUSED


def test_every_crane_pair_is_a_row_or_refused_never_both() -> None:
    pairs = set(itertools.product(CraneState, CraneEvent))
    assert set(CRANE_TABLE) | CRANE_REFUSED == pairs
    assert not set(CRANE_TABLE) & CRANE_REFUSED


def test_completions_lead_to_rest_where_no_row_hands_the_cycle_on() -> None:
    completions = [row for row in AXIS_TABLE.values() if row.then]
    assert completions and all(row.next is AxisMode.REST for row in completions)
    assert not any(row.then for (mode, _), row in AXIS_TABLE.items() if mode is AxisMode.REST)


def test_a_fault_takes_every_mode_to_rest() -> None:
    for mode in AxisMode:
        assert axis_row(mode, AxisEvent.FAULT).next is AxisMode.REST


def test_a_refused_pair_raises() -> None:
    with pytest.raises(RefusedTransition, match="ARRIVED in REST"):
        axis_row(AxisMode.REST, AxisEvent.ARRIVED)
    with pytest.raises(RefusedTransition, match="RESET in NORMAL"):
        crane_row(CraneState.NORMAL, CraneEvent.RESET)


# -- scenarios: the rows each one takes, cycle by cycle (repeats folded) ------------------


def press_hold_release(_: Path) -> Crane:
    crane = Crane(LAB)
    crane.run(3.0, forward=True)
    crane.run(4.0, forward=False)
    return crane


def software_stop_then_a_fresh_press(_: Path) -> Crane:
    crane = Crane(LAB)
    crane.run(3.0, forward=True)
    crane.sup.request_stop()
    crane.run(4.0)
    crane.run(0.1, forward=False)
    crane.run(0.1, forward=True)
    return crane


def both_buttons_stop(_: Path) -> Crane:
    crane = Crane(LAB)
    crane.run(3.0, forward=True)
    crane.run(4.0, reverse=True)
    return crane


def refused_starts(_: Path) -> Crane:
    crane = Crane(LAB, rope_length_m=0.0)
    crane.run(0.1, forward=True)
    crane.run(0.1, forward=False, rope_length_m=1.0, remote_enable=False)
    crane.run(0.1, forward=True)
    return crane


def positioning_to_the_target(_: Path) -> Crane:
    crane = Crane(LAB, target_position_m=2.0)
    crane.run(16.0, go_to_target=True)
    assert crane.axes["trolley"]["position_m"] == pytest.approx(2.0, abs=0.005)
    crane.run(2.0, target_position_m=3.0, go_to_target=False)
    crane.run(0.04, go_to_target=True)
    crane.run(3.0, go_to_target=False)
    return crane


def starts_wait_for_the_drive(directory: Path) -> Crane:
    crane = Crane(gated_two_axis(directory), drive_enabled=False, target_position_m=2.0)
    crane.run(0.2, forward=True)
    crane.run(1.0, drive_enabled=True)  # the profile begins
    crane.run(6.0, forward=False)
    crane.run(0.2, drive_enabled=False, go_to_target=True)
    crane.run(1.0, drive_enabled=True)  # the move begins
    crane.run(4.0, go_to_target=False)
    return crane


def held_starts_given_up(directory: Path) -> Crane:
    crane = Crane(gated_two_axis(directory), drive_enabled=False, target_position_m=2.0)
    crane.run(0.2, forward=True)
    crane.run(0.2, forward=False)  # released
    crane.run(0.2, forward=True)
    crane.sup.request_stop()
    crane.run(0.2)  # stopped: the held press needs a fresh one
    crane.run(0.2, forward=False, go_to_target=True)
    crane.run(0.2, go_to_target=False)  # released
    crane.run(0.2, go_to_target=True)
    crane.run(0.2, remote_enable=False)  # stopped
    return crane


def a_fault_in_every_mode(directory: Path) -> Crane:
    """E-stop in each mode of the trolley; each time the reset after it."""
    crane = Crane(gated_two_axis(directory), target_position_m=2.0)
    getting_there: list[Callable[[], object]] = [
        lambda: crane.run(0.1),  # REST
        lambda: crane.run(0.1, drive_enabled=False, forward=True),  # ENABLING
        lambda: crane.run(0.1, drive_enabled=False, go_to_target=True),  # ENABLING_TO_TARGET
        lambda: crane.run(1.0, forward=True),  # MOVING
        lambda: crane.run(1.0, go_to_target=True),  # POSITIONING
        lambda: (crane.run(3.0, forward=True), crane.sup.request_stop(), crane.run(0.1)),
        # the e-stop before left the load swinging: settle damps it
        lambda: (crane.sup.request_settle(crane.t), crane.run(0.1)),
    ]
    for get_there, mode in zip(getting_there, AxisMode, strict=True):
        get_there()
        assert crane.mode() is mode
        crane.run(0.1, estop_ok=False)
        crane.run(0.1, estop_ok=True, forward=False, go_to_target=False, drive_enabled=True)
        crane.sup.request_reset()
        crane.run(0.1)
        assert crane.sup.fault is FaultCode.NONE
    return crane


def settle_after_a_bypassed_move(_: Path) -> Crane:
    """A move under the bypass leaves the load swinging; settle at rest damps it, and a
    second settle is stopped by a press (a fresh press then starts a move)."""
    crane = Crane(LAB)
    crane.run(3.0, forward=True, anti_sway_bypass=True)
    crane.run(3.0, forward=False)
    crane.run(0.1, anti_sway_bypass=False)
    crane.sup.request_settle(crane.t)
    crane.run(5.0)
    assert crane.sup.axes["trolley"].canceller.adopted == 1
    crane.run(3.0, forward=True, anti_sway_bypass=True)
    crane.run(3.0, forward=False)
    crane.run(0.1, anti_sway_bypass=False)
    crane.sup.request_settle(crane.t)
    crane.run(0.6)
    crane.run(3.0, forward=True)
    return crane


def no_link_yet(_: Path) -> Crane:
    crane = Crane(LAB, warm=False)
    crane.step(with_reading=False)
    crane.sup.latch(FaultCode.CYCLE_RESTARTED, "the last process died")
    crane.step(with_reading=False)
    return crane


SCENARIOS: dict[Callable[[Path], Crane], list[str]] = {
    press_hold_release: [
        "REST.PRESS",
        "MOVING.HELD",
        "MOVING.RELEASED",
        "MOVING.ARRIVED+REST.NOTHING",
        "REST.NOTHING",
    ],
    software_stop_then_a_fresh_press: [
        "REST.PRESS",
        "MOVING.HELD",
        "MOVING.STOP",
        "STOPPING.NOTHING",
        "STOPPING.ARRIVED+REST.NOTHING",  # the button still held: no restart
        "REST.NOTHING",
        "REST.PRESS",
        "MOVING.HELD",
    ],
    both_buttons_stop: [
        "REST.PRESS",
        "MOVING.HELD",
        "MOVING.STOP",
        "STOPPING.STOP",
        "STOPPING.ARRIVED+REST.NOTHING",
        "REST.NOTHING",
    ],
    refused_starts: ["REST.REFUSED", "REST.NOTHING", "REST.REFUSED"],
    positioning_to_the_target: [
        "REST.GO",
        "POSITIONING.HELD",
        "POSITIONING.ARRIVED+REST.NOTHING",
        "REST.NOTHING",  # at the target, released, a new target set
        "REST.GO",
        "POSITIONING.HELD",
        "POSITIONING.STOP",
        "STOPPING.NOTHING",
        "STOPPING.ARRIVED+REST.NOTHING",
        "REST.NOTHING",
    ],
    starts_wait_for_the_drive: [
        "REST.PRESS_AWAIT_DRIVE",
        "ENABLING.HELD",
        "ENABLING.DRIVE_ENABLED",
        "MOVING.HELD",
        "MOVING.RELEASED",
        "MOVING.ARRIVED+REST.NOTHING",
        "REST.NOTHING",
        "REST.GO_AWAIT_DRIVE",
        "ENABLING_TO_TARGET.HELD",
        "ENABLING_TO_TARGET.DRIVE_ENABLED",
        "POSITIONING.HELD",
        "POSITIONING.STOP",
        "STOPPING.NOTHING",
        "STOPPING.ARRIVED+REST.NOTHING",
        "REST.NOTHING",
    ],
    held_starts_given_up: [
        "REST.PRESS_AWAIT_DRIVE",
        "ENABLING.HELD",
        "ENABLING.RELEASED+REST.NOTHING",
        "REST.NOTHING",
        "REST.PRESS_AWAIT_DRIVE",
        "ENABLING.HELD",
        "ENABLING.STOP+REST.NOTHING",
        "REST.NOTHING",
        "REST.GO_AWAIT_DRIVE",
        "ENABLING_TO_TARGET.HELD",
        "ENABLING_TO_TARGET.RELEASED+REST.NOTHING",
        "REST.NOTHING",
        "REST.GO_AWAIT_DRIVE",
        "ENABLING_TO_TARGET.HELD",
        "ENABLING_TO_TARGET.STOP+REST.NOTHING",
        "REST.NOTHING",
    ],
    a_fault_in_every_mode: [
        # the e-stop stays open a few cycles: the crane halts every axis again in each
        "REST.FAULT",
        "REST.NOTHING",
        "REST.PRESS_AWAIT_DRIVE",
        "ENABLING.HELD",
        "ENABLING.FAULT",
        "REST.FAULT",
        "REST.NOTHING",
        "REST.GO_AWAIT_DRIVE",
        "ENABLING_TO_TARGET.HELD",
        "ENABLING_TO_TARGET.FAULT",
        "REST.FAULT",
        "REST.NOTHING",
        "REST.PRESS",
        "MOVING.HELD",
        "MOVING.FAULT",
        "REST.FAULT",
        "REST.NOTHING",
        "REST.GO",
        "POSITIONING.HELD",
        "POSITIONING.FAULT",
        "REST.FAULT",
        "REST.NOTHING",
        "REST.PRESS",
        "MOVING.HELD",
        "MOVING.STOP",
        "STOPPING.NOTHING",
        "STOPPING.FAULT",
        "REST.FAULT",
        "REST.NOTHING",
        "REST.SETTLE",
        "SETTLING.NOTHING",
        "SETTLING.FAULT",
        "REST.FAULT",
        "REST.NOTHING",
    ],
    settle_after_a_bypassed_move: [
        "REST.PRESS",
        "MOVING.HELD",
        "MOVING.RELEASED",
        "MOVING.ARRIVED+REST.NOTHING",
        "REST.NOTHING",
        "REST.SETTLE",
        "SETTLING.NOTHING",  # the plan asked for, then running
        "SETTLING.ARRIVED+REST.NOTHING",
        "REST.NOTHING",
        "REST.PRESS",
        "MOVING.HELD",
        "MOVING.RELEASED",
        "MOVING.ARRIVED+REST.NOTHING",
        "REST.NOTHING",
        "REST.SETTLE",
        "SETTLING.NOTHING",
        "SETTLING.STOP",  # the press stops the settle, and needs a fresh press itself
        "STOPPING.ARRIVED+REST.NOTHING",
        "REST.NOTHING",
    ],
    no_link_yet: [],
}


@pytest.mark.parametrize("scenario", list(SCENARIOS), ids=lambda s: s.__name__)
def test_each_scenario_takes_its_rows(scenario: Callable[[Path], Crane], tmp_path: Path) -> None:
    crane = scenario(tmp_path)
    history = crane.history["trolley"]
    while history and history[0] == "REST.NOTHING":  # the buttons seen released at start-up
        history.pop(0)
    assert history == SCENARIOS[scenario]


def test_the_crane_latches_holds_and_clears_by_its_table(tmp_path: Path) -> None:
    crane = a_fault_in_every_mode(tmp_path)
    assert crane.crane_history[:5] == [
        "NORMAL.HEALTHY",
        "NORMAL.CAUSE",
        "LATCHED.CAUSE",  # the e-stop still open: the first cause stays latched
        "LATCHED.HEALTHY",  # every cause gone: waiting for the reset
        "LATCHED.RESET",
    ]
    assert no_link_yet(tmp_path).crane_history == ["NORMAL.NO_LINK_YET", "LATCHED.NO_LINK_YET"]


def test_the_scenarios_take_every_row_of_both_tables(tmp_path: Path) -> None:
    axis_rows: set[str] = set()
    crane_rows: set[str] = set()
    for number, scenario in enumerate(SCENARIOS):
        directory = tmp_path / str(number)
        directory.mkdir()
        crane = scenario(directory)
        for history in crane.history.values():
            axis_rows.update(row for taken in history for row in taken.split("+"))
        crane_rows.update(row for taken in crane.crane_history for row in taken.split("+"))
    assert axis_rows == {f"{mode.name}.{event.name}" for mode, event in AXIS_TABLE}
    assert crane_rows == {f"{state.name}.{event.name}" for state, event in CRANE_TABLE}


# -- random sequences: whatever comes, every cycle is the tables' ---------------------------

_SHARED_CHANGES = st.sampled_from(
    [
        {"estop_ok": False},
        {"estop_ok": True},
        {"remote_enable": False},
        {"remote_enable": True},
        {"rope_length_m": 0.0},
        {"rope_length_m": 1.0},
        {"rope_length_m": 1.2},
        {"fault_reset_request": True},
        {"fault_reset_request": False},
        {"anti_sway_bypass": True},
        {"anti_sway_bypass": False},
        {"payload_id": 9},
        {"payload_id": 0},
        {"settle_request": True},
        {"settle_request": False},
    ]
)
_AXIS_CHANGES = st.fixed_dictionaries(
    {},
    optional={
        "forward": st.booleans(),
        "reverse": st.booleans(),
        "go_to_target": st.booleans(),
        "drive_ready": st.booleans(),
        "drive_fault": st.booleans(),
        "drive_enabled": st.booleans(),
        "speed_reference": st.sampled_from([0.0, 0.5, 1.0, 1.5]),
        "target_position_m": st.sampled_from([0.5, 2.0, 9.0]),
    },
)
_SEGMENT = st.tuples(
    st.integers(1, 60),  # cycles
    st.sampled_from(["trolley", "bridge"]),
    _AXIS_CHANGES,
    st.one_of(st.none(), _SHARED_CHANGES),
    st.sampled_from(["", "", "", "stop", "reset", "silent", "stale"]),
)


@pytest.fixture(scope="module")
def gated(tmp_path_factory: pytest.TempPathFactory) -> Profile:
    return gated_two_axis(tmp_path_factory.mktemp("gated"))


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(segments=st.lists(_SEGMENT, min_size=1, max_size=25))
def test_random_sequences_follow_the_tables(gated: Profile, segments) -> None:
    crane = Crane(gated)
    for cycles, axis, changes, shared, request in segments:
        crane.set(axis, **changes)
        crane.set(**(shared or {}))
        if request == "stop":
            crane.sup.request_stop()
        elif request == "reset":
            crane.sup.request_reset()
        for _ in range(cycles):
            if request == "stale":
                crane.heartbeat -= 1  # the PLC's counter stands still
            crane.step(with_reading=request != "silent")
