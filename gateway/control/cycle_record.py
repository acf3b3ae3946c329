"""One cycle as a fixed-size record: its telemetry sample, the supervisor's status, the link's
state and counters and the cycle's counters, written by the cycle process every cycle.

A record is the crane's block (``CRANE_FIELDS``: the sample's and the status's crane-wide
numbers, the link, the counters), then one block per travel axis (``AXIS_FIELDS``: what
was written for it, its speed and swing, its status), in the profile's axis order, then the
status texts (``CRANE_TEXTS`` and each axis's ``AXIS_TEXTS``) in a fixed text area, each
cut to its share of bytes (a character split by the cut is dropped when decoding). So the
layout (``RecordLayout``) follows from the crane's axis list, and a further axis is a
further block, written and decoded by the same code. A field that may be None has a
presence bit (in its block's ``present``). The texts change seldom, so the writer encodes
them only when they change; per cycle it packs numbers into a preallocated slot (see
``shared_ring``), nothing else.

After the axis blocks comes the I/O area: one float64 per tag the cycle reads or writes
(``gateway.control.io_image``), ``io_count`` of them, empty on a crane without a PLC map.

The API process decodes every record into a ``Sample`` (its telemetry ring) and the
newest one, when asked, into the whole status (``/api/v1/state``); the one-axis views of
both (the trolley's numbers at their top level) are derived there, never stored twice.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

from gateway.codes import FAULT_TEXT, FaultCode, GatewayState
from gateway.control.present_causes import BIT_OF, CAUSE_BITS, PresentCause, codes_of, mask_of
from gateway.control.shared_ring import RingWriter
from gateway.control.supervisor import AxisStatus, SupervisorStatus, crane_status
from gateway.control.sway_state import SOURCES, SwayState
from gateway.control.telemetry import AxisSample, Sample, make_sample
from gateway.plc.link import LinkCounters, LinkState
from gateway.plc.signal_names import AxisName

# utf-8 bytes kept of each text
CRANE_TEXTS = {"fault_text": 384, "payload_name": 128, "last_error": 320}
AXIS_TEXTS = {"refusal_text": 128, "method": 64}
LINK_STATES = tuple(LinkState)

CRANE_FIELDS: tuple[tuple[str, str], ...] = (
    # the sample (t: s since the gateway started)
    ("t", "d"),
    ("rope_length_m", "d"),  # optional
    ("lateness_ms", "d"),
    ("output_delay_ms", "d"),
    # the supervisor's status
    ("fault", "B"),
    ("fault_axis", "B"),  # 0: none, else 1 + its index in the layout's axes
    ("status_rope_length_m", "d"),  # optional
    ("plc_heartbeat_age_s", "d"),
    ("payload_id", "B"),
    ("payload_requested", "B"),
    # the link and the cycle
    ("link_state", "B"),
    ("requests", "Q"),
    ("errors", "Q"),
    ("timeouts", "Q"),
    ("reconnects", "Q"),
    ("cycles", "Q"),
    ("late_cycles", "Q"),
    ("missed_slots", "Q"),
    # the causes present (a mask over present_causes.CAUSE_BITS), each one's since-time
    # and age as of the cycle that wrote the record
    ("present_causes", "H"),
    *((f"cause_since_{bit}", "d") for bit in range(len(CAUSE_BITS))),
    *((f"cause_age_{bit}", "d") for bit in range(len(CAUSE_BITS))),
    ("resets_blocked", "I"),
    ("present", "B"),
)
AXIS_FIELDS: tuple[tuple[str, str], ...] = (
    # the sample's
    ("state", "B"),
    ("fault_code", "B"),
    ("setpoint_mps", "d"),
    ("speed_mps", "d"),  # optional
    ("frequency_setpoint_hz", "d"),
    ("theta1_deg", "d"),  # optional
    ("theta2_deg", "d"),  # optional
    ("dmp_deg", "d"),  # optional
    ("swing_estimate_deg", "d"),
    ("swing_trusted", "B"),
    # the status's (bypass ... target_position_m are the sample's as well)
    ("status_state", "B"),
    ("fault", "B"),
    ("refusal", "B"),
    ("direction", "b"),
    ("status_setpoint_mps", "d"),
    ("target_mps", "d"),
    ("rope_length_used_m", "d"),  # optional
    ("bypass", "B"),
    ("speed_reference", "d"),
    ("positioning", "B"),
    ("target_position_m", "d"),  # optional
    ("v_max_mps", "d"),
    ("present_causes", "H"),  # those of the crane's present causes that are this axis's
    # the sway observer's estimate
    ("sway_hook_deg", "d"),
    ("sway_payload_deg", "d"),
    ("sway_amplitude_deg", "d"),
    ("sway_uncertainty_deg", "d"),
    ("sway_flags", "B"),  # SWAY_FLAGS' bits
    ("sway_source", "B"),  # its index in sway_state.SOURCES
    ("present", "B"),
)
SWAY_FLAGS = ("trusted", "sensor", "known")
CRANE_OPTIONAL = ("rope_length_m", "status_rope_length_m")
AXIS_OPTIONAL = (
    "speed_mps",
    "theta1_deg",
    "theta2_deg",
    "dmp_deg",
    "rope_length_used_m",
    "target_position_m",
)
_NO_CAUSE_TIMES = {
    name: 0.0 for name, _code in CRANE_FIELDS if name.startswith(("cause_since_", "cause_age_"))
}
_CRANE_NAMES = tuple(name for name, _code in CRANE_FIELDS)
_AXIS_NAMES = tuple(name for name, _code in AXIS_FIELDS)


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
    io: tuple[float, ...] = field(default=())  # per I/O tag, as the cycle read or wrote it


def _present(values: dict[str, Any], optional: tuple[str, ...]) -> int:
    """The presence bits of ``values``'s optional fields; a None becomes NaN in place."""
    bits = 0
    for bit, name in enumerate(optional):
        if values[name] is None:
            values[name] = math.nan
        else:
            bits |= 1 << bit
    return bits


def _absent_as_none(values: dict[str, Any], optional: tuple[str, ...]) -> None:
    for bit, name in enumerate(optional):
        if not values["present"] & (1 << bit):
            values[name] = None


class RecordLayout:
    """The record of a crane with travel axes ``axes`` (the profile's order)."""

    def __init__(self, axes: tuple[AxisName, ...], io_count: int = 0) -> None:
        self.axes = axes
        self.io_count = io_count
        self.text_shares = (
            *CRANE_TEXTS.values(),
            *(share for _axis in axes for share in AXIS_TEXTS.values()),
        )
        blocks = "".join(code for _name, code in CRANE_FIELDS) + "".join(
            code for _name, code in AXIS_FIELDS
        ) * len(axes)
        codes = blocks + "d" * io_count + "H" * len(self.text_shares) + f"{sum(self.text_shares)}s"
        self.struct = struct.Struct("<" + codes)
        self._io = struct.Struct("<" + "d" * io_count)
        self._io_offset = struct.calcsize("<" + blocks)
        self._t = struct.Struct("<d")  # the crane block's first field
        # the codes, flags and texts of a record (see ``event_key``): every field that is
        # not a float or a counter, then the text lengths and the text area
        texts = len(blocks) + io_count  # the first text length's index
        self._event_fields = (
            *(index for index, code in enumerate(blocks) if code not in "dQ"),
            *range(texts, texts + len(self.text_shares) + 1),
        )
        self._errors_field = _CRANE_NAMES.index("errors")

    def io_values(self, payload: bytes) -> tuple[float, ...]:
        """A record's I/O area alone."""
        return self._io.unpack_from(payload, self._io_offset)

    def event_key(self, payload: bytes) -> tuple[Any, ...]:
        """What of a record events can be derived from, and cheap to compare: its codes,
        flags, masks and texts (every field that is not a float or a counter) and the
        link's error count. Two records with the same key give the same events
        (``gateway.state_events``): those are built from codes and texts alone, and the
        link's "failing" from its errors."""
        values = self.struct.unpack(payload)
        return (values[self._errors_field], *(values[index] for index in self._event_fields))

    def time_of(self, payload: bytes) -> float:
        """A record's ``t`` alone."""
        value: float = self._t.unpack_from(payload)[0]
        return value

    @property
    def size(self) -> int:
        return self.struct.size

    def _split(self, payload: bytes) -> tuple[dict[str, Any], list[dict[str, Any]], list[str]]:
        """A record's crane block, axis blocks and texts, by field name."""
        values = self.struct.unpack(payload)
        crane = dict(zip(_CRANE_NAMES, values, strict=False))
        at = len(_CRANE_NAMES)
        axes = []
        for _axis in self.axes:
            axes.append(dict(zip(_AXIS_NAMES, values[at : at + len(_AXIS_NAMES)], strict=True)))
            at += len(_AXIS_NAMES)
        at += self.io_count
        lengths, area = values[at:-1], values[-1]
        texts, start = [], 0
        for length in lengths:
            texts.append(area[start : start + length].decode("utf-8", errors="ignore"))
            start += length
        return crane, axes, texts

    def decode_sample(self, seq: int, payload: bytes) -> Sample:
        """The telemetry sample of record ``seq``."""
        crane, axes, _texts = self._split(payload)
        return self._sample(seq, crane, axes)

    def _sample(self, seq: int, crane: dict[str, Any], blocks: list[dict[str, Any]]) -> Sample:
        _absent_as_none(crane, CRANE_OPTIONAL)
        samples = {}
        for name, block in zip(self.axes, blocks, strict=True):
            _absent_as_none(block, AXIS_OPTIONAL)
            samples[name] = AxisSample(
                state=block["state"],
                fault_code=block["fault_code"],
                setpoint_mps=block["setpoint_mps"],
                speed_mps=block["speed_mps"],
                frequency_setpoint_hz=block["frequency_setpoint_hz"],
                theta1_deg=block["theta1_deg"],
                theta2_deg=block["theta2_deg"],
                dmp_deg=block["dmp_deg"],
                bypass=bool(block["bypass"]),
                speed_reference=block["speed_reference"],
                positioning=bool(block["positioning"]),
                target_position_m=block["target_position_m"],
                swing_estimate_deg=block["swing_estimate_deg"],
                swing_trusted=bool(block["swing_trusted"]),
            )
        return make_sample(
            seq,
            crane["t"],
            crane["rope_length_m"],
            crane["lateness_ms"],
            crane["output_delay_ms"],
            samples,
        )

    def _present_causes(
        self, crane: dict[str, Any], blocks: list[dict[str, Any]]
    ) -> tuple[PresentCause, ...]:
        """The crane's present causes, aged as of the cycle that wrote the record."""
        causes = []
        for code in codes_of(crane["present_causes"]):
            bit = 1 << BIT_OF[code]
            axes = tuple(
                name
                for name, block in zip(self.axes, blocks, strict=True)
                if block["present_causes"] & bit
            )
            causes.append(
                PresentCause(
                    code=code,
                    text=FAULT_TEXT[code],
                    axes=axes,
                    since_s=crane[f"cause_since_{BIT_OF[code]}"],
                    age_s=crane[f"cause_age_{BIT_OF[code]}"],
                )
            )
        return tuple(causes)

    def decode(self, seq: int, payload: bytes) -> CycleRecord:
        """Record ``seq`` whole: sample, supervisor status, link and cycle counters."""
        crane, blocks, texts = self._split(payload)
        sample = self._sample(seq, crane, blocks)
        fault_text, payload_name, last_error = texts[: len(CRANE_TEXTS)]
        axes = {}
        for index, (name, block) in enumerate(zip(self.axes, blocks, strict=True)):
            at = len(CRANE_TEXTS) + index * len(AXIS_TEXTS)
            refusal_text, method = texts[at : at + len(AXIS_TEXTS)]
            axes[name] = AxisStatus(
                state=GatewayState(block["status_state"]),
                fault=FaultCode(block["fault"]),
                refusal=FaultCode(block["refusal"]),
                refusal_text=refusal_text,
                direction=block["direction"],
                setpoint_mps=block["status_setpoint_mps"],
                target_mps=block["target_mps"],
                rope_length_used_m=block["rope_length_used_m"],
                method=method,
                bypass=bool(block["bypass"]),
                speed_reference=block["speed_reference"],
                positioning=bool(block["positioning"]),
                target_position_m=block["target_position_m"],
                v_max_mps=block["v_max_mps"],
                sway=_sway(block),
            )
        status = crane_status(
            axes,
            fault=FaultCode(crane["fault"]),
            fault_text=fault_text,
            fault_axis=self.axes[crane["fault_axis"] - 1] if crane["fault_axis"] else None,
            rope_length_m=crane["status_rope_length_m"],
            plc_heartbeat_age_s=crane["plc_heartbeat_age_s"],
            payload_id=crane["payload_id"],
            payload_name=payload_name,
            payload_requested=crane["payload_requested"],
            present=self._present_causes(crane, blocks),
            resets_blocked=crane["resets_blocked"],
        )
        link = LinkCounters(
            requests=crane["requests"],
            errors=crane["errors"],
            timeouts=crane["timeouts"],
            reconnects=crane["reconnects"],
            last_error=last_error,
        )
        counters = CycleCounters(crane["cycles"], crane["late_cycles"], crane["missed_slots"])
        link_state = str(LINK_STATES[crane["link_state"]])
        return CycleRecord(sample, status, link_state, link, counters, self.io_values(payload))


class RecordWriter:
    """Packs one record per cycle into the ring (cycle process)."""

    def __init__(self, ring: RingWriter, layout: RecordLayout) -> None:
        self._ring = ring
        self._layout = layout
        self._texts: tuple[str, ...] = ()
        self._text_fields: list[int | bytes] = []

    @property
    def next_seq(self) -> int:
        return self._ring.head

    def _encode_texts(self, texts: tuple[str, ...]) -> list[int | bytes]:
        if texts != self._texts:
            parts = [
                text.encode("utf-8")[:share]
                for text, share in zip(texts, self._layout.text_shares, strict=True)
            ]
            self._texts = texts
            self._text_fields = [*(len(part) for part in parts), b"".join(parts)]
        return self._text_fields

    def write(
        self,
        t: float,
        sample: Sample,
        status: SupervisorStatus,
        link_state: LinkState,
        link: LinkCounters,
        counters: CycleCounters,
        io: Sequence[float] = (),
    ) -> None:
        """Record ``sample`` (its ``t`` replaced by ``t``) with the status that goes with it
        and the I/O tags' values ``io`` (``io_count`` of them)."""
        axes = self._layout.axes
        crane = {
            "t": t,
            "rope_length_m": sample.rope_length_m,
            "lateness_ms": sample.lateness_ms,
            "output_delay_ms": sample.output_delay_ms,
            "fault": int(status.fault),
            "fault_axis": 0 if status.fault_axis is None else axes.index(status.fault_axis) + 1,
            "status_rope_length_m": status.rope_length_m,
            "plc_heartbeat_age_s": status.plc_heartbeat_age_s,
            "payload_id": status.payload_id,
            "payload_requested": status.payload_requested,
            "link_state": LINK_STATES.index(link_state),
            "requests": link.requests,
            "errors": link.errors,
            "timeouts": link.timeouts,
            "reconnects": link.reconnects,
            "cycles": counters.cycles,
            "late_cycles": counters.late_cycles,
            "missed_slots": counters.missed_slots,
            "present_causes": mask_of(cause.code for cause in status.present),
            "resets_blocked": status.resets_blocked,
        }
        crane.update(_NO_CAUSE_TIMES)
        shift = t - sample.t  # the cycle's time as the gateway's, like t itself
        for cause in status.present:
            crane[f"cause_since_{BIT_OF[cause.code]}"] = cause.since_s + shift
            crane[f"cause_age_{BIT_OF[cause.code]}"] = cause.age_s
        crane["present"] = _present(crane, CRANE_OPTIONAL)
        values: list[Any] = [crane[name] for name in _CRANE_NAMES]
        texts = [status.fault_text, status.payload_name, link.last_error]
        for name in axes:
            on_axis = (
                mask_of(cause.code for cause in status.present if name in cause.axes)
                if status.present
                else 0
            )
            values += _axis_block(sample.axes[name], status.axes[name], on_axis)
            texts += (status.axes[name].refusal_text, status.axes[name].method)
        values += io
        values += self._encode_texts(tuple(texts))
        self._ring.append(*values)


def _sway(block: dict[str, Any]) -> SwayState:
    flags = block["sway_flags"]
    return SwayState(
        hook_deg=block["sway_hook_deg"],
        payload_deg=block["sway_payload_deg"],
        amplitude_deg=block["sway_amplitude_deg"],
        uncertainty_deg=block["sway_uncertainty_deg"],
        source=SOURCES[block["sway_source"]],
        **{name: bool(flags & (1 << bit)) for bit, name in enumerate(SWAY_FLAGS)},
    )


def _axis_block(sample: AxisSample, status: AxisStatus, present_mask: int) -> list[Any]:
    """One axis's block, in AXIS_FIELDS order."""
    sway = status.sway
    block: dict[str, Any] = {
        "state": sample.state,
        "fault_code": sample.fault_code,
        "setpoint_mps": sample.setpoint_mps,
        "speed_mps": sample.speed_mps,
        "frequency_setpoint_hz": sample.frequency_setpoint_hz,
        "theta1_deg": sample.theta1_deg,
        "theta2_deg": sample.theta2_deg,
        "dmp_deg": sample.dmp_deg,
        "swing_estimate_deg": sample.swing_estimate_deg,
        "swing_trusted": sample.swing_trusted,
        "status_state": int(status.state),
        "fault": int(status.fault),
        "refusal": int(status.refusal),
        "direction": status.direction,
        "status_setpoint_mps": status.setpoint_mps,
        "target_mps": status.target_mps,
        "rope_length_used_m": status.rope_length_used_m,
        "bypass": status.bypass,
        "speed_reference": status.speed_reference,
        "positioning": status.positioning,
        "target_position_m": status.target_position_m,
        "v_max_mps": status.v_max_mps,
        "present_causes": present_mask,
        "sway_hook_deg": sway.hook_deg,
        "sway_payload_deg": sway.payload_deg,
        "sway_amplitude_deg": sway.amplitude_deg,
        "sway_uncertainty_deg": sway.uncertainty_deg,
        "sway_flags": sum(1 << bit for bit, name in enumerate(SWAY_FLAGS) if getattr(sway, name)),
        "sway_source": SOURCES.index(sway.source),
    }
    block["present"] = _present(block, AXIS_OPTIONAL)
    return [block[name] for name in _AXIS_NAMES]
