"""The process image: every signal exchanged with the PLC, in engineering units.

Both the gateway's PLC links and the soft-PLC's protocol servers translate between these
models and their wire format (registers or OPC UA nodes) through the profile's map. A
crane's signals are of two kinds: those it has once (the e-stop, remote enable, the rope
length, both heartbeats ...) and those every travel axis has of its own (buttons, drive,
speed, setpoint ...). The first are fields here; the second are one model per axis under
``axes``, keyed by the axis's name (the profile's list: "trolley", "bridge" ...), so that
code which handles an axis is written once for all of them. How a map spells a per-axis
signal (``forward``, ``<axis>_forward``) is ``gateway.plc.signal_names``'s business alone.
"""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict, Field

from gateway.codes import GatewayState


class AxisInputs(BaseModel):
    """One travel axis's inputs: its buttons, drive, motion and positioning request."""

    model_config = ConfigDict(extra="forbid")

    forward: bool = False
    reverse: bool = False
    drive_ready: bool = False
    drive_fault: bool = False
    # "Operation enabled" of a drive with a state machine (SINAMICS ZSW1 bit 2): a start
    # holds its profile until it is set. Maps that do not carry it leave it True.
    drive_enabled: bool = True
    speed_mps: float = 0.0
    position_m: float = 0.0
    drive_frequency_hz: float = 0.0
    go_to_target: bool = False  # rising edge: shaped point-to-point move to the target
    speed_reference: float = 0.0  # fraction of v_max; 0 = full (a PLC that writes nothing)
    target_position_m: float = 0.0  # where go_to_target takes the axis
    # A swing sensor's hook angle theta1, rad (a rope-angle sensor or a camera on the
    # trolley), where the map carries one; None where it has none, so an estimator can
    # tell "no sensor" from "hanging still".
    swing_angle_rad: float | None = None


class AxisOutputs(BaseModel):
    """One travel axis's outputs: its drive command and what the gateway reports for it."""

    model_config = ConfigDict(extra="forbid")

    frequency_setpoint_hz: float = 0.0
    run: bool = False
    reverse: bool = False
    fault_reset: bool = False
    anti_sway_active: bool = False
    state: int = int(GatewayState.IDLE)
    planned_speed_mps: float = 0.0
    fault_code: int = 0
    # The gateway's estimate of the axis plane's DMP swing amplitude, deg. A report, not a
    # command: written saturated at what its register or node can hold (``SATURATING``).
    swing_estimate_deg: float = 0.0


# Outputs that report a measure rather than command the drive: a value beyond what the
# map's register or node can hold is written as its full scale (and one that is not a
# number as well), never refused, where a command that does not fit stops the write.
SATURATING = frozenset({"swing_estimate_deg"})


class AxisSensors(BaseModel):
    """One axis's vertical plane as the soft-PLC measures it (evaluation signals)."""

    model_config = ConfigDict(extra="forbid")

    theta1_rad: float = 0.0
    theta2_rad: float = 0.0
    hook_x_m: float = 0.0
    dmp_x_m: float = 0.0


class PlcInputs(BaseModel):
    """What the gateway reads from the PLC each cycle."""

    model_config = ConfigDict(extra="forbid")

    estop_ok: bool = False
    hoist_moving: bool = False
    remote_enable: bool = False
    rope_length_m: float = 0.0
    plc_heartbeat: int = 0
    payload_id: int = 0  # the payload on the hook (0: the profile's [crane]; recipes 1-15)
    fault_reset_request: bool = False  # the pendant's reset: acts on its rising edge
    anti_sway_bypass: bool = False  # plain ramp at a_max instead of the shaped profile
    settle_request: bool = False  # the pendant's settle: acts on its rising edge at rest
    # The PLC's watchdog on the gateway's heartbeat tripped (maps that carry it: the trip
    # is named as such, not folded into the drive's fault bit). Maps without it leave False.
    plc_watchdog_tripped: bool = False
    axes: dict[str, AxisInputs] = Field(default_factory=dict, description="per travel axis")


class PlcOutputs(BaseModel):
    """What the gateway writes to the PLC each cycle."""

    model_config = ConfigDict(extra="forbid")

    hoist_inhibit: bool = False
    heartbeat: int = 0
    # The latching causes present now, one bit per code (``gateway.control.present_causes``
    # CAUSE_BITS), for maps that carry it.
    present_causes: int = 0
    axes: dict[str, AxisOutputs] = Field(default_factory=dict, description="per travel axis")


class PlantSensors(BaseModel):
    """Evaluation signals only the soft-PLC publishes (read-only; real rigs rarely have them)."""

    model_config = ConfigDict(extra="forbid")

    sim_time_s: float = 0.0
    axes: dict[str, AxisSensors] = Field(default_factory=dict, description="per plane")
