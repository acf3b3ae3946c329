"""The telemetry buffer keeps the cycle's records as they came and decodes each one into
its sample when first read, once (``TelemetryBuffer.append_record``): what is read is what
decoding every record as it came gave, by sequence number, gaps and limits included."""

from __future__ import annotations

from gateway.control.cycle_record import RecordWriter
from gateway.control.supervisor import Supervisor
from gateway.control.telemetry import Sample, TelemetryBuffer
from gateway.plc.link import LinkState
from gateway.profiles import load_profile
from tests.test_cycle_record import COUNTERS, LINK, ONE_AXIS, SAMPLE, ring
from tests.test_cycle_record_axes import ONE_AXIS as ONE_AXIS_PROFILE


def records(count: int) -> list[tuple[int, bytes]]:
    """``count`` records of an idle supervisor, t = 0.02 s apart."""
    status = Supervisor(load_profile(ONE_AXIS_PROFILE)).status
    writer, reader, _ = ring(capacity=2 * count + 2, layout=ONE_AXIS)
    records = RecordWriter(writer, ONE_AXIS)
    for k in range(count):
        sample = SAMPLE.model_copy(update={"t": 0.02 * k})
        records.write(sample.t, sample, status, LinkState.CONNECTED, LINK, COUNTERS)
    found, _next = reader.read_since(0)
    assert [seq for seq, _payload in found] == list(range(count))
    return found


class CountingDecoder:
    def __init__(self) -> None:
        self.decoded: list[int] = []

    def __call__(self, seq: int, payload: bytes) -> Sample:
        self.decoded.append(seq)
        return ONE_AXIS.decode_sample(seq, payload)


def test_records_are_decoded_when_first_read_and_once() -> None:
    found = records(10)
    buffer, decode = TelemetryBuffer(capacity=8), CountingDecoder()
    for seq, payload in found:
        buffer.append_record(seq, payload, decode)
    assert decode.decoded == [] and buffer.next_seq() == 10
    newest = buffer.latest(3)
    assert [s.seq for s in newest] == [7, 8, 9] and decode.decoded == [7, 8, 9]
    assert newest == [ONE_AXIS.decode_sample(seq, payload) for seq, payload in found[7:]]
    later = buffer.since(5)
    assert [s.seq for s in later] == [5, 6, 7, 8, 9]
    assert later[2:] == newest  # the same samples, not decoded again
    assert decode.decoded == [7, 8, 9, 5, 6]
    assert [s.seq for s in buffer.since(0, limit=4)] == [6, 7, 8, 9]  # 0, 1 fell off the ring
    assert buffer.since(10) == []
    assert [s.t for s in buffer.since(0)] == [0.02 * k for k in range(2, 10)]


def test_records_and_samples_share_one_ring() -> None:
    """The cycle process appends samples, the API process records: one buffer serves both."""
    (seq, payload), *_ = records(1)
    buffer = TelemetryBuffer()
    buffer.append_record(seq, payload, ONE_AXIS.decode_sample)
    buffer.append(SAMPLE.model_copy(update={"seq": 1}))
    assert [s.seq for s in buffer.since(0)] == [0, 1]
