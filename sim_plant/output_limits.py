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

On a two-axis crane the bridge's setpoint and state (``bridge_frequency_setpoint_hz``,
``bridge_state``) are limited alike, at the bridge drive's maximum.

Every write that needed limiting is counted, with its limited values, for the operator API.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from gateway.axes import AXIS_OUTPUT_SIGNALS, AxisName
from pydantic import BaseModel, ConfigDict, Field

from gateway.codes import GatewayState
from gateway.plc.signals import PlcOutputs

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
    """The PLC's range checks on the gateway's outputs (``bridge_max_frequency_hz``: the
    bridge drive's maximum on a two-axis crane, None on a one-axis crane)."""

    max_frequency_hz: float
    bridge_max_frequency_hz: float | None = None

    def apply(self, outputs: PlcOutputs) -> tuple[PlcOutputs, list[LimitedValue]]:
        """``outputs`` as the PLC acts on them, and what had to be limited (empty: nothing)."""
        limited: dict[str, float | int] = {}
        axes: list[tuple[AxisName, float]] = [("trolley", self.max_frequency_hz)]
        if self.bridge_max_frequency_hz is not None:
            axes.append(("bridge", self.bridge_max_frequency_hz))
        for axis, largest in axes:
            names = AXIS_OUTPUT_SIGNALS[axis]
            setpoint_name, state_name = names["frequency_setpoint_hz"], names["state"]
            setpoint = getattr(outputs, setpoint_name)
            if not abs(setpoint) <= largest:  # False for NaN as well
                limited[setpoint_name] = (
                    0.0 if math.isnan(setpoint) else math.copysign(largest, setpoint)
                )
            if getattr(outputs, state_name) not in _KNOWN_STATES:
                limited[state_name] = int(GatewayState.FAULT)
        if not limited:
            return outputs, []
        report = [
            LimitedValue(signal=name, written=_number(getattr(outputs, name)), applied=value)
            for name, value in limited.items()
        ]
        return outputs.model_copy(update=limited), report


def _number(value: float) -> float | str:
    """A written value the state's JSON can carry: NaN and infinities become their text."""
    return value if math.isfinite(value) else str(value)
