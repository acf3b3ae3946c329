"""The soft-PLC's process image: what its protocol servers serve and accept.

The plant loop publishes ``inputs`` (what a real PLC would send the gateway) and
``sensors``; the protocol servers store what the gateway writes into ``outputs`` and count
the writes, so the PLC logic can tell a live gateway from a silent one. ``access`` is what
a server's access rule reports about those writes (who owns the outputs, who was refused),
for the operator to see in the soft-PLC's state.

A drive with a state machine of its own (`sim_plant.drive_models`) acts on the words as the
gateway wrote them, constant bits included (a SINAMICS STW1), so a Modbus server also
hands over ``output_words`` (address -> word); and it answers with whole status words
(ZSW1, a Delta 2101H) that no single signal describes, which the server serves from
``input_words`` (address -> word) over what the map encodes there.

The plant's publication can be deferred (``defer``): the soft-PLC ticks every millisecond
and a gateway reads every 20 ms or so, so building the inputs and sensors models after
every tick is mostly work nobody sees (`bench/sim_many.py`). A deferred publication runs
when ``inputs``, ``sensors`` or ``input_words`` is next read or assigned, before anything
else touches them, and reads the plant as the tick that deferred it left it: whoever
reads the image sees exactly what publishing after every tick would have shown, as of
the latest tick, and a value assigned from outside (a test playing the plant) replaces
that publication as it replaced the tick's own.
"""

from __future__ import annotations

from collections.abc import Callable, Collection, Mapping
from typing import TypeVar

from pydantic import BaseModel

from gateway.plc.signal_names import (
    AxisName,
    SignalValues,
    signals_of_inputs,
    signals_of_outputs,
    signals_of_sensors,
)
from gateway.plc.signals import (
    AxisInputs,
    AxisOutputs,
    AxisSensors,
    PlantSensors,
    PlcInputs,
    PlcOutputs,
)
from sim_plant.output_owner import OutputAccess, OutputOwnership

__all__ = ["OutputAccess", "ProcessImage", "map_values", "safe_outputs"]


class ProcessImage:
    """What the servers serve and accept (see the module); ``ownership`` rules the outputs."""

    def __init__(
        self,
        inputs: PlcInputs | None = None,
        outputs: PlcOutputs | None = None,
        sensors: PlantSensors | None = None,
    ) -> None:
        self._inputs = PlcInputs() if inputs is None else inputs
        self.outputs = PlcOutputs() if outputs is None else outputs
        self._sensors = PlantSensors() if sensors is None else sensors
        self.output_writes = 0
        self.access = OutputAccess()
        self.output_words: Mapping[int, int] = {}
        self._input_words: Mapping[int, int] = {}
        self.safe_outs = 0
        self.ownership = OutputOwnership(self.access)
        self._deferred: Callable[[], None] | None = None

    def defer(self, publish: Callable[[], None]) -> None:
        """The plant has moved: ``publish`` (which calls ``publish_plant``) is to run before
        the inputs, sensors or input words are next read or assigned (see the module)."""
        self._deferred = publish

    def publish_plant(
        self, inputs: PlcInputs, sensors: PlantSensors, input_words: Mapping[int, int]
    ) -> None:
        """The plant's publication, all three at once (a deferred one is dropped)."""
        self._deferred = None
        self._inputs, self._sensors, self._input_words = inputs, sensors, input_words

    def publish_deferred(self) -> None:
        """Run a deferred publication now (before the plant is changed from outside)."""
        publish = self._deferred
        if publish is not None:
            self._deferred = None
            publish()

    @property
    def inputs(self) -> PlcInputs:
        if self._deferred is not None:
            self.publish_deferred()
        return self._inputs

    @inputs.setter
    def inputs(self, inputs: PlcInputs) -> None:
        self.publish_deferred()
        self._inputs = inputs

    @property
    def sensors(self) -> PlantSensors:
        if self._deferred is not None:
            self.publish_deferred()
        return self._sensors

    @sensors.setter
    def sensors(self, sensors: PlantSensors) -> None:
        self.publish_deferred()
        self._sensors = sensors

    @property
    def input_words(self) -> Mapping[int, int]:
        if self._deferred is not None:
            self.publish_deferred()
        return self._input_words

    def accept_outputs(self, outputs: PlcOutputs, words: Mapping[int, int] | None = None) -> None:
        """Called by a protocol server when the gateway wrote its outputs (an output block,
        one of a two-axis map's two, or the output nodes; ``words``: every output block's
        registers as last written, where the transport has registers)."""
        self.outputs = outputs
        if words is not None:
            self.output_words = words
        self.output_writes += 1

    def release_owner(self, writer: object) -> None:
        """``writer``'s connection has closed: if it owned the outputs, they go safe."""
        if self.ownership.release(writer):
            self.go_safe()

    def go_safe(self) -> None:
        """The PLC program's own write on losing the outputs' owner (see the module)."""
        self.outputs = safe_outputs(self.outputs)
        self.safe_outs += 1


def safe_outputs(outputs: PlcOutputs) -> PlcOutputs:
    """``outputs`` with every axis's run and fault reset off and its setpoint 0; the rest
    (the heartbeat a new owner must change, the hoist inhibit, the reported state) kept."""
    safe = {"run": False, "fault_reset": False, "frequency_setpoint_hz": 0.0}
    axes = {axis: own.model_copy(update=safe) for axis, own in outputs.axes.items()}
    return outputs.model_copy(update={"axes": axes})


def map_values(
    image: PlcInputs | PlcOutputs | PlantSensors, axes: Collection[AxisName]
) -> SignalValues:
    """``image``'s values by their map names (``gateway.plc.signal_names``), every axis of
    ``axes`` included: one the image has no signals of yet (outputs before the gateway's
    first write) reads as its model's defaults, as a PLC's zeroed memory would, and so does
    a value not there yet (a swing sensor's ``None`` before the plant's first sample): 0."""
    if isinstance(image, PlcInputs):
        values = signals_of_inputs(_with_axes(image, axes, AxisInputs))
    elif isinstance(image, PlcOutputs):
        values = signals_of_outputs(_with_axes(image, axes, AxisOutputs))
    else:
        values = signals_of_sensors(_with_axes(image, axes, AxisSensors))
    return {name: 0.0 if value is None else value for name, value in values.items()}


Image = TypeVar("Image", PlcInputs, PlcOutputs, PlantSensors)


def _with_axes(image: Image, axes: Collection[AxisName], model: type[BaseModel]) -> Image:
    missing = {axis: model() for axis in axes if axis not in image.axes}
    return image.model_copy(update={"axes": image.axes | missing}) if missing else image
