"""Telemetry: one sample per control cycle, kept in a ring buffer.

The control cycle appends (a few hundred nanoseconds, under a lock it holds only for the
append); readers (REST, the live stream, the dashboard) copy what they need by sequence
number. Nothing in here can make the cycle wait for a slow client.
"""

from __future__ import annotations

import itertools
import threading
from collections import deque
from collections.abc import Callable

from pydantic import BaseModel, ConfigDict

RING_CAPACITY = 3000  # 60 s at the default 20 ms cycle: what the dashboard backfills on open


class AxisSample(BaseModel):
    """One travel axis in one control cycle: what was written for it, its speed and swing."""

    model_config = ConfigDict(frozen=True)

    state: int
    fault_code: int
    setpoint_mps: float
    speed_mps: float | None  # null when the PLC was not read
    frequency_setpoint_hz: float
    theta1_deg: float | None = None  # the axis's plane, where the PLC has the sensors
    theta2_deg: float | None = None
    dmp_deg: float | None = None
    bypass: bool = False  # anti-sway bypass in effect
    speed_reference: float = 1.0  # fraction of v_max in effect
    positioning: bool = False
    target_position_m: float | None = None  # the positioning target, null when not positioning
    # the sway observer's swing envelope in this plane, and whether a correction may act on it
    swing_estimate_deg: float = 0.0
    swing_trusted: bool = False


# The one-axis view: the trolley's numbers at the top level of a sample, under the names
# one-axis clients have always read (``axes`` has every axis, the trolley included).
ONE_AXIS_VIEW = {name: name for name in AxisSample.model_fields} | {
    "speed_mps": "trolley_speed_mps"
}


class Sample(BaseModel):
    """One control cycle as seen by the gateway."""

    model_config = ConfigDict(frozen=True)

    seq: int
    t: float  # s since the gateway started
    rope_length_m: float | None
    lateness_ms: float  # how late the cycle started against its slot
    output_delay_ms: float = 0.0  # slot start to the outputs written (lateness + I/O)
    axes: dict[str, AxisSample]
    # the one-axis view (ONE_AXIS_VIEW): the trolley's
    state: int
    fault_code: int
    setpoint_mps: float
    trolley_speed_mps: float | None
    frequency_setpoint_hz: float
    theta1_deg: float | None = None
    theta2_deg: float | None = None
    dmp_deg: float | None = None
    bypass: bool = False
    speed_reference: float = 1.0
    positioning: bool = False
    target_position_m: float | None = None
    swing_estimate_deg: float = 0.0
    swing_trusted: bool = False


def make_sample(
    seq: int,
    t: float,
    rope_length_m: float | None,
    lateness_ms: float,
    output_delay_ms: float,
    axes: dict[str, AxisSample],
) -> Sample:
    """A sample of every axis, with the trolley's numbers in the one-axis view."""
    trolley = axes["trolley"]
    view = {top: getattr(trolley, name) for name, top in ONE_AXIS_VIEW.items()}
    return Sample.model_construct(
        seq=seq,
        t=t,
        rope_length_m=rope_length_m,
        lateness_ms=lateness_ms,
        output_delay_ms=output_delay_ms,
        axes=axes,
        **view,
    )


class _Entry:
    """One sample of the ring, or the record it is decoded from when first read."""

    __slots__ = ("_record", "sample", "seq")

    def __init__(
        self, seq: int, sample: Sample | None, record: tuple[bytes, RecordDecoder] | None
    ) -> None:
        self.seq = seq
        self.sample = sample
        self._record = record

    def get(self) -> Sample:
        if self.sample is None:
            assert self._record is not None
            payload, decode = self._record
            self.sample, self._record = decode(self.seq, payload), None
        return self.sample


RecordDecoder = Callable[[int, bytes], Sample]


class TelemetryBuffer:
    """Thread-safe ring of recent samples.

    A record the cycle wrote is kept as it came (``append_record``) and decoded into its
    ``Sample`` when first read, once: an idle gateway's samples are mostly never read (a
    dashboard open, a stream, a download read them), and decoding each one as it came
    was most of what a site's API process did per crane (`bench/site_cost.py`).
    """

    def __init__(self, capacity: int = RING_CAPACITY) -> None:
        self._entries: deque[_Entry] = deque(maxlen=capacity)
        self._lock = threading.Lock()
        self._next_seq = 0

    def next_seq(self) -> int:
        return self._next_seq

    def append(self, sample: Sample) -> None:
        with self._lock:
            self._entries.append(_Entry(sample.seq, sample, None))
            self._next_seq = sample.seq + 1

    def append_record(self, seq: int, payload: bytes, decode: RecordDecoder) -> None:
        """Sample ``seq``, still as the record ``payload`` that ``decode`` turns into it."""
        with self._lock:
            self._entries.append(_Entry(seq, None, (payload, decode)))
            self._next_seq = seq + 1

    def since(self, seq: int, limit: int = 1000) -> list[Sample]:
        """Samples with sequence number >= ``seq``, oldest first (at most ``limit``)."""
        with self._lock:
            if not self._entries or self._entries[-1].seq < seq:
                return []
            first = self._entries[0].seq
            start = max(seq - first, 0, len(self._entries) - limit)
            return [entry.get() for entry in itertools.islice(self._entries, start, None)]

    def latest(self, count: int) -> list[Sample]:
        with self._lock:
            start = max(len(self._entries) - count, 0)
            return [entry.get() for entry in itertools.islice(self._entries, start, None)]
