"""Which fault latches when several causes come at once: the order of ``FAULT_PRIORITY``.

On a two-axis crane whose drives report "operation enabled", every combination of the
causes a reading can present in one cycle is presented to a supervisor in the same state
(copied before each), and the fault it latches, with its axis, must be the first of them
in the list (two axes with the same cause: the profile's axis order). The time-driven
causes (a heartbeat that stands still, a start that waited too long) are brought to the
cycle in which they would latch alone, and the others presented in that very cycle.
"""

from __future__ import annotations

import copy
import itertools

import pytest

from gateway.codes import FAULT_TEXT, FaultCode
from gateway.control.fault_priority import FAULT_PRIORITY, winning_cause
from gateway.control.state_table import AxisMode
from tests.test_state_table import Crane, gated_two_axis

Cause = tuple[FaultCode, str | None]  # what, and which axis (None: shared)

# How a reading presents each cause at will (the axis moving where the cause needs it).
SIGNALS: dict[Cause, tuple[str, dict[str, object]]] = {
    (FaultCode.ESTOP, None): ("trolley", {"estop_ok": False}),
    (FaultCode.DRIVE_FAULT, "trolley"): ("trolley", {"drive_fault": True}),
    (FaultCode.DRIVE_FAULT, "bridge"): ("bridge", {"drive_fault": True}),
    (FaultCode.DRIVE_NOT_READY, "trolley"): ("trolley", {"drive_ready": False}),
    (FaultCode.DRIVE_NOT_READY, "bridge"): ("bridge", {"drive_ready": False}),
    (FaultCode.DRIVE_DISABLED, "trolley"): ("trolley", {"drive_enabled": False}),
    (FaultCode.DRIVE_DISABLED, "bridge"): ("bridge", {"drive_enabled": False}),
}
AXES = ("trolley", "bridge")  # the profile's order


def expected(causes: list[Cause]) -> Cause:
    """The first in the list; among equal causes, the first axis."""
    return min(causes, key=lambda c: (FAULT_PRIORITY.index(c[0]), AXES.index(c[1] or AXES[0])))


def brink(crane: Crane, cause: FaultCode, stale_heartbeat: bool = False) -> Crane:
    """``crane`` stepped to the last cycle before ``cause`` would latch on its own."""
    for _ in range(500):
        probe = copy.deepcopy(crane)
        probe.heartbeat -= stale_heartbeat
        probe.step()
        if probe.sup.fault is not FaultCode.NONE:
            assert probe.sup.fault is cause
            return crane
        crane.heartbeat -= stale_heartbeat
        crane.step()
    raise AssertionError(f"{cause.name} never came")


def present(crane: Crane, causes: list[Cause], stale_heartbeat: bool = False) -> Crane:
    """One cycle of a copy of ``crane`` with ``causes`` in its reading."""
    crane = copy.deepcopy(crane)
    for cause in causes:
        axis, signals = SIGNALS[cause]
        crane.set(axis, **signals)
    crane.heartbeat -= stale_heartbeat
    crane.step()
    return crane


@pytest.fixture(scope="module")
def profile(tmp_path_factory: pytest.TempPathFactory):
    return gated_two_axis(tmp_path_factory.mktemp("gated"))


@pytest.fixture(scope="module")
def cruising(profile) -> Crane:
    """Both axes cruising."""
    crane = Crane(profile)
    crane.set("bridge", forward=True)
    crane.run(4.0, forward=True)
    assert crane.mode("trolley") is crane.mode("bridge") is AxisMode.MOVING
    return crane


@pytest.fixture(scope="module")
def trolley_waiting(profile) -> Crane:
    """The bridge cruising, the trolley's start one cycle short of its enable time-out."""
    crane = Crane(profile)
    crane.run(4.0, "bridge", forward=True)
    crane.run(0.1, forward=True, drive_enabled=False)
    assert crane.mode("trolley") is AxisMode.ENABLING
    return brink(crane, FaultCode.DRIVE_ENABLE_TIMEOUT)


def test_the_list_is_every_latched_cause_a_reading_can_show() -> None:
    assert len(set(FAULT_PRIORITY)) == len(FAULT_PRIORITY)
    assert all(cause.latched for cause in FAULT_PRIORITY)
    from_outside = {
        FaultCode.CYCLE_RESTARTED,
        FaultCode.INTERNAL,
        FaultCode.CYCLE_STALLED,
        FaultCode.API_LOST,
    }
    assert set(FAULT_PRIORITY) == {c for c in FaultCode if c.latched} - from_outside


def test_the_winner_is_the_first_in_the_list_and_the_first_given_among_equals() -> None:
    assert winning_cause([]) is None
    causes = [(FaultCode.DRIVE_DISABLED, "a"), (FaultCode.DRIVE_FAULT, "b")]
    assert winning_cause(causes) == (FaultCode.DRIVE_FAULT, "b")
    assert winning_cause([*causes, (FaultCode.DRIVE_FAULT, "c")]) == (FaultCode.DRIVE_FAULT, "b")
    assert winning_cause([*causes, (FaultCode.ESTOP, None)]) == (FaultCode.ESTOP, None)


def test_every_combination_of_causes_latches_the_first_in_the_list(cruising: Crane) -> None:
    stale = brink(copy.deepcopy(cruising), FaultCode.PLC_HEARTBEAT, stale_heartbeat=True)
    wrong = []
    for count in range(1, len(SIGNALS) + 1):
        for causes in itertools.combinations(SIGNALS, count):
            for heartbeat in (False, True):
                shown = list(causes) + ([(FaultCode.PLC_HEARTBEAT, None)] if heartbeat else [])
                crane = present(stale if heartbeat else cruising, list(causes), heartbeat)
                latched = (crane.sup.fault, crane.sup.fault_axis)
                if latched != expected(shown):
                    wrong.append((shown, latched))
    assert not wrong, wrong


def test_a_start_that_waited_too_long_against_causes_on_either_axis(
    trolley_waiting: Crane,
) -> None:
    others = [cause for cause in SIGNALS if cause != (FaultCode.DRIVE_DISABLED, "trolley")]
    wrong = []
    for count in range(len(others) + 1):
        for causes in itertools.combinations(others, count):
            shown = [*causes, (FaultCode.DRIVE_ENABLE_TIMEOUT, "trolley")]
            crane = present(trolley_waiting, list(causes))
            latched = (crane.sup.fault, crane.sup.fault_axis)
            if latched != expected(shown):
                wrong.append((shown, latched))
    assert not wrong, wrong


ORDER = [
    ((FaultCode.ESTOP, None), (FaultCode.DRIVE_FAULT, "trolley")),
    ((FaultCode.DRIVE_FAULT, "bridge"), (FaultCode.PLC_HEARTBEAT, None)),
    ((FaultCode.PLC_HEARTBEAT, None), (FaultCode.DRIVE_NOT_READY, "trolley")),
    ((FaultCode.DRIVE_NOT_READY, "bridge"), (FaultCode.DRIVE_DISABLED, "trolley")),
    ((FaultCode.DRIVE_FAULT, "trolley"), (FaultCode.DRIVE_FAULT, "bridge")),
]


@pytest.mark.parametrize(
    ("wider", "narrower"),
    ORDER,
    ids=[f"{w[0].name}@{w[1]}>{n[0].name}@{n[1]}" for w, n in ORDER],
)
def test_the_order_as_specified(cruising: Crane, wider: Cause, narrower: Cause) -> None:
    """The list's order itself, pair by pair, as the supervisor latches it."""
    heartbeat = (FaultCode.PLC_HEARTBEAT, None)
    crane = cruising
    if heartbeat in (wider, narrower):
        crane = brink(copy.deepcopy(crane), FaultCode.PLC_HEARTBEAT, stale_heartbeat=True)
    crane = present(crane, [c for c in (wider, narrower) if c != heartbeat], crane is not cruising)
    assert (crane.sup.fault, crane.sup.fault_axis) == wider


def test_a_narrower_cause_on_the_first_axis_does_not_outrank_a_wider_one_on_the_second(
    trolley_waiting: Crane,
) -> None:
    crane = present(trolley_waiting, [(FaultCode.DRIVE_NOT_READY, "bridge")])
    assert (crane.sup.fault, crane.sup.fault_axis) == (FaultCode.DRIVE_NOT_READY, "bridge")


def test_the_first_latched_fault_stays_whatever_comes_after(cruising: Crane) -> None:
    crane = present(cruising, [(FaultCode.DRIVE_DISABLED, "bridge")])
    crane = present(crane, [(FaultCode.ESTOP, None)])
    crane.sup.fail_internal("ValueError: no table for this rope length")
    crane.sup.latch(FaultCode.CYCLE_RESTARTED, "the process died")
    crane.run(0.1)
    status = crane.sup.status
    assert (status.fault, status.fault_axis) == (FaultCode.DRIVE_DISABLED, "bridge")
    assert status.fault_text == FAULT_TEXT[FaultCode.DRIVE_DISABLED] + " (bridge)"


def test_a_fault_latched_outside_the_reading_keeps_its_detail_against_later_causes(
    profile,
) -> None:
    crane = Crane(profile)
    crane.sup.latch(FaultCode.CYCLE_RESTARTED, "after 0.3 s")
    crane.run(0.1, estop_ok=False)
    assert crane.sup.status.fault is FaultCode.CYCLE_RESTARTED
    assert crane.sup.status.fault_text == FAULT_TEXT[FaultCode.CYCLE_RESTARTED] + ": after 0.3 s"


def test_the_order_reaches_the_plc_as_the_codes_per_axis(cruising: Crane) -> None:
    crane = present(
        cruising, [(FaultCode.DRIVE_NOT_READY, "trolley"), (FaultCode.DRIVE_FAULT, "bridge")]
    )
    axes = crane.sup.status.axes
    assert axes["bridge"].fault is FaultCode.DRIVE_FAULT
    assert axes["trolley"].fault is FaultCode.NONE  # stopped by the bridge's fault
