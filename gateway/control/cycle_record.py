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
"""

from __future__ import annotations

import math
import struct
from collections import namedtuple
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from gateway.codes import FaultCode, GatewayState
from gateway.control.shared_ring import RingWriter
from gateway.control.supervisor import SupervisorStatus
from gateway.control.telemetry import Sample
from gateway.plc.link import LinkCounters, LinkState

# utf-8 bytes kept of each text, in this order
TEXT_SHARES = {
    "fault_text": 384,
    "refusal_text": 128,
    "method": 64,
    "payload_name": 128,
    "last_error": 320,
}
OPTIONAL = ("trolley_speed_mps", "rope_length_m", "theta1_deg", "theta2_deg", "dmp_deg")
_USED_BIT = 1 << len(OPTIONAL)  # after the sample's optional fields: rope_length_used_m
LINK_STATES = tuple(LinkState)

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
    # the link and the cycle
    ("link_state", "B"),
    ("requests", "Q"),
    ("errors", "Q"),
    ("timeouts", "Q"),
    ("reconnects", "Q"),
    ("cycles", "Q"),
    ("late_cycles", "Q"),
    ("missed_slots", "Q"),
    ("present", "B"),  # bit per OPTIONAL field that is not None, then _USED_BIT
    *((f"{name}_bytes", "H") for name in TEXT_SHARES),
    ("texts", f"{sum(TEXT_SHARES.values())}s"),
)
RECORD = struct.Struct("<" + "".join(code for _name, code in FIELDS))
if TYPE_CHECKING:
    # The names are FIELDS's, known only at run time: to mypy a record's fields are Any.
    Fields = Any
else:
    Fields = namedtuple("Fields", [name for name, _code in FIELDS])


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
        texts = self._encode_texts(
            (
                status.fault_text,
                status.refusal_text,
                status.method,
                status.payload_name,
                link.last_error,
            )
        )
        present = 0
        optional = {}
        for bit, name in enumerate(OPTIONAL):
            value = getattr(sample, name)
            if value is not None:
                present |= 1 << bit
            optional[name] = math.nan if value is None else value
        used = status.rope_length_used_m
        if used is not None:
            present |= _USED_BIT
        fields = Fields(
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
        self._ring.append(*fields)


def _texts(fields: Fields) -> dict[str, str]:
    texts = {}
    start = 0
    for name in TEXT_SHARES:
        length = getattr(fields, f"{name}_bytes")
        texts[name] = fields.texts[start : start + length].decode("utf-8", errors="ignore")
        start += length
    return texts


def _target(fields: Fields) -> float | None:
    return None if math.isnan(fields.target_position_m) else fields.target_position_m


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


def decode_sample(seq: int, payload: bytes) -> Sample:
    """The telemetry sample of record ``seq``."""
    return _sample(seq, Fields._make(RECORD.unpack(payload)))


def decode(seq: int, payload: bytes) -> CycleRecord:
    """Record ``seq`` whole: sample, supervisor status, link and cycle counters."""
    fields = Fields._make(RECORD.unpack(payload))
    texts = _texts(fields)
    status = SupervisorStatus(
        state=GatewayState(fields.status_state),
        fault=FaultCode(fields.fault),
        fault_text=texts["fault_text"],
        refusal=FaultCode(fields.refusal),
        refusal_text=texts["refusal_text"],
        direction=fields.direction,
        setpoint_mps=fields.status_setpoint_mps,
        target_mps=fields.target_mps,
        rope_length_m=(
            None if math.isnan(fields.status_rope_length_m) else fields.status_rope_length_m
        ),
        rope_length_used_m=fields.rope_length_used_m if fields.present & _USED_BIT else None,
        method=texts["method"],
        plc_heartbeat_age_s=fields.plc_heartbeat_age_s,
        payload_id=fields.payload_id,
        payload_name=texts["payload_name"],
        payload_requested=fields.payload_requested,
        bypass=bool(fields.bypass),
        speed_reference=fields.speed_reference,
        positioning=bool(fields.positioning),
        target_position_m=_target(fields),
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
