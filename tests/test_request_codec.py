"""A request's codec (``modbus_requests.Request``: what it works out per entry, once) decodes
and encodes exactly what ``register_codec.decode`` and ``encode`` do, for every request of
every bundled profile and for entries of every type and scaling."""

from __future__ import annotations

import math
import pickle
import random
from pathlib import Path

import pytest

from gateway.plc.maps import ModbusMap, RegisterEntry
from gateway.plc.modbus_requests import Request, input_reads, output_writes, sensor_reads
from gateway.plc.register_codec import decode, encode
from gateway.profiles import load_profile

PROFILES = [
    path
    for path in sorted((Path(__file__).resolve().parents[1] / "plc_profiles").glob("*.toml"))
    if isinstance(load_profile(path).plc.modbus, ModbusMap)
]
ORDERS = ("ABCD", "CDAB", "BADC", "DCBA")


def same(a: dict, b: dict) -> bool:
    """Equal, NaN equal to NaN, and of the same types (a bool stays a bool)."""
    if a.keys() != b.keys():
        return False
    for key, x in a.items():
        y = b[key]
        if type(x) is not type(y):
            return False
        if not (x == y or (isinstance(x, float) and math.isnan(x) and math.isnan(y))):
            return False
    return True


def data_for(request: Request, rng: random.Random) -> list:
    if request.bits:
        return [rng.random() < 0.5 for _ in range(request.count)]
    edges = (0, 1, 0x7FFF, 0x8000, 0xFFFF)
    return [
        rng.choice(edges) if rng.random() < 0.3 else rng.randrange(0x10000)
        for _ in range(request.count)
    ]


def check(request: Request, rng: random.Random, order: str) -> None:
    data = data_for(request, rng)
    fast = request.decode(data, order)
    assert same(fast, decode(request.entries, request.start, data, order))
    values = dict(fast)
    for entry in request.entries:  # a write's signals: every one given a value
        if entry.signal is not None and entry.signal not in values:
            values[entry.signal] = rng.choice((0, 1, 0.5, -3.25, 1e9, math.nan))
    plain: object
    try:
        plain = encode(request.entries, request.table, request.start, request.count, values, order)
    except ValueError as error:
        plain = str(error)
    try:
        compiled: object = request.encode(values, order)
    except ValueError as error:
        compiled = str(error)
    assert compiled == plain


def requests_of(path: Path) -> list[Request]:
    modbus = load_profile(path).plc.modbus
    assert isinstance(modbus, ModbusMap)
    return [*input_reads(modbus), *sensor_reads(modbus), *output_writes(modbus)]


@pytest.mark.parametrize("path", PROFILES, ids=lambda p: p.stem)
def test_every_request_of_a_bundled_profile_codes_as_the_functions_do(path: Path) -> None:
    rng = random.Random(path.stem)
    requests = requests_of(path)
    assert requests
    for request in requests:
        for order in ORDERS:
            for _ in range(20):
                check(request, rng, order)


ENTRIES = [
    RegisterEntry(signal="a", address=0, type="uint16", scale=0.01),
    RegisterEntry(signal="b", address=1, type="int16", scale=0.5, offset=-2.0),
    RegisterEntry(signal="c", address=2, type="int16", raw=(-1000, 1000), value=(-5.0, 5.0)),
    RegisterEntry(signal="d", address=3, type="uint16", raw=(4000, 20000), value=(0.0, 10.0)),
    RegisterEntry(signal="e", address=4, type="bit", bit=3, invert=True),
    RegisterEntry(signal="f", address=4, type="bits", bit=8, bits=4),
    RegisterEntry(signal="g", address=5, type="int32", order="CDAB", scale=0.001),
    RegisterEntry(signal="h", address=7, type="float32"),
    RegisterEntry(signal="i", address=9, type="uint64"),
    RegisterEntry(signal="j", address=13, type="float64", scale=2.0),
    RegisterEntry(address=17, type="uint16", constant=7),
    RegisterEntry(signal="k", address=18, type="int16"),
]


def test_entries_of_every_type_and_scaling_code_as_the_functions_do() -> None:
    request = Request("holding", 0, 19, tuple(ENTRIES), "read test")
    rng = random.Random(1)
    for order in ORDERS:
        for _ in range(300):
            check(request, rng, order)


def test_bits_code_as_the_functions_do() -> None:
    entries = (
        RegisterEntry(signal="x", table="coil", address=0, type="bool"),
        RegisterEntry(signal="y", table="coil", address=2, type="bool", invert=True),
    )
    request = Request("coil", 0, 3, entries, "read coils")
    rng = random.Random(2)
    for _ in range(50):
        check(request, rng, "ABCD")


def test_a_request_pickles_with_its_codec() -> None:
    request = Request("holding", 0, 19, tuple(ENTRIES), "read test")
    copy = pickle.loads(pickle.dumps(request))
    assert copy == request
    data = [rng_word for rng_word in range(19)]
    assert same(copy.decode(data, "ABCD"), request.decode(data, "ABCD"))
