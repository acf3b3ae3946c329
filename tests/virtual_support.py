"""Virtual-time rigs for tests: the gateway's cycle against the soft-PLC in one process.

``sim_plant.virtual_rig.VirtualRig`` runs the cycle, the memory link through the profile's
map and the soft-PLC on one simulated clock; these helpers play the operator and measure
the swing from the soft-PLC's recording exactly as the HIL tests do (``transition_swings``
on its CSV), without waiting for anything in wall-clock time. No stall can happen, so a
move is held to CALM_DEG plus only what an earlier move left swinging (the model has no
damping).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from gateway.codes import FaultCode, GatewayState
from gateway.demo.swing_report import TransitionSwing, load_recording, transition_swings
from gateway.plc.signal_names import AxisName
from gateway.profiles import Profile, load_profile
from sim_plant.virtual_rig import VirtualRig
from tests.hil_support import CALM_DEG, plane_swing_deg
from tests.sim_support import LAB_RIG_MODBUS, LAB_RIG_OPCUA, REPO

TRANSPORTS = ("modbus", "opcua")
LAB_RIG = {"modbus": LAB_RIG_MODBUS, "opcua": LAB_RIG_OPCUA}
LAB_RIG_2AXIS = {
    transport: REPO / "plc_profiles" / f"lab-rig-2axis-{transport}.toml" for transport in TRANSPORTS
}


def lab_rig(transport: str, two_axes: bool = False) -> Profile:
    return load_profile((LAB_RIG_2AXIS if two_axes else LAB_RIG)[transport])


def recorded_rig(profile: Profile, directory: Path) -> VirtualRig:
    """A rig whose soft-PLC records to ``directory``/recording.csv."""
    return VirtualRig(profile, record=directory / "recording.csv")


def state(rig: VirtualRig, axis: AxisName | None = None) -> GatewayState:
    status = rig.status
    return status.state if axis is None else status.axes[axis].state


def idle(rig: VirtualRig) -> bool:
    axes = rig.status.axes
    return bool(axes) and all(a.state is GatewayState.IDLE for a in axes.values())


def fault(rig: VirtualRig) -> FaultCode:
    return rig.status.fault


async def press_until_cruising(rig: VirtualRig, *axes: AxisName) -> float:
    """From rest, the buttons released for a few cycles (as an operator's would be), press
    forward on ``axes`` (the trolley if none) until each cruises; the time of the press."""
    axes = axes or ("trolley",)
    await rig.run_until(lambda: idle(rig), 5, "gateway idle")
    await rig.run_for(0.1)
    pressed = rig.time_s
    for axis in axes:
        rig.press("forward", axis)
    for axis in axes:
        await rig.run_until(lambda a=axis: state(rig, a) is GatewayState.CRUISING, 15, axis)
    return pressed


async def recover(rig: VirtualRig) -> None:
    """At rest, no fault, every button and pendant control back at rest."""
    for axis in rig.profile.axis_names:
        for button in ("forward", "reverse", "go_to_target"):
            rig.release(button, axis)
        rig.axis_command("drive_fault_clear", axis)
    for do in ("estop_release", "release_fault_reset", "bypass_off"):
        rig.operate(do)
    rig.operate("speed_reference", fraction=0.0)
    rig.operate("reset")
    rig.request_reset()
    await rig.run_until(lambda: idle(rig), 30, "idle after the reset")


def recording(rig: VirtualRig) -> dict[str, np.ndarray]:
    """The soft-PLC's recording up to now."""
    recorder = rig.recorder
    assert recorder is not None, "a rig made with recorded_rig"
    recorder.flush()
    return load_recording(recorder.path)


def swings(
    rig: VirtualRig, since_s: float, settle_s: float, axis: AxisName = "trolley"
) -> list[TransitionSwing]:
    """The transitions ``axis``'s plane recorded since ``since_s``."""
    rows = transition_swings(recording(rig), [(since_s, "erl")], window_s=settle_s, axis=axis)
    return [row for row in rows if row.start_s >= since_s]


def calm_bound(rig: VirtualRig, rows: list[TransitionSwing], axis: AxisName = "trolley") -> float:
    """CALM_DEG plus the swing already there in the 3 s before the first transition."""
    rows_t = recording(rig)
    t = rows_t["t_s"]
    before = (t >= rows[0].start_s - 3.0) & (t <= rows[0].start_s)
    already = float(plane_swing_deg(rows_t, axis)[before].max()) if before.any() else 0.0
    return CALM_DEG + already


def assert_calm(rig: VirtualRig, rows: list[TransitionSwing], axis: AxisName = "trolley") -> None:
    bound = calm_bound(rig, rows, axis)
    for row in rows:
        assert row.residual_dmp_deg <= bound, (axis, bound, row)
