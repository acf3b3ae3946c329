"""Hardware-in-the-loop on a PLC layout of someone else's: the warehouse crane over TCP.

``crane-sim`` serves ``tests/profiles/warehouse-foreign-modbus.toml``'s map (discrete
inputs, a 4-20 mA input register, CDAB floats, coils, "40001" references)
in its own process, and the gateway's service runs a shaped press-cruise-release against
it over real loopback sockets; the swing is the simulator's record. The same move in
virtual time, and the layout against pymodbus's own server, are in
tests/test_virtual_foreign_map.py and tests/test_modbus_foreign_layout.py.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest

from gateway.demo.runner import DemoRig
from tests.hil_support import calm_erl_move
from tests.host_faults import rerun_after_host_stalls

pytestmark = [pytest.mark.hil]

WAREHOUSE = Path(__file__).resolve().parent / "profiles" / "warehouse-foreign-modbus.toml"


@pytest.fixture
def rig(tmp_path: Path) -> Iterator[DemoRig]:
    """The layout as mapped, written by FC16 / FC15 (4 requests a cycle): the profile's
    single writes (13 requests, each a round trip) make a loaded host's cycles late more
    often than the move measures the layout; they run over TCP in the protocol tests."""
    profile = tmp_path / WAREHOUSE.name
    text = WAREHOUSE.read_text(encoding="utf-8")
    profile.write_text(text.replace('write = "single"', 'write = "multiple"'), encoding="utf-8")
    with DemoRig("modbus", tmp_path, profile=profile) as rig:
        print(f"crane-sim on 127.0.0.1:{rig.port}")
        yield rig


@rerun_after_host_stalls
def test_the_foreign_layout_runs_a_calm_shaped_move_over_tcp(rig: DemoRig) -> None:
    rows, why = calm_erl_move(rig, settle_s=6.0)
    print("\n".join(f"{r.kind}: residual {r.residual_dmp_deg:.5f} deg ({why})" for r in rows))
