"""What the soft-PLC acts on of the gateway's outputs: values limited as the PLC and drive would.

The output registers and nodes keep what was written, as a PLC's receive area does; the
PLC program limits what it passes on, the way its own range checks and the drive's would:

- **frequency setpoint**: the drive runs at most ``max_frequency_hz`` either way, so a
  setpoint beyond the maximum is the maximum with its sign (655.35 Hz, the top of a 0.01 Hz
  register, is 50 Hz on the lab rig; a negative setpoint is the reverse direction of a
  gateway whose profile says ``direction = "signed"``), and one that is not a number (OPC
  UA carries it as a Double) is 0 Hz. The drive's own clamp alone would have taken NaN for
  full speed: ``min``/``max`` pass a NaN compared last.
- **state**: a code the PLC does not know (``GatewayState``) reads as FAULT, the safe
  reading of a gateway that sends nonsense.

Every travel axis's setpoint and state are limited alike, the setpoint at its own drive's
maximum; the report names each limited value by its map name (``frequency_setpoint_hz``
for the trolley's, ``<axis>_frequency_setpoint_hz`` for another's: ``gateway.plc.signal_names``).

Every write that needed limiting is counted, with its limited values, for the operator API.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

from pydantic import BaseModel, ConfigDict, Field

from gateway.codes import GatewayState
from gateway.plc.signal_names import AxisName, spell
from gateway.plc.signals import AxisOutputs, PlcOutputs

_KNOWN_STATES = frozenset(int(state) for state in GatewayState)


class LimitedValue(BaseModel):
    """One output as the gateway wrote it and as the PLC passed it on."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    signal: str
    written: float | str  # str for a value JSON cannot carry: "nan", "inf", "-inf"
    applied: float


class OutputLimitReport(BaseModel):
    """How many writes the PLC had to limit, and the values of the latest one."""

    model_config = ConfigDict(extra="forbid")

    limited_writes: int = 0
    last: list[LimitedValue] = Field(default_factory=list)


@dataclass(frozen=True)
class OutputLimits:
    """The PLC's range checks on the gateway's outputs: ``max_frequency_hz``, each travel
    axis's drive maximum by axis name."""

    max_frequency_hz: Mapping[AxisName, float]

    def apply(self, outputs: PlcOutputs) -> tuple[PlcOutputs, list[LimitedValue]]:
        """``outputs`` as the PLC acts on them, and what had to be limited (empty: nothing)."""
        report: list[LimitedValue] = []
        axes: dict[AxisName, AxisOutputs] = {}
        for axis, written in outputs.axes.items():
            largest = self.max_frequency_hz.get(axis)
            if largest is None:  # an axis this crane has not: its drive never reads it
                continue
            limited = _limited(written, largest)
            if limited:
                axes[axis] = written.model_copy(update=limited)
                report += [
                    LimitedValue(
                        signal=spell(axis, name),
                        written=_number(getattr(written, name)),
                        applied=value,
                    )
                    for name, value in limited.items()
                ]
        if not report:
            return outputs, []
        return outputs.model_copy(update={"axes": outputs.axes | axes}), report


def _limited(outputs: AxisOutputs, largest: float) -> dict[str, float | int]:
    """The values of one axis's outputs that must be limited, as the PLC passes them on."""
    limited: dict[str, float | int] = {}
    setpoint = outputs.frequency_setpoint_hz
    if not abs(setpoint) <= largest:  # False for NaN as well
        limited["frequency_setpoint_hz"] = (
            0.0 if math.isnan(setpoint) else math.copysign(largest, setpoint)
        )
    if outputs.state not in _KNOWN_STATES:
        limited["state"] = int(GatewayState.FAULT)
    return limited


def _number(value: float) -> float | str:
    """A written value the state's JSON can carry: NaN and infinities become their text."""
    return value if math.isfinite(value) else str(value)
