"""What crosses from the cycle process to the gateway: records in a shared ring, metrics.

The writer and the reader here share a plain buffer, as the two processes share the
RawArray; what is under test is the layout (every field survives, None stays None, long
texts are cut cleanly) and the ring's rules (order, a lapped reader skips, a torn or
unwritten slot is never taken, a restarted writer continues the sequence).
"""

from __future__ import annotations

import multiprocessing

from prometheus_client import generate_latest

from gateway.codes import FaultCode, GatewayState
from gateway.control import shared_block
from gateway.control.cycle_record import CycleCounters, RecordLayout, RecordWriter
from gateway.control.metrics import CycleMetrics
from gateway.control.shared_ring import HEAD_BYTES, RingReader, RingWriter, ring_bytes
from gateway.control.supervisor import AxisStatus, SupervisorStatus, crane_status
from gateway.control.telemetry import AxisSample, Sample, make_sample
from gateway.plc.link import LinkCounters, LinkState

ONE_AXIS = RecordLayout(("trolley",))
TROLLEY_SAMPLE = AxisSample(
    state=1,
    fault_code=0,
    setpoint_mps=0.1234,
    speed_mps=0.12,
    frequency_setpoint_hz=20.57,
    theta1_deg=-0.5,
    theta2_deg=0.25,
    dmp_deg=-0.25,
    bypass=True,  # the PLC-side controls: written once, from the status
    speed_reference=0.75,
    positioning=True,
    target_position_m=2.5,
)
SAMPLE = make_sample(
    seq=0,
    t=1.25,
    rope_length_m=0.999,
    lateness_ms=0.031,
    output_delay_ms=1.7,
    axes={"trolley": TROLLEY_SAMPLE},
)
TROLLEY_STATUS = AxisStatus(
    state=GatewayState.ACCELERATING,
    fault=FaultCode.NONE,
    refusal=FaultCode.ROPE_JUMP,
    refusal_text="rope length jumped faster than the hoist moves: start refused",
    direction=-1,
    setpoint_mps=-0.1234,
    target_mps=-0.176,
    rope_length_used_m=1.0,
    method="erl",
    bypass=True,
    speed_reference=0.75,
    positioning=True,
    target_position_m=2.5,
    v_max_mps=0.176,
)
STATUS = crane_status(
    {"trolley": TROLLEY_STATUS},
    fault=FaultCode.NONE,
    fault_text="no fault",
    rope_length_m=0.999,
    plc_heartbeat_age_s=0.04,
    payload_id=1,
    payload_name="short beam",
    payload_requested=2,
)
LINK = LinkCounters(requests=7, errors=2, timeouts=1, reconnects=3, last_error="read: timed out")
COUNTERS = CycleCounters(cycles=120, late_cycles=4, missed_slots=9)


def ring(
    capacity: int = 8, layout: RecordLayout = ONE_AXIS
) -> tuple[RingWriter, RingReader, memoryview]:
    buffer = memoryview(bytearray(ring_bytes(layout.size, capacity)))
    writer = RingWriter(buffer, layout.struct, capacity)
    return writer, RingReader(buffer, layout.size, capacity), buffer


def with_trolley(sample: Sample, **changes: object) -> Sample:
    """``sample`` with its trolley's fields changed, the one-axis view following."""
    trolley = sample.axes["trolley"].model_copy(update=changes)
    return make_sample(
        sample.seq,
        sample.t,
        sample.rope_length_m,
        sample.lateness_ms,
        sample.output_delay_ms,
        sample.axes | {"trolley": trolley},
    )


def write(writer: RecordWriter, sample: Sample = SAMPLE, status: SupervisorStatus = STATUS) -> None:
    writer.write(sample.t, sample, status, LinkState.CONNECTED, LINK, COUNTERS)


def test_a_record_carries_every_field_of_the_sample_and_the_status() -> None:
    ring_writer, reader, _ = ring()
    write(RecordWriter(ring_writer, ONE_AXIS))
    [(seq, payload)], _next = reader.read_since(0)
    record = ONE_AXIS.decode(seq, payload)
    assert record.sample == SAMPLE
    assert record.status == STATUS
    assert record.link == LINK and record.link_state == "connected"
    assert record.counters == COUNTERS


def test_none_stays_none_and_long_texts_are_cut_at_a_character() -> None:
    ring_writer, reader, _ = ring()
    sample = with_trolley(SAMPLE, speed_mps=None, theta1_deg=None)
    sample = sample.model_copy(update={"rope_length_m": None})
    detail = "é" * 400  # two bytes each: the fault text's 384-byte share ends mid-character
    trolley = TROLLEY_STATUS.model_copy(update={"rope_length_used_m": None})
    crane = {"rope_length_m": None, "fault_text": detail}
    status = STATUS.model_copy(update={"axes": {"trolley": trolley}, **crane})
    write(RecordWriter(ring_writer, ONE_AXIS), sample, status)
    record = ONE_AXIS.decode(*reader.read_since(0)[0][0])
    assert record.sample == sample
    assert record.status.rope_length_used_m is None and record.status.rope_length_m is None
    assert record.status.axes["trolley"].rope_length_used_m is None
    assert record.status.fault_text == "é" * 192


def test_readers_get_records_in_order_and_skip_what_the_writer_lapped() -> None:
    writer, reader, _ = ring(capacity=8)
    records = RecordWriter(writer, ONE_AXIS)
    for k in range(5):
        write(records, SAMPLE.model_copy(update={"t": float(k)}))
    got, after = reader.read_since(0)
    assert [seq for seq, _ in got] == [0, 1, 2, 3, 4] and after == 5
    for k in range(5, 20):
        write(records, SAMPLE.model_copy(update={"t": float(k)}))
    got, after = reader.read_since(after)  # 15 written since: the oldest are gone
    seqs = [seq for seq, _ in got]
    assert seqs == list(range(13, 20)) and after == 20
    assert [ONE_AXIS.decode(seq, payload).sample.t for seq, payload in got] == [
        float(s) for s in seqs
    ]


def test_a_torn_or_unpublished_slot_is_never_taken() -> None:
    writer, reader, buffer = ring(capacity=8)
    records = RecordWriter(writer, ONE_AXIS)
    write(records)
    write(records)
    slot_size = (len(buffer) - HEAD_BYTES) // 8
    buffer[HEAD_BYTES + slot_size + 40] ^= 0xFF  # a byte of record 1 changed under the reader
    got, after = reader.read_since(0)
    assert [seq for seq, _ in got] == [0] and after == 1  # 1 waits: it may still be written
    assert reader.read(2) is None  # the head says 2 records: slot 2 holds nothing yet


def test_a_writer_on_the_same_buffer_continues_the_sequence() -> None:
    """A restarted cycle process writes on where the one that died stopped."""
    writer, reader, buffer = ring()
    write(RecordWriter(writer, ONE_AXIS))
    second = RecordWriter(RingWriter(buffer, ONE_AXIS.struct, 8), ONE_AXIS)
    assert second.next_seq == 1
    write(second)
    assert [seq for seq, _ in reader.read_since(0)[0]] == [0, 1]


def test_metrics_written_through_one_view_are_served_through_another() -> None:
    """The cycle process's CycleMetrics and the gateway's map the same values, served in
    base units with the crane's name on every series."""
    block = shared_block.allocate(multiprocessing.get_context("spawn"), ONE_AXIS)
    cycle_side = CycleMetrics(shared_block.metrics_view(block))
    served = CycleMetrics(shared_block.metrics_view(block), crane="rig-a")
    cycle_side.jitter.observe(0.0003)
    cycle_side.jitter.observe(0.00005)  # on a bound: counted in that bucket (le)
    cycle_side.cycles.inc()
    cycle_side.reconnects.inc(2)
    cycle_side.axis_state.set("trolley", 2)
    text = generate_latest(served.registry).decode()
    lines = dict(line.rsplit(" ", 1) for line in text.splitlines() if not line.startswith("#"))
    crane = 'crane="rig-a"'
    assert lines[f'crane_cycle_lateness_seconds_bucket{{{crane},le="5e-05"}}'] == "1.0"
    assert lines[f'crane_cycle_lateness_seconds_bucket{{{crane},le="0.0005"}}'] == "2.0"
    assert lines[f"crane_cycle_lateness_seconds_count{{{crane}}}"] == "2.0"
    assert float(lines[f"crane_cycle_lateness_seconds_sum{{{crane}}}"]) == 0.00035
    assert lines[f"crane_cycles_total{{{crane}}}"] == "1.0"
    assert lines[f"crane_link_reconnects_total{{{crane}}}"] == "2.0"
    assert lines[f'crane_axis_state{{axis="trolley",{crane}}}'] == "2.0"
    assert all(crane in name for name in lines), "every series carries the crane label"
    types = dict(line.split()[2:4] for line in text.splitlines() if line.startswith("# TYPE"))
    names = {name.split("{")[0] for name in lines}
    assert names == {
        f"crane_{metric}_seconds_{part}"
        for metric in ("cycle_lateness", "cycle_work", "link_request")
        for part in ("bucket", "count", "sum", "created")
    } | {
        f"crane_{counter}_{part}"
        for counter in ("cycles", "cycles_late", "link_errors", "link_reconnects")
        for part in ("total", "created")
    } | {
        "crane_link_up",
        "crane_axis_state",
        "crane_axis_fault_code",
        "crane_axis_setpoint_meters_per_second",
        "crane_axis_swing_estimate_degrees",
        "crane_axis_swing_uncertainty_degrees",
    }
    counts = ("cycles", "cycles_late", "link_errors", "link_reconnects")
    assert {types[f"crane_{name}_total"] for name in counts} == {"counter"}, "counts count"
    levels = ("crane_link_up", "crane_axis_state", "crane_axis_fault_code")
    assert {types[name] for name in levels} == {"gauge"}
