"""Hardware-in-the-loop rigs: the soft-PLC in its own process, the gateway in this one."""

from __future__ import annotations

import contextlib
import math
import time
from pathlib import Path

import numpy as np

from gateway.codes import FaultCode, GatewayState
from gateway.demo.runner import RECORDER_FLUSH_S, DemoPlan, DemoRig, play, stalls_during
from gateway.demo.swing_report import TransitionSwing, load_recording, transition_swings
from gateway.plc.signal_names import AxisName
from tests.sim_support import wait_until

CALM_DEG = 0.01  # docs/DESIGN.md section 8: residual with the realistic drive


def recorded_until(record: Path) -> float:
    """Simulated time of the last complete row of a soft-PLC recording (-inf: none yet)."""
    with record.open("rb") as handle:
        handle.seek(max(0, record.stat().st_size - 4096))
        lines = handle.read().split(b"\n")[:-1]  # the last piece: "" or a row being written
    for line in reversed(lines):
        with contextlib.suppress(ValueError):
            return float(line.split(b",", 1)[0])
    return -math.inf


def measure_recorded(
    rig: DemoRig, labels: list[tuple[float, str]], settle_s: float, axis: AxisName = "trolley"
) -> list[TransitionSwing]:
    """``gateway.demo.runner.measure``, without its fixed RECORDER_FLUSH_S sleep: it waits
    only until the recording holds the rows up to the simulator's time now (crane-sim
    writes them in 2 s batches), then measures the same rows (or more) as after the sleep,
    in ``axis``'s plane."""
    now = float(rig.sim.state()["time_s"])
    wait_until(
        lambda: recorded_until(rig.record) >= now, RECORDER_FLUSH_S + 5.0, "the rows recorded"
    )
    return transition_swings(load_recording(rig.record), labels, window_s=settle_s, axis=axis)


def state(rig: DemoRig) -> GatewayState:
    return rig.service.snapshot().supervisor.state


def fault(rig: DemoRig) -> FaultCode:
    return rig.service.snapshot().supervisor.fault


def idle(rig: DemoRig) -> bool:
    return state(rig) is GatewayState.IDLE


def describe(rig: DemoRig) -> str:
    status, sim = rig.service.snapshot().supervisor, rig.sim.state()
    return (
        f"gateway {status.state.name}, fault {status.fault_text}, refusal {status.refusal_text}; "
        f"sim inputs {sim['inputs']}, watchdog tripped {sim['watchdog_tripped']}, "
        f"sim stalls {sim['stalls'][-5:]}, link {rig.service.snapshot().link}"
    )


def press_until_cruising(rig: DemoRig) -> None:
    wait_until(lambda: idle(rig), 30, "gateway idle")
    time.sleep(0.1)  # buttons released for a few cycles first, as an operator's would be
    rig.sim.operate("press_forward")
    try:
        wait_until(lambda: state(rig) is GatewayState.CRUISING, 15, "cruising")
    except AssertionError as error:
        raise AssertionError(f"{error} ({describe(rig)})") from None


def recover(rig: DemoRig) -> None:
    """Leave the rig at rest with no fault, the buttons released and the pendant's
    controls (reset request, go to target, bypass, speed reference) back to their rest."""
    releases = ("release_forward", "release_reverse", "estop_release", "drive_fault_clear")
    pendant = ("release_fault_reset", "release_go_to_target", "bypass_off")
    for do in releases + pendant:
        rig.sim.operate(do)
    rig.sim.operate("speed_reference", fraction=0.0)
    rig.sim.operate("reset")
    rig.service.request_reset()
    wait_until(lambda: idle(rig), 30, "gateway idle after reset")


def calm_bound(
    rig: DemoRig, since_seq: int, rows: list[TransitionSwing], axis: AxisName = "trolley"
) -> tuple[float, str]:
    """CALM_DEG, plus what the stalls measured during the transitions can explain.

    This machine's host preempts its vCPUs: even a bare busy-wait loop wakes 5-20 ms late
    now and then (bench/cycle.py measures it next to the gateway), and either process can
    stall for tens of ms. Each stall measured during a transition, by the gateway (cycle
    lateness) or by the simulator (running behind the wall clock), adds the swing it can
    leave (``Stalls.swing_allowance_deg``), for the payload on the hook as ``axis`` swings
    it (its acceleration limit and equivalent rope length: a shorter l_v swings further for
    the same stall); a clean run is held to CALM_DEG.
    """
    payload_id = rig.service.snapshot().supervisor.payload_id
    payload = rig.service.profile.payload(payload_id, axis)
    table = payload.table("erl") if payload is not None else None
    assert payload is not None and table is not None, "no erl table for the payload on the hook"
    l_v = table.lookup(rig.sim.state()["inputs"]["rope_length_m"]).l_v
    stalls = stalls_during(rig.service, rig.sim, since_seq, rows)
    extra = stalls.swing_allowance_deg(payload.crane.a_max, l_v)
    # The model has no damping: swing left by an earlier move is still there and adds.
    recording = load_recording(rig.record)
    t = recording["t_s"]
    before = (t >= rows[0].start_s - 3.0) & (t <= rows[0].start_s)
    dmp = plane_swing_deg(recording, axis)
    already = float(dmp[before].max()) if before.any() else 0.0
    why = f"{stalls.describe()}: {extra:.4f} deg allowed on top, {already:.4f} deg swinging before"
    return CALM_DEG + extra + already, why


def calm_erl_move(rig: DemoRig, settle_s: float) -> tuple[list[TransitionSwing], str]:
    """A press-cruise(2 s)-release shaped by erl, each transition's residual held to
    ``calm_bound``; its rows and what the bound allowed, for the caller's own checks."""
    plan = DemoPlan(methods=("erl",), cruise_s=2.0, settle_s=settle_s)
    seq = rig.service.telemetry.next_seq()
    rows = measure_recorded(rig, play(plan, rig.sim, rig.service), plan.settle_s)
    bound, why = calm_bound(rig, seq, rows)
    assert [r.kind for r in rows] == ["accelerate", "decelerate"]
    for row in rows:
        assert row.residual_dmp_deg <= bound, (why, row)
    return rows, why


def plane_swing_deg(recording: dict[str, np.ndarray], axis: AxisName) -> np.ndarray:
    """|theta1 + theta2| of the payload in ``axis``'s plane, in degrees, per recorded row."""
    plane = "" if axis == "trolley" else f"{axis}_"
    return np.degrees(np.abs(recording[f"{plane}theta1_rad"] + recording[f"{plane}theta2_rad"]))
