"""Travel axes: the trolley and, on a two-axis profile, the bridge, and their signals.

A bridge crane travels on two axes under one hoist. Each axis has its own drive, buttons,
limits, method and tables; the rope length, the hoist, the e-stop, remote enable, the
reset and both heartbeats are shared (``gateway.plc.signals`` keeps them unprefixed).

The process image is flat: the trolley's signals keep the names every one-axis map has
always used, and the bridge's are the same signals prefixed ``bridge_``. This module is
the one table from an axis's generic signal name (``forward``, ``speed_mps`` ...) to the
process-image field, so the supervisor, the soft-PLC and telemetry address "this axis's
forward button" without knowing which axis it is. Adding an axis is a row in
``AXIS_INPUT_SIGNALS`` / ``AXIS_OUTPUT_SIGNALS`` / ``AXIS_SENSOR_SIGNALS`` and its fields
in ``signals.py``.
"""

from __future__ import annotations

from typing import Any, Literal

from pydantic import BaseModel, ConfigDict

from gateway.plc.signals import PlantSensors, PlcInputs, PlcOutputs

AxisName = Literal["trolley", "bridge"]
AXIS_NAMES: tuple[AxisName, ...] = ("trolley", "bridge")


class AxisInputs(BaseModel):
    """One axis's part of ``PlcInputs``, under generic names."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    forward: bool = False
    reverse: bool = False
    drive_ready: bool = False
    drive_fault: bool = False
    drive_enabled: bool = True
    speed_mps: float = 0.0
    position_m: float = 0.0
    drive_frequency_hz: float = 0.0
    go_to_target: bool = False
    speed_reference: float = 0.0
    target_position_m: float = 0.0


class AxisOutputs(BaseModel):
    """One axis's part of ``PlcOutputs``, under generic names."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    frequency_setpoint_hz: float = 0.0
    run: bool = False
    reverse: bool = False
    fault_reset: bool = False
    anti_sway_active: bool = False
    state: int = 0
    planned_speed_mps: float = 0.0
    fault_code: int = 0


class AxisSensors(BaseModel):
    """One plane's part of ``PlantSensors`` (the soft-PLC's evaluation signals)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    theta1_rad: float = 0.0
    theta2_rad: float = 0.0
    hook_x_m: float = 0.0
    dmp_x_m: float = 0.0


_TROLLEY_NAMES = {"speed_mps": "trolley_speed_mps", "position_m": "trolley_position_m"}


def _signal_names(generic: tuple[str, ...], axis: AxisName) -> dict[str, str]:
    if axis == "trolley":
        return {name: _TROLLEY_NAMES.get(name, name) for name in generic}
    return {name: f"{axis}_{name}" for name in generic}


AXIS_INPUT_SIGNALS: dict[AxisName, dict[str, str]] = {
    axis: _signal_names(tuple(AxisInputs.model_fields), axis) for axis in AXIS_NAMES
}
AXIS_OUTPUT_SIGNALS: dict[AxisName, dict[str, str]] = {
    axis: _signal_names(tuple(AxisOutputs.model_fields), axis) for axis in AXIS_NAMES
}
AXIS_SENSOR_SIGNALS: dict[AxisName, dict[str, str]] = {
    axis: _signal_names(tuple(AxisSensors.model_fields), axis) for axis in AXIS_NAMES
}


def axis_inputs(inputs: PlcInputs, axis: AxisName) -> AxisInputs:
    """``axis``'s buttons, drive and position out of the process image."""
    names = AXIS_INPUT_SIGNALS[axis]
    return AxisInputs.model_construct(
        **{generic: getattr(inputs, field) for generic, field in names.items()}
    )


def axis_sensors(sensors: PlantSensors, axis: AxisName) -> AxisSensors:
    names = AXIS_SENSOR_SIGNALS[axis]
    return AxisSensors.model_construct(
        **{generic: getattr(sensors, field) for generic, field in names.items()}
    )


def output_fields(outputs: AxisOutputs, axis: AxisName) -> dict[str, Any]:
    """``outputs`` as ``PlcOutputs`` keyword arguments for ``axis``."""
    return {
        field: getattr(outputs, generic) for generic, field in AXIS_OUTPUT_SIGNALS[axis].items()
    }


def axis_outputs(outputs: PlcOutputs, axis: AxisName) -> AxisOutputs:
    """What the gateway wrote for ``axis`` (the soft-PLC's side of ``output_fields``)."""
    names = AXIS_OUTPUT_SIGNALS[axis]
    return AxisOutputs.model_construct(
        **{generic: getattr(outputs, field) for generic, field in names.items()}
    )


def _check_signal_tables() -> None:
    """Every mapped name exists in the process image: a typo here would fail at import,
    not as an AttributeError in the middle of a cycle."""
    for table, model in (
        (AXIS_INPUT_SIGNALS, PlcInputs),
        (AXIS_OUTPUT_SIGNALS, PlcOutputs),
        (AXIS_SENSOR_SIGNALS, PlantSensors),
    ):
        for axis, names in table.items():
            missing = [field for field in names.values() if field not in model.model_fields]
            if missing:
                raise AssertionError(f"{axis}: {model.__name__} lacks {missing}")


_check_signal_tables()
