"""The memory the gateway and its cycle process share: the metrics, then the record ring.

Allocated once per service by the gateway as a ``RawArray`` of its spawn context: an
anonymous file mapped by both, handed to each cycle process as it is started (so a
restarted process continues the same ring and counters), with no name to clean up and
nothing left behind whichever process dies first.

    0              metrics (METRICS_BYTES: float64 values, see metrics.py)
    METRICS_BYTES  ring head (u64), then RING_CAPACITY records (see shared_ring.py)
"""

from __future__ import annotations

import ctypes
from multiprocessing.context import SpawnContext

from gateway.control.cycle_record import RecordLayout
from gateway.control.metrics import METRICS_BYTES
from gateway.control.shared_ring import RingReader, RingWriter, ring_bytes

Block = ctypes.Array[ctypes.c_uint8]
RING_CAPACITY = 4096  # records: 82 s at 20 ms, longer than any stall of the API process


def allocate(context: SpawnContext, layout: RecordLayout) -> Block:
    """A zeroed block for one service (a ctypes array; pass it to the cycle process)."""
    return context.RawArray(ctypes.c_uint8, METRICS_BYTES + ring_bytes(layout.size, RING_CAPACITY))


def metrics_view(block: Block) -> memoryview:
    return memoryview(block).cast("B")[:METRICS_BYTES]


def ring_writer(block: Block, layout: RecordLayout) -> RingWriter:
    return RingWriter(memoryview(block).cast("B")[METRICS_BYTES:], layout.struct, RING_CAPACITY)


def ring_reader(block: Block, layout: RecordLayout) -> RingReader:
    return RingReader(memoryview(block).cast("B")[METRICS_BYTES:], layout.size, RING_CAPACITY)
