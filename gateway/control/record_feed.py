"""The API process's side of the record ring: samples into the telemetry buffer, and the
newest record for /api/v1/state.

``pump`` copies whatever the cycle wrote since the last call into the ``TelemetryBuffer``
the REST routes and streams read (as records: each is decoded when first read); the cycle
host calls it every cycle time, and every read of the newest record calls it first, so the
telemetry is never behind the status a client was just shown. A pump that runs late (the
API process was busy) finds the records still in the ring and catches up; only a stall
longer than the ring loses the oldest, which the buffer's readers then see as a gap in
the sequence numbers.

It also follows each I/O tag's value from record to record (``io_changes``): the time
of the last cycle that read or wrote a value different from the one before, for
``GET /api/v1/io``'s "last change", kept here so the cycle process keeps no history.
"""

from __future__ import annotations

import math
import threading
from typing import Any

from gateway.control.cycle_record import CycleRecord, RecordLayout
from gateway.control.shared_ring import RingReader
from gateway.control.telemetry import TelemetryBuffer


class RecordFeed:
    def __init__(
        self, reader: RingReader, layout: RecordLayout, telemetry: TelemetryBuffer
    ) -> None:
        self._reader = reader
        self._layout = layout
        self._telemetry = telemetry
        self._lock = threading.Lock()
        self._next = reader.head()
        self._newest: tuple[int, bytes] | None = None
        self._decoded: CycleRecord | None = None
        self._io_last = [math.nan] * layout.io_count
        self._io_changed: list[float | None] = [None] * layout.io_count

    def written(self) -> int:
        """Records the cycle has written so far (not all of them pumped yet)."""
        return self._reader.head()

    def pump(self) -> None:
        with self._lock:
            records, self._next = self._reader.read_since(self._next)
            for seq, payload in records:
                self._telemetry.append_record(seq, payload, self._layout.decode_sample)
                if self._io_last:
                    self._follow_io(payload)
            if records:
                self._newest = records[-1]
                self._decoded = None

    def _follow_io(self, payload: bytes) -> None:
        last, changed = self._io_last, self._io_changed
        t: float | None = None
        for index, value in enumerate(self._layout.io_values(payload)):
            before = last[index]
            if value != before and not (math.isnan(value) and math.isnan(before)):
                if t is None:
                    t = self._layout.time_of(payload)
                last[index] = value
                changed[index] = t

    def io_changes(self) -> list[float | None]:
        """Per I/O tag, the ``t`` of the last record whose value changed (None: never)."""
        self.pump()
        with self._lock:
            return list(self._io_changed)

    def newest_time(self) -> float | None:
        """The newest record's ``t`` alone (None before the first cycle): what the host's
        watch asks every 20 ms per crane, without decoding the whole record for it."""
        self.pump()
        with self._lock:
            return None if self._newest is None else self._layout.time_of(self._newest[1])

    def newest_event_key(self) -> tuple[int, float, tuple[Any, ...]] | None:
        """The newest record's sequence number, ``t`` and event key
        (``RecordLayout.event_key``), without decoding it (None before the first cycle)."""
        self.pump()
        with self._lock:
            if self._newest is None:
                return None
            seq, payload = self._newest
            return seq, self._layout.time_of(payload), self._layout.event_key(payload)

    def newest(self) -> CycleRecord | None:
        """The newest record, decoded whole (None before the first cycle)."""
        self.pump()
        with self._lock:
            if self._decoded is None and self._newest is not None:
                self._decoded = self._layout.decode(*self._newest)
            return self._decoded
