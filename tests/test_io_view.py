"""The I/O view's rows (raw, value, quality) from what the link decodes, and the record
that carries them from the cycle to the API with each tag's last change.

The values are the link's own decodes of wire words (``register_codec.decode_entry``)
on the foreign warehouse layout (a 4-20 mA input in Siemens counts with ``raw``, scaled
and offset integers, CDAB floats, coils); the record goes through a ring in a plain
buffer, as the two processes share theirs (tests/test_cycle_record.py).
"""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from gateway.control.cycle_record import RecordLayout, RecordWriter
from gateway.control.io_image import io_tags
from gateway.control.record_feed import RecordFeed
from gateway.control.shared_ring import RingReader, RingWriter, ring_bytes
from gateway.control.telemetry import TelemetryBuffer
from gateway.io_view import IoRow, io_view
from gateway.plc.link import LinkState
from gateway.plc.maps import ModbusMap, RegisterEntry
from gateway.plc.register_codec import decode_entry
from gateway.plc.tag_list import Tag
from gateway.profiles import load_profile
from gateway.service import GatewayService, ServiceSnapshot
from tests.fault_matrix_table import ROWS_KEY, Row
from tests.test_cycle_record import COUNTERS, LINK, SAMPLE, STATUS

WAREHOUSE = Path(__file__).resolve().parent / "profiles" / "warehouse-foreign-modbus.toml"
PROFILE = load_profile(WAREHOUSE)
TAGS = io_tags(PROFILE)


def _modbus() -> ModbusMap:
    assert PROFILE.plc is not None and PROFILE.plc.modbus is not None
    return PROFILE.plc.modbus


def entry(direction: str, signal: str) -> RegisterEntry:
    modbus = _modbus()
    blocks = modbus.input_blocks() if direction == "input" else modbus.output_blocks()
    return next(e for _, b in blocks for e in b.entries if e.signal == signal)


def decoded(direction: str, signal: str, words: list[int] | list[bool]) -> float:
    """What the link carries for ``words`` on the wire: its decode, as a float."""
    return float(decode_entry(entry(direction, signal), words, 0, _modbus().default_order))


@pytest.fixture(scope="module")
def snapshots(tmp_path_factory: pytest.TempPathFactory) -> tuple[ServiceSnapshot, ServiceSnapshot]:
    """A gateway's snapshot (never started: no cycle), and the same live and connected."""
    folder = tmp_path_factory.mktemp("io")
    profile = folder / WAREHOUSE.name
    profile.write_bytes(WAREHOUSE.read_bytes())
    idle = GatewayService(profile).snapshot()
    live = idle.model_copy(
        update={
            "process": idle.process.model_copy(update={"running": True}),
            "link": idle.link.model_copy(update={"state": "connected"}),
        }
    )
    return idle, live


def rows_for(
    values: dict[tuple[str, str], float], snapshot: ServiceSnapshot, now: float = 10.0
) -> dict[tuple[str, str], IoRow]:
    record = tuple(values.get((t.direction, t.signal), math.nan) for t in TAGS)
    changes: list[float | None] = [9.5 if (t.direction, t.signal) in values else None for t in TAGS]
    view = io_view(TAGS, record, changes, now, snapshot)
    return {(row.direction, row.signal): row for row in view.tags}


def test_raw_is_the_wire_value_and_value_its_scaling(
    snapshots: tuple[ServiceSnapshot, ServiceSnapshot],
) -> None:
    _, live = snapshots
    speed_word = (-150) & 0xFFFF  # int16 -150 -> -0.150 m/s
    target = [0, 12345]  # int32 12345 (CDAB: low word first) -> 12.345 - 5 m
    values = {
        ("input", "rope_length_m"): decoded("input", "rope_length_m", [13824]),
        ("input", "trolley_speed_mps"): decoded("input", "trolley_speed_mps", [speed_word]),
        ("input", "target_position_m"): decoded("input", "target_position_m", target[::-1]),
        ("input", "forward"): decoded("input", "forward", [True]),
        ("output", "run"): 1.0,
        ("output", "frequency_setpoint_hz"): 21.5,
    }
    rows = rows_for(values, live)
    rope = rows["input", "rope_length_m"]
    assert (rope.raw, rope.value, rope.quality, rope.unit) == (13824, 3.5, "good", "m")
    speed = rows["input", "trolley_speed_mps"]
    assert speed.raw == -150 and speed.value == pytest.approx(-0.15)
    position = rows["input", "target_position_m"]
    assert position.raw == 12345 and position.value == pytest.approx(7.345)
    assert (rows["input", "forward"].raw, rows["input", "forward"].value) == (1, True)
    assert (rows["output", "run"].raw, rows["output", "run"].table) == (1, "coil")
    frequency = rows["output", "frequency_setpoint_hz"]
    assert (frequency.raw, frequency.address, frequency.wire_address) == (21.5, "40001", 0)
    assert rope.last_change_s == pytest.approx(0.5)


def test_a_raw_value_outside_raw_is_implausible_naming_the_range(
    snapshots: tuple[ServiceSnapshot, ServiceSnapshot], pytestconfig: pytest.Config
) -> None:
    _, live = snapshots
    over = decoded("input", "rope_length_m", [30000])  # above the card's 27 648 counts
    assert math.isnan(over)
    row = rows_for({("input", "rope_length_m"): over}, live)["input", "rope_length_m"]
    pytestconfig.stash.setdefault(ROWS_KEY, []).append(
        Row("i18 item 2: rope at 30000 counts on a 0..27648 card, in GET io", "-",
            "implausible, naming the raw range", f"{row.quality}: {row.why}",
            None, None, None, True)
    )  # fmt: skip
    assert (row.quality, row.value, row.raw) == ("implausible", None, None)
    assert row.why == "raw value outside raw = [0.0, 27648.0]"


def test_without_a_live_cycle_and_link_every_row_is_stale(
    snapshots: tuple[ServiceSnapshot, ServiceSnapshot],
) -> None:
    idle, live = snapshots
    down = live.model_copy(update={"link": live.link.model_copy(update={"state": "connecting"})})
    values = {("input", "forward"): 1.0}
    assert rows_for(values, down)["input", "forward"].why == "PLC link connecting"
    assert rows_for(values, down)["input", "forward"].value is True  # the last value kept
    assert {r.quality for r in rows_for(values, idle).values()} == {"stale"}
    never = rows_for({}, live)
    assert never["output", "run"].why == "not written yet"
    assert never["input", "plc_heartbeat"].why == "not read yet"
    empty = io_view(TAGS, (), [], None, idle)
    assert {r.why for r in empty.tags} == {"no cycle yet"}


def test_the_record_carries_the_io_and_the_feed_follows_each_last_change() -> None:
    tags: list[Tag] = TAGS[:3]
    layout = RecordLayout(("trolley",), len(tags))
    capacity = 16
    buffer = memoryview(bytearray(ring_bytes(layout.size, capacity)))
    writer = RecordWriter(RingWriter(buffer, layout.struct, capacity), layout)
    feed = RecordFeed(RingReader(buffer, layout.size, capacity), layout, TelemetryBuffer())
    cycles = [(1.0, [0.0, math.nan, 5.0]), (1.02, [0.0, math.nan, 5.0]), (1.04, [1.0, 2.0, 5.0])]
    for t, io in cycles:
        writer.write(t, SAMPLE, STATUS, LinkState.CONNECTED, LINK, COUNTERS, io)
    newest = feed.newest()
    assert newest is not None and newest.io == (1.0, 2.0, 5.0)
    assert newest.status == STATUS  # the texts after the I/O area are where they were
    assert feed.io_changes() == [1.04, 1.04, 1.0]
