"""A crane's Sparkplug B metrics: which there are, their values from a record, and which
changed enough to report.

Every metric a DDATA can carry is in the DBIRTH, with its datatype and an alias (its index
in the list, so the same crane always gets the same aliases and a DDATA names metrics by
alias only, as Sparkplug allows); the host learns the names once per birth. The values
come from ``ServiceSnapshot`` alone, the record REST serves (docs/DESIGN.md section 1).

Report by exception: a number is reported once it has moved by its kind's deadband from
the value last reported (not from the previous sample, so a slow drift is reported too);
a state, a code, a text or a flag on every change.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from pysparkplug import DataType

from gateway.north.sparkplug_config import Deadbands
from gateway.plc.signal_names import AxisName
from gateway.service import ServiceSnapshot

Value = bool | int | float | str | None
Kind = Literal["exact", "speed", "rope", "swing"]

AT_ZERO = 1e-6  # |value| below it: 0, as far as reporting a stop goes

# The DCMD metrics a host may write (booleans: true asks for the command).
STOP, RESET = "Command/Stop", "Command/Reset"


@dataclass(frozen=True)
class MetricSpec:
    name: str
    datatype: DataType
    kind: Kind = "exact"


def metric_specs(axes: list[AxisName]) -> list[MetricSpec]:
    """The crane's metrics in their birth order (the alias of each is its index)."""
    crane = [
        MetricSpec("State", DataType.STRING),
        MetricSpec("State/Code", DataType.INT32),
        MetricSpec("Fault/Code", DataType.INT32),
        MetricSpec("Fault/Text", DataType.STRING),
        MetricSpec("Fault/Axis", DataType.STRING),
        MetricSpec("Refusal/Code", DataType.INT32),
        MetricSpec("Refusal/Text", DataType.STRING),
        MetricSpec("Present/Codes", DataType.STRING),
        MetricSpec("Method", DataType.STRING),
        MetricSpec("RopeLength", DataType.DOUBLE, "rope"),
        MetricSpec("Payload/Id", DataType.INT32),
        MetricSpec("Payload/Name", DataType.STRING),
        MetricSpec("Link/State", DataType.STRING),
        MetricSpec("Cycle/Restarts", DataType.INT32),
        MetricSpec(STOP, DataType.BOOLEAN),
        MetricSpec(RESET, DataType.BOOLEAN),
    ]
    for axis in axes:
        crane += [
            MetricSpec(f"Axes/{axis}/State", DataType.STRING),
            MetricSpec(f"Axes/{axis}/SetpointSpeed", DataType.DOUBLE, "speed"),
            MetricSpec(f"Axes/{axis}/TargetSpeed", DataType.DOUBLE, "speed"),
            MetricSpec(f"Axes/{axis}/Swing", DataType.DOUBLE, "swing"),
            MetricSpec(f"Axes/{axis}/SwingUncertainty", DataType.DOUBLE, "swing"),
        ]
    return crane


def crane_values(snapshot: ServiceSnapshot) -> dict[str, Value]:
    """Every metric's value in ``snapshot`` (units: m/s, m, degrees; None: not known)."""
    status = snapshot.supervisor
    values: dict[str, Value] = {
        "State": status.state.name,
        "State/Code": int(status.state),
        "Fault/Code": int(status.fault),
        "Fault/Text": status.fault_text,
        "Fault/Axis": status.fault_axis or "",
        "Refusal/Code": int(status.refusal),
        "Refusal/Text": status.refusal_text,
        "Present/Codes": ",".join(str(int(cause.code)) for cause in status.present),
        "Method": status.method,
        "RopeLength": status.rope_length_m,
        "Payload/Id": status.payload_id,
        "Payload/Name": status.payload_name,
        "Link/State": snapshot.link.state,
        "Cycle/Restarts": snapshot.process.restarts,
        STOP: False,
        RESET: False,
    }
    for axis in snapshot.axes:
        state = status.axes.get(axis)
        if state is None:  # before the first cycle: the axis has no record yet
            continue
        values[f"Axes/{axis}/State"] = state.state.name
        values[f"Axes/{axis}/SetpointSpeed"] = state.setpoint_mps
        values[f"Axes/{axis}/TargetSpeed"] = state.target_mps
        values[f"Axes/{axis}/Swing"] = state.sway.amplitude_deg
        values[f"Axes/{axis}/SwingUncertainty"] = state.sway.uncertainty_deg
    return values


class ExceptionReport:
    """What a crane last reported, and which of a new record's values to report now."""

    def __init__(self, specs: list[MetricSpec], deadbands: Deadbands) -> None:
        self._kinds = {spec.name: spec.kind for spec in specs}
        self._band = {
            "exact": 0.0,
            "speed": deadbands.speed_mps,
            "rope": deadbands.rope_m,
            "swing": deadbands.swing_deg,
        }
        self._reported: dict[str, Value] = {}

    def born(self, values: dict[str, Value]) -> None:
        """A birth reported every value: the next changes count from these."""
        self._reported = {name: values[name] for name in self._kinds if name in values}

    def changes(self, values: dict[str, Value]) -> dict[str, Value]:
        """The values of ``values`` to report, each now counted as reported."""
        out: dict[str, Value] = {}
        for name, value in values.items():
            kind = self._kinds.get(name)
            if kind is None:
                continue
            if name in self._reported and not self._moved(kind, self._reported[name], value):
                continue
            out[name] = value
            self._reported[name] = value
        return out

    def _moved(self, kind: Kind, old: Value, new: Value) -> bool:
        if kind == "exact" or old is None or new is None:
            return old != new
        assert isinstance(old, int | float) and isinstance(new, int | float)
        if new == old:
            return False
        # a number coming to 0 is reported at once (a stopped trolley reads 0 m/s on the
        # host too, not the 0.004 last reported on the way down); at rest the shaped
        # setpoint may end a rounding error away from 0, hence AT_ZERO
        return abs(new - old) >= self._band[kind] or (abs(new) < AT_ZERO <= abs(old))
