"""Process images for tests, written with the map's signal names (the profile contract).

``inputs(forward=True, bridge_forward=True, axes=("trolley", "bridge"))`` is the image a
PLC with that map would deliver: every listed axis present at its defaults, the named
signals set; ``gateway.plc.signal_names`` does the parsing, as for a real read.
"""

from __future__ import annotations

from types import SimpleNamespace
from typing import TypeVar

from gateway.plc.signal_names import (
    TROLLEY,
    Value,
    inputs_from_signals,
    outputs_from_signals,
    sensors_from_signals,
    signals_of_inputs,
    signals_of_outputs,
    signals_of_sensors,
    spell,
)
from gateway.plc.signals import (
    AxisInputs,
    AxisOutputs,
    AxisSensors,
    PlantSensors,
    PlcInputs,
    PlcOutputs,
)

ImageT = TypeVar("ImageT", PlcInputs, PlcOutputs, PlantSensors)


def inputs(axes: tuple[str, ...] = (TROLLEY,), **signals: Value) -> PlcInputs:
    base = signals_of_inputs(PlcInputs(axes={axis: AxisInputs() for axis in axes}))
    return inputs_from_signals(base | signals)


def outputs(axes: tuple[str, ...] = (TROLLEY,), **signals: Value) -> PlcOutputs:
    base = signals_of_outputs(PlcOutputs(axes={axis: AxisOutputs() for axis in axes}))
    return outputs_from_signals(base | signals)


def sensors(axes: tuple[str, ...] = (TROLLEY,), **signals: Value) -> PlantSensors:
    base = signals_of_sensors(PlantSensors(axes={axis: AxisSensors() for axis in axes}))
    return sensors_from_signals(base | signals)


def changed(image: ImageT, **signals: Value) -> ImageT:
    """``image`` with the named signals (map names) set, the rest as they were."""
    if isinstance(image, PlcInputs):
        return inputs_from_signals(signals_of_inputs(image) | signals)
    if isinstance(image, PlcOutputs):
        return outputs_from_signals(signals_of_outputs(image) | signals)
    return sensors_from_signals(signals_of_sensors(image) | signals)


def as_map(image: PlcInputs | PlcOutputs | PlantSensors) -> SimpleNamespace:
    """An image as the PLC's map names it (``out.planned_speed_mps``, ``out.bridge_run``)."""
    if isinstance(image, PlcInputs):
        return SimpleNamespace(**signals_of_inputs(image))
    if isinstance(image, PlcOutputs):
        return SimpleNamespace(**signals_of_outputs(image))
    return SimpleNamespace(**signals_of_sensors(image))


def followed(axes: tuple[str, ...], written: PlcOutputs | None) -> dict[str, Value]:
    """Each axis's speed as an ideal drive reads it back one cycle after ``written``: the
    planned speed (0 before anything was written). The gateway compares what it reads with
    its plan (``gateway.control.drive_watch``), so a bench whose trolley never moved would
    be a stalled drive."""
    return {
        spell(axis, "speed_mps"): written.axes[axis].planned_speed_mps if written else 0.0
        for axis in axes
    }
