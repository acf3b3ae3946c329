"""How a map spells a signal: the one place that turns map names into (axis, signal).

A map names every signal it carries with one flat name, the profile's contract with the
PLC programmer: ``estop_ok`` (the crane's own), ``forward`` / ``trolley_speed_mps`` (the
trolley's, the names one-axis maps have always used), ``bridge_forward`` (another axis's:
its name, an underscore, the signal). The process image (``gateway.plc.signals``) keeps
the crane's signals as fields and each axis's under ``axes[name]``. This module parses
the first into the second and back, for inputs, outputs and sensors alike, so no other
module spells an axis's signal by name, and an axis is a name in the profile's list.

An axis name is lower-case letters and digits, no underscore: that keeps the split of
``<axis>_<signal>`` unambiguous (``bridge_drive_ready`` is the bridge's ``drive_ready``).
"""

from __future__ import annotations

import functools
import re
from collections import defaultdict
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Literal

from pydantic import BaseModel

from gateway.plc.signals import (
    SATURATING,
    AxisInputs,
    AxisOutputs,
    AxisSensors,
    PlantSensors,
    PlcInputs,
    PlcOutputs,
)

Kind = Literal["inputs", "outputs", "sensors"]
Value = float | int | bool
SignalValues = dict[str, Value]

AxisName = str  # an axis of the profile's list (check_axis_name says which names can be)
TROLLEY: AxisName = "trolley"  # the axis whose signals a map spells without a prefix
AXIS_NAME = re.compile(r"^[a-z][a-z0-9]*$")

_IMAGE: dict[Kind, tuple[type[BaseModel], type[BaseModel]]] = {
    "inputs": (PlcInputs, AxisInputs),
    "outputs": (PlcOutputs, AxisOutputs),
    "sensors": (PlantSensors, AxisSensors),
}
# The trolley's two signals whose one-axis names always carried the axis.
_TROLLEY_SPELLING = {"speed_mps": "trolley_speed_mps", "position_m": "trolley_position_m"}


@dataclass(frozen=True)
class SignalKey:
    """Where a map's signal lives in the process image: ``axis`` None for the crane's own."""

    axis: str | None
    field: str


def crane_fields(kind: Kind) -> tuple[str, ...]:
    """The crane's own signals of ``kind`` (not per axis)."""
    image, _axis = _IMAGE[kind]
    return tuple(name for name in image.model_fields if name != "axes")


def axis_fields(kind: Kind) -> tuple[str, ...]:
    """Every axis's signals of ``kind``, by their generic names."""
    return tuple(_IMAGE[kind][1].model_fields)


def check_axis_name(name: str) -> str:
    """``name`` if it can name an axis; ValueError saying why not."""
    if not AXIS_NAME.match(name):
        raise ValueError(
            f"axis name '{name}': lower-case letters and digits only, starting with a letter"
        )
    return name


@functools.cache
def parse(name: str, kind: Kind) -> SignalKey:
    """The process-image place of map signal ``name``; ValueError for a name no axis has."""
    if name in crane_fields(kind):
        return SignalKey(None, name)
    generic = axis_fields(kind)
    trolley = {_TROLLEY_SPELLING.get(field, field): field for field in generic}
    if name in trolley:
        return SignalKey(TROLLEY, trolley[name])
    for field in sorted(generic, key=len, reverse=True):
        axis = name.removesuffix(f"_{field}")
        if axis != name and AXIS_NAME.match(axis) and axis != TROLLEY:
            return SignalKey(axis, field)
    raise ValueError(
        f"unknown signal '{name}' (the crane's: {', '.join(crane_fields(kind))}; the "
        f"trolley's: {', '.join(trolley)}; another axis's: <axis>_<signal>)"
    )


@functools.cache
def spell(axis: str | None, field: str) -> str:
    """The map name of ``axis``'s signal ``field`` (None: the crane's own)."""
    if axis is None:
        return field
    if axis == TROLLEY:
        return _TROLLEY_SPELLING.get(field, field)
    return f"{axis}_{field}"


@functools.cache
def saturates(name: str) -> bool:
    """Whether map output ``name`` is a report written saturated (``signals.SATURATING``)
    rather than a command refused where it does not fit."""
    try:
        key = parse(name, "outputs")
    except ValueError:
        return False
    return key.field in SATURATING


def axes_of(names: set[str] | list[str] | tuple[str, ...], kind: Kind) -> set[str]:
    """The axes that map signals ``names`` of ``kind`` belong to."""
    return {key.axis for key in (parse(name, kind) for name in names) if key.axis is not None}


def _image(kind: Kind, values: Mapping[str, Value]) -> dict[str, object]:
    crane: dict[str, object] = {}
    axes: dict[str, dict[str, Value]] = defaultdict(dict)
    for name, value in values.items():
        key = parse(name, kind)
        if key.axis is None:
            crane[key.field] = value
        else:
            axes[key.axis][key.field] = value
    crane["axes"] = axes
    return crane


def inputs_from_signals(values: Mapping[str, Value]) -> PlcInputs:
    """Decoded map values as the process image (pydantic's ValidationError if one does not
    fit its field)."""
    return PlcInputs.model_validate(_image("inputs", values))


def outputs_from_signals(values: Mapping[str, Value]) -> PlcOutputs:
    return PlcOutputs.model_validate(_image("outputs", values))


def sensors_from_signals(values: Mapping[str, Value]) -> PlantSensors:
    return PlantSensors.model_validate(_image("sensors", values))


def _signals(kind: Kind, image: PlcInputs | PlcOutputs | PlantSensors) -> SignalValues:
    values: SignalValues = {field: getattr(image, field) for field in crane_fields(kind)}
    fields = axis_fields(kind)
    for axis, signals in image.axes.items():
        for field in fields:
            value = getattr(signals, field)
            if value is not None:  # a signal the image has not got (no swing sensor)
                values[spell(axis, field)] = value
    return values


def signals_of_inputs(inputs: PlcInputs) -> SignalValues:
    """The process image as map values, every axis's under its map name."""
    return _signals("inputs", inputs)


def signals_of_outputs(outputs: PlcOutputs) -> SignalValues:
    return _signals("outputs", outputs)


def signals_of_sensors(sensors: PlantSensors) -> SignalValues:
    return _signals("sensors", sensors)
