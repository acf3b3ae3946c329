"""One cycle as a fixed-size record: its telemetry sample, the supervisor's status, the link's
state and counters and the cycle's counters, written by the cycle process every cycle.

The layout is one ``struct`` (``FIELDS``): floats, counters, small codes, a presence bit
per field that may be None, and the status texts (fault, refusal, method, payload name,
the link's last error) in a fixed text area, each cut to its share of bytes (a character
split by the cut is dropped when decoding). The texts change
seldom, so the writer encodes them only when they change; per cycle it packs numbers
into a preallocated slot (see ``shared_ring``), nothing else.

The API process decodes every record into a ``Sample`` (its telemetry ring) and the
newest one, when asked, into the whole status (``/api/v1/state``).

Every axis's ``AxisStatus`` is in the record, which axes the crane has and the axis a
latched fault came from. The trolley's status is the top level's (``SupervisorStatus``:
its motion fields are the trolley's), so the record adds only what the top level does not
carry (its own fault code, its v_max); the bridge has a block of numbers of its own and
its refusal text and method in the text area. On a one-axis crane the bridge's block is
a constant, written as zeros.
"""

from __future__ import annotations

import math
import operator
import struct
from collections import namedtuple
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from gateway.axes import AXIS_NAMES
from gateway.codes import FaultCode, GatewayState
from gateway.control.shared_ring import RingWriter
from gateway.control.supervisor import AxisStatus, SupervisorStatus
from gateway.control.telemetry import Sample
from gateway.plc.link import LinkCounters, LinkState

# utf-8 bytes kept of each text, in this order
TEXT_SHARES = {
    "fault_text": 384,
    "refusal_text": 128,
    "method": 64,
    "payload_name": 128,
    "last_error": 320,
    "bridge_refusal_text": 128,
    "bridge_method": 64,
}
OPTIONAL = (
    "trolley_speed_mps",
    "rope_length_m",
    "theta1_deg",
    "theta2_deg",
    "dmp_deg",
    "bridge_state",
    "bridge_fault_code",
    "bridge_setpoint_mps",
    "bridge_speed_mps",
    "bridge_frequency_setpoint_hz",
    "bridge_theta1_deg",
    "bridge_theta2_deg",
    "bridge_dmp_deg",
)
_CODES = ("bridge_state", "bridge_fault_code")  # the optional fields packed as bytes
# (its presence bit, name, what is packed when it is None)
_OPTIONAL_BITS = tuple(
    (1 << bit, name, 0 if name in _CODES else math.nan) for bit, name in enumerate(OPTIONAL)
)
_USED_BIT = 1 << len(OPTIONAL)  # after the sample's optional fields: rope_length_used_m
_BRIDGE_USED_BIT = _USED_BIT << 1  # the bridge's rope_length_used_m
LINK_STATES = tuple(LinkState)
# The bridge's AxisStatus numbers, each field ``bridge_axis_<name>``, in this order.
BRIDGE_AXIS = (
    ("state", "B"),
    ("fault", "B"),
    ("refusal", "B"),
    ("direction", "b"),
    ("setpoint_mps", "d"),
    ("target_mps", "d"),
    ("rope_length_used_m", "d"),  # presence: _BRIDGE_USED_BIT
    ("bypass", "B"),
    ("speed_reference", "d"),
    ("positioning", "B"),
    ("target_position_m", "d"),  # NaN: none
    ("v_max_mps", "d"),
)

FIELDS: tuple[tuple[str, str], ...] = (
    # the sample (t: s since the gateway started)
    ("t", "d"),
    ("setpoint_mps", "d"),
    ("trolley_speed_mps", "d"),
    ("rope_length_m", "d"),
    ("frequency_setpoint_hz", "d"),
    ("lateness_ms", "d"),
    ("output_delay_ms", "d"),
    ("theta1_deg", "d"),
    ("theta2_deg", "d"),
    ("dmp_deg", "d"),
    ("state", "B"),
    ("fault_code", "B"),
    ("bridge_state", "B"),
    ("bridge_fault_code", "B"),
    ("bridge_setpoint_mps", "d"),
    ("bridge_speed_mps", "d"),
    ("bridge_frequency_setpoint_hz", "d"),
    ("bridge_theta1_deg", "d"),
    ("bridge_theta2_deg", "d"),
    ("bridge_dmp_deg", "d"),
    # the supervisor's status
    ("status_state", "B"),
    ("fault", "B"),
    ("refusal", "B"),
    ("direction", "b"),
    ("status_setpoint_mps", "d"),
    ("target_mps", "d"),
    ("status_rope_length_m", "d"),
    ("rope_length_used_m", "d"),
    ("plc_heartbeat_age_s", "d"),
    ("payload_id", "B"),
    ("payload_requested", "B"),
    ("bypass", "B"),
    ("speed_reference", "d"),
    ("positioning", "B"),
    ("target_position_m", "d"),  # NaN: none
    ("axes", "B"),  # bit per AXIS_NAMES entry in the status's axes
    ("fault_axis", "B"),  # 0: none, else 1 + its index in AXIS_NAMES
    ("trolley_axis_fault", "B"),
    ("trolley_axis_v_max_mps", "d"),
    *((f"bridge_axis_{name}", code) for name, code in BRIDGE_AXIS),
    # the link and the cycle
    ("link_state", "B"),
    ("requests", "Q"),
    ("errors", "Q"),
    ("timeouts", "Q"),
    ("reconnects", "Q"),
    ("cycles", "Q"),
    ("late_cycles", "Q"),
    ("missed_slots", "Q"),
    ("present", "I"),  # bit per OPTIONAL field that is not None, then both used bits
    *((f"{name}_bytes", "H") for name in TEXT_SHARES),
    ("texts", f"{sum(TEXT_SHARES.values())}s"),
)
RECORD = struct.Struct("<" + "".join(code for _name, code in FIELDS))
if TYPE_CHECKING:
    # The names are FIELDS's, known only at run time: to mypy a record's fields are Any.
    Fields = Any
else:
    Fields = namedtuple("Fields", [name for name, _code in FIELDS])
# The writer packs a dict in FIELDS order: a namedtuple's keywords cost what their count
# squared does, a third of a write at this many fields.
_IN_ORDER = operator.itemgetter(*(name for name, _code in FIELDS))
_NO_BRIDGE = {f"bridge_axis_{name}": math.nan if code == "d" else 0 for name, code in BRIDGE_AXIS}


@dataclass(frozen=True)
class CycleCounters:
    cycles: int
    late_cycles: int
    missed_slots: int


@dataclass(frozen=True)
class CycleRecord:
    """One decoded record (API process)."""

    sample: Sample
    status: SupervisorStatus
    link_state: str
    link: LinkCounters
    counters: CycleCounters


def _cut(text: str, share: int) -> bytes:
    return text.encode("utf-8")[:share]


class RecordWriter:
    """Packs one record per cycle into the ring (cycle process)."""

    def __init__(self, ring: RingWriter) -> None:
        self._ring = ring
        self._texts: tuple[str, ...] = ()
        self._text_fields: dict[str, int | bytes] = {}

    @property
    def next_seq(self) -> int:
        return self._ring.head

    def _encode_texts(self, texts: tuple[str, ...]) -> dict[str, int | bytes]:
        if texts != self._texts:
            parts = [
                text.encode("utf-8")[:share]
                for text, share in zip(texts, TEXT_SHARES.values(), strict=True)
            ]
            self._texts = texts
            self._text_fields = {
                **{
                    f"{name}_bytes": len(part)
                    for name, part in zip(TEXT_SHARES, parts, strict=True)
                },
                "texts": b"".join(parts),
            }
        return self._text_fields

    def write(
        self,
        t: float,
        sample: Sample,
        status: SupervisorStatus,
        link_state: LinkState,
        link: LinkCounters,
        counters: CycleCounters,
    ) -> None:
        """Record ``sample`` (its ``t`` replaced by ``t``) with the status that goes with it."""
        axes = status.axes
        bridge = axes.get("bridge")
        trolley = axes.get("trolley")
        texts = self._encode_texts(
            (
                status.fault_text,
                status.refusal_text,
                status.method,
                status.payload_name,
                link.last_error,
                bridge.refusal_text if bridge is not None else "",
                bridge.method if bridge is not None else "",
            )
        )
        present = 0
        optional = {}
        for bit, name, absent in _OPTIONAL_BITS:
            value = getattr(sample, name)
            if value is None:
                optional[name] = absent
            else:
                present |= bit
                optional[name] = value
        used = status.rope_length_used_m
        if used is not None:
            present |= _USED_BIT
        if bridge is None:
            bridge_fields = _NO_BRIDGE
        else:
            if bridge.rope_length_used_m is not None:
                present |= _BRIDGE_USED_BIT
            bridge_fields = _bridge_fields(bridge)
        values = dict(
            t=t,
            setpoint_mps=sample.setpoint_mps,
            frequency_setpoint_hz=sample.frequency_setpoint_hz,
            lateness_ms=sample.lateness_ms,
            output_delay_ms=sample.output_delay_ms,
            state=sample.state,
            fault_code=sample.fault_code,
            status_state=int(status.state),
            fault=int(status.fault),
            refusal=int(status.refusal),
            direction=status.direction,
            status_setpoint_mps=status.setpoint_mps,
            target_mps=status.target_mps,
            status_rope_length_m=math.nan if status.rope_length_m is None else status.rope_length_m,
            rope_length_used_m=math.nan if used is None else used,
            plc_heartbeat_age_s=status.plc_heartbeat_age_s,
            payload_id=status.payload_id,
            payload_requested=status.payload_requested,
            bypass=status.bypass,
            speed_reference=status.speed_reference,
            positioning=status.positioning,
            target_position_m=(
                math.nan if status.target_position_m is None else status.target_position_m
            ),
            axes=sum(1 << i for i, name in enumerate(AXIS_NAMES) if name in axes),
            fault_axis=0 if status.fault_axis is None else AXIS_NAMES.index(status.fault_axis) + 1,
            trolley_axis_fault=int(trolley.fault) if trolley is not None else 0,
            trolley_axis_v_max_mps=trolley.v_max_mps if trolley is not None else 0.0,
            **bridge_fields,
            link_state=LINK_STATES.index(link_state),
            requests=link.requests,
            errors=link.errors,
            timeouts=link.timeouts,
            reconnects=link.reconnects,
            cycles=counters.cycles,
            late_cycles=counters.late_cycles,
            missed_slots=counters.missed_slots,
            present=present,
            **optional,
            **texts,
        )
        self._ring.append(*_IN_ORDER(values))


def _none_as_nan(value: float | None) -> float:
    return math.nan if value is None else value


def _bridge_fields(axis: AxisStatus) -> dict[str, float | int | bool]:
    return {
        "bridge_axis_state": int(axis.state),
        "bridge_axis_fault": int(axis.fault),
        "bridge_axis_refusal": int(axis.refusal),
        "bridge_axis_direction": axis.direction,
        "bridge_axis_setpoint_mps": axis.setpoint_mps,
        "bridge_axis_target_mps": axis.target_mps,
        "bridge_axis_rope_length_used_m": _none_as_nan(axis.rope_length_used_m),
        "bridge_axis_bypass": axis.bypass,
        "bridge_axis_speed_reference": axis.speed_reference,
        "bridge_axis_positioning": axis.positioning,
        "bridge_axis_target_position_m": _none_as_nan(axis.target_position_m),
        "bridge_axis_v_max_mps": axis.v_max_mps,
    }


def _texts(fields: Fields) -> dict[str, str]:
    texts = {}
    start = 0
    for name in TEXT_SHARES:
        length = getattr(fields, f"{name}_bytes")
        texts[name] = fields.texts[start : start + length].decode("utf-8", errors="ignore")
        start += length
    return texts


def _nan_as_none(value: float) -> float | None:
    return None if math.isnan(value) else value


def _target(fields: Fields) -> float | None:
    return _nan_as_none(fields.target_position_m)


def _sample(seq: int, fields: Fields) -> Sample:
    return Sample(
        bypass=bool(fields.bypass),
        speed_reference=fields.speed_reference,
        positioning=bool(fields.positioning),
        target_position_m=_target(fields),
        seq=seq,
        t=fields.t,
        state=fields.state,
        fault_code=fields.fault_code,
        setpoint_mps=fields.setpoint_mps,
        frequency_setpoint_hz=fields.frequency_setpoint_hz,
        lateness_ms=fields.lateness_ms,
        output_delay_ms=fields.output_delay_ms,
        **{
            name: getattr(fields, name) if fields.present & (1 << bit) else None
            for bit, name in enumerate(OPTIONAL)
        },
    )


def _trolley(fields: Fields, texts: dict[str, str]) -> AxisStatus:
    """The trolley's status: the top level's motion fields, its own fault code and v_max."""
    return AxisStatus(
        state=GatewayState(fields.status_state),
        fault=FaultCode(fields.trolley_axis_fault),
        refusal=FaultCode(fields.refusal),
        refusal_text=texts["refusal_text"],
        direction=fields.direction,
        setpoint_mps=fields.status_setpoint_mps,
        target_mps=fields.target_mps,
        rope_length_used_m=fields.rope_length_used_m if fields.present & _USED_BIT else None,
        method=texts["method"],
        bypass=bool(fields.bypass),
        speed_reference=fields.speed_reference,
        positioning=bool(fields.positioning),
        target_position_m=_target(fields),
        v_max_mps=fields.trolley_axis_v_max_mps,
    )


def _bridge(fields: Fields, texts: dict[str, str]) -> AxisStatus:
    used = fields.bridge_axis_rope_length_used_m
    return AxisStatus(
        state=GatewayState(fields.bridge_axis_state),
        fault=FaultCode(fields.bridge_axis_fault),
        refusal=FaultCode(fields.bridge_axis_refusal),
        refusal_text=texts["bridge_refusal_text"],
        direction=fields.bridge_axis_direction,
        setpoint_mps=fields.bridge_axis_setpoint_mps,
        target_mps=fields.bridge_axis_target_mps,
        rope_length_used_m=used if fields.present & _BRIDGE_USED_BIT else None,
        method=texts["bridge_method"],
        bypass=bool(fields.bridge_axis_bypass),
        speed_reference=fields.bridge_axis_speed_reference,
        positioning=bool(fields.bridge_axis_positioning),
        target_position_m=_nan_as_none(fields.bridge_axis_target_position_m),
        v_max_mps=fields.bridge_axis_v_max_mps,
    )


def decode_sample(seq: int, payload: bytes) -> Sample:
    """The telemetry sample of record ``seq``."""
    return _sample(seq, Fields._make(RECORD.unpack(payload)))


def decode(seq: int, payload: bytes) -> CycleRecord:
    """Record ``seq`` whole: sample, supervisor status, link and cycle counters."""
    fields = Fields._make(RECORD.unpack(payload))
    texts = _texts(fields)
    trolley = _trolley(fields, texts)
    axes = {"trolley": trolley}
    if fields.axes & (1 << AXIS_NAMES.index("bridge")):
        axes["bridge"] = _bridge(fields, texts)
    status = SupervisorStatus(
        state=trolley.state,
        fault=FaultCode(fields.fault),
        fault_text=texts["fault_text"],
        fault_axis=AXIS_NAMES[fields.fault_axis - 1] if fields.fault_axis else None,
        refusal=trolley.refusal,
        refusal_text=trolley.refusal_text,
        direction=trolley.direction,
        setpoint_mps=trolley.setpoint_mps,
        target_mps=trolley.target_mps,
        rope_length_m=_nan_as_none(fields.status_rope_length_m),
        rope_length_used_m=trolley.rope_length_used_m,
        method=trolley.method,
        plc_heartbeat_age_s=fields.plc_heartbeat_age_s,
        payload_id=fields.payload_id,
        payload_name=texts["payload_name"],
        payload_requested=fields.payload_requested,
        bypass=trolley.bypass,
        speed_reference=trolley.speed_reference,
        positioning=trolley.positioning,
        target_position_m=trolley.target_position_m,
        axes={name: axes[name] for i, name in enumerate(AXIS_NAMES) if fields.axes & (1 << i)},
    )
    link = LinkCounters(
        requests=fields.requests,
        errors=fields.errors,
        timeouts=fields.timeouts,
        reconnects=fields.reconnects,
        last_error=texts["last_error"],
    )
    counters = CycleCounters(fields.cycles, fields.late_cycles, fields.missed_slots)
    link_state = str(LINK_STATES[fields.link_state])
    return CycleRecord(_sample(seq, fields), status, link_state, link, counters)
