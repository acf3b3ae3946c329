"""The process image: every signal exchanged with the PLC, in engineering units.

Both the gateway's PLC links and the soft-PLC's protocol servers translate between these
models and their wire format (registers or OPC UA nodes) through the profile's map, so the
names here are the single vocabulary that maps, tests and telemetry share.
"""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict

from gateway.codes import GatewayState


class PlcInputs(BaseModel):
    """What the gateway reads from the PLC each cycle."""

    model_config = ConfigDict(extra="forbid")

    forward: bool = False
    reverse: bool = False
    estop_ok: bool = False
    drive_ready: bool = False
    drive_fault: bool = False
    hoist_moving: bool = False
    remote_enable: bool = False
    rope_length_m: float = 0.0
    trolley_speed_mps: float = 0.0
    trolley_position_m: float = 0.0
    plc_heartbeat: int = 0
    drive_frequency_hz: float = 0.0
    payload_id: int = 0  # the payload on the hook (0: the profile's [crane]; recipes 1-15)
    fault_reset_request: bool = False  # the pendant's reset: acts on its rising edge
    anti_sway_bypass: bool = False  # plain ramp at a_max instead of the shaped profile
    go_to_target: bool = False  # rising edge: shaped point-to-point move to the target
    speed_reference: float = 0.0  # fraction of v_max; 0 = full (a PLC that writes nothing)
    target_position_m: float = 0.0  # where go_to_target takes the trolley
    # "Operation enabled" of a drive with a state machine (SINAMICS ZSW1 bit 2): a start
    # holds its profile until it is set. Maps that do not carry it leave it True.
    drive_enabled: bool = True
    # The bridge axis of a two-axis profile (``gateway.axes``): the trolley's signals above,
    # prefixed. A one-axis map carries none of them and they keep these defaults.
    bridge_forward: bool = False
    bridge_reverse: bool = False
    bridge_drive_ready: bool = False
    bridge_drive_fault: bool = False
    bridge_drive_enabled: bool = True
    bridge_speed_mps: float = 0.0
    bridge_position_m: float = 0.0
    bridge_drive_frequency_hz: float = 0.0
    bridge_go_to_target: bool = False
    bridge_speed_reference: float = 0.0
    bridge_target_position_m: float = 0.0


class PlcOutputs(BaseModel):
    """What the gateway writes to the PLC each cycle."""

    model_config = ConfigDict(extra="forbid")

    frequency_setpoint_hz: float = 0.0
    run: bool = False
    reverse: bool = False
    fault_reset: bool = False
    hoist_inhibit: bool = False
    anti_sway_active: bool = False
    heartbeat: int = 0
    state: int = int(GatewayState.IDLE)
    planned_speed_mps: float = 0.0
    fault_code: int = 0
    # The bridge axis (``gateway.axes``): its drive, its own state and fault code.
    bridge_frequency_setpoint_hz: float = 0.0
    bridge_run: bool = False
    bridge_reverse: bool = False
    bridge_fault_reset: bool = False
    bridge_anti_sway_active: bool = False
    bridge_state: int = int(GatewayState.IDLE)
    bridge_planned_speed_mps: float = 0.0
    bridge_fault_code: int = 0


class PlantSensors(BaseModel):
    """Evaluation signals only the soft-PLC publishes (read-only; real rigs rarely have them)."""

    model_config = ConfigDict(extra="forbid")

    theta1_rad: float = 0.0
    theta2_rad: float = 0.0
    hook_x_m: float = 0.0
    dmp_x_m: float = 0.0
    sim_time_s: float = 0.0
    # The bridge plane (perpendicular to the trolley's): angles and positions along the bridge.
    bridge_theta1_rad: float = 0.0
    bridge_theta2_rad: float = 0.0
    bridge_hook_x_m: float = 0.0
    bridge_dmp_x_m: float = 0.0


INPUT_SIGNALS: tuple[str, ...] = tuple(PlcInputs.model_fields)
OUTPUT_SIGNALS: tuple[str, ...] = tuple(PlcOutputs.model_fields)
SENSOR_SIGNALS: tuple[str, ...] = tuple(PlantSensors.model_fields)
