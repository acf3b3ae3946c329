"""A shaped move on the real processes (soft-PLC, gateway, Modbus or OPC UA on loopback)
leaves the payload calm: each transition's residual swing within ``calm_bound``.

Its rig is its own, not ``test_hil_gateway``'s module rig: a run again after a host stall
(``rerun_after_host_stalls``) must start on a new rig, as that rerun says, and not on one
with the swing and the fault the stalled attempt left (seen in CI: a rerun on the shared
rig measured three transitions where its move has two).
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest

from gateway.demo.runner import DemoRig
from tests.hil_support import calm_erl_move
from tests.host_faults import rerun_after_host_stalls

pytestmark = [pytest.mark.hil]


@pytest.fixture(params=["modbus", "opcua"])
def rig(request: pytest.FixtureRequest, tmp_path: Path) -> Iterator[DemoRig]:
    with DemoRig(request.param, tmp_path) as rig:
        yield rig


@rerun_after_host_stalls
def test_erl_cycle_is_calm(rig: DemoRig) -> None:
    rows, _ = calm_erl_move(rig, settle_s=5.0)
    for row in rows:
        assert row.window_s >= 1.5  # the cruise (2 s) or the settling time after the stop
