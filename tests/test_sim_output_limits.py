"""The PLC's range checks on the gateway's outputs, and their report in the soft-PLC's state."""

from __future__ import annotations

import math

import pytest

from gateway.codes import GatewayState
from gateway.plc.signal_names import outputs_from_signals
from sim_plant.output_limits import LimitedValue, OutputLimits
from sim_plant.softplc import SoftPlc
from tests.sim_support import lab_rig

LIMITS = OutputLimits(max_frequency_hz={"trolley": 50.0})


@pytest.mark.parametrize(
    ("written", "applied", "shown"),
    [
        (655.35, 50.0, 655.35),  # the top of a 0.01 Hz register
        (50.01, 50.0, 50.01),
        (-655.35, -50.0, -655.35),  # a signed setpoint keeps its direction
        (math.nan, 0.0, "nan"),  # the drive's clamp alone would run NaN at full speed
        (math.inf, 50.0, "inf"),
        (-math.inf, -50.0, "-inf"),
    ],
)
def test_frequency_is_limited_to_what_the_drive_can_run(
    written: float, applied: float, shown: float | str
) -> None:
    outputs, limited = LIMITS.apply(
        outputs_from_signals({"frequency_setpoint_hz": written, "run": True})
    )
    assert outputs.axes["trolley"].frequency_setpoint_hz == applied and outputs.axes["trolley"].run
    assert limited == [LimitedValue(signal="frequency_setpoint_hz", written=shown, applied=applied)]


def test_an_unknown_state_reads_as_fault() -> None:
    outputs, limited = LIMITS.apply(outputs_from_signals({"state": 99, "heartbeat": 7}))
    assert outputs.axes["trolley"].state == GatewayState.FAULT and outputs.heartbeat == 7
    assert limited == [LimitedValue(signal="state", written=99, applied=5)]


@pytest.mark.parametrize("state", list(GatewayState))
def test_sane_outputs_pass_unchanged(state: GatewayState) -> None:
    written = outputs_from_signals(
        {"frequency_setpoint_hz": 50.0, "state": state, "planned_speed_mps": 0.3}
    )
    outputs, limited = LIMITS.apply(written)
    assert outputs is written and limited == []


def test_the_softplc_limits_each_write_once_and_reports_the_latest() -> None:
    sim = SoftPlc(lab_rig())
    sim.image.accept_outputs(outputs_from_signals({"frequency_setpoint_hz": 655.35, "state": 99}))
    sim.step(0.005)  # five scans of one write: counted once
    report = sim.snapshot().output_limits
    assert report.limited_writes == 1
    assert {v.signal: (v.written, v.applied) for v in report.last} == {
        "frequency_setpoint_hz": (655.35, 50.0),
        "state": (99, 5),
    }
    assert sim.snapshot().outputs["frequency_setpoint_hz"] == 655.35  # registers keep the write
    sim.image.accept_outputs(outputs_from_signals({"frequency_setpoint_hz": 10.0}))
    sim.step(0.001)
    assert sim.snapshot().output_limits.limited_writes == 1  # a sane write adds nothing


def test_a_signed_setpoint_within_the_drive_passes_unchanged() -> None:
    """direction = "signed": a negative setpoint is the reverse direction, not nonsense."""
    outputs, limited = LIMITS.apply(
        outputs_from_signals({"frequency_setpoint_hz": -29.33, "run": True})
    )
    assert outputs.axes["trolley"].frequency_setpoint_hz == -29.33 and limited == []
