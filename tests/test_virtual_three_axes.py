"""The third-axis proof, gateway side: a crane with a third travel axis ('gantry', its own
drive and map rows, the crane's hoist and payload) costs no product file. The whole gateway
cycle (supervisor, cycle record, telemetry, metrics) runs against the soft-PLC in virtual
time over the profile's Modbus map, and the gantry moves shaped on its own plane's table
while the trolley and the bridge stay at rest. Swing is the simulator's, never the
gateway's."""

from __future__ import annotations

from pathlib import Path

from gateway.codes import GatewayState
from gateway.control.cycle_record import CycleCounters, RecordLayout, RecordWriter
from gateway.control.shared_ring import RingReader, RingWriter, ring_bytes
from gateway.plc.link import LinkState
from gateway.profiles import load_profile
from tests.hil_support import plane_swing_deg
from tests.virtual_support import (
    assert_calm,
    idle,
    press_until_cruising,
    recorded_rig,
    recording,
    swings,
)

THREE_AXES = Path(__file__).parent / "profiles" / "three-axis-modbus.toml"
SETTLE_S = 5.0
CRUISE_S = 2.0


async def test_the_third_axis_moves_shaped_and_alone(tmp_path: Path) -> None:
    profile = load_profile(THREE_AXES)
    assert profile.axis_names == ("trolley", "bridge", "gantry")
    async with recorded_rig(profile, tmp_path) as rig:
        started = await press_until_cruising(rig, "gantry")
        status = rig.status
        assert status.axes["gantry"].state is GatewayState.CRUISING
        assert status.axes["gantry"].setpoint_mps == profile.axes["gantry"].v_max
        assert rig.outputs("gantry").run and rig.outputs("gantry").frequency_setpoint_hz > 0
        for other in ("trolley", "bridge"):
            assert status.axes[other].state is GatewayState.IDLE
            assert not rig.outputs(other).run
        sample = rig.telemetry.latest(1)[0]
        assert sample.axes["gantry"].speed_mps is not None
        assert sample.axes["gantry"].speed_mps > 0.0
        assert sample.axes["trolley"].speed_mps == 0.0 == sample.trolley_speed_mps
        await rig.run_for(CRUISE_S)
        rig.release("forward", "gantry")
        await rig.run_until(lambda: idle(rig), 15, "at rest")
        await rig.run_for(SETTLE_S)
        rows = swings(rig, started, SETTLE_S, "gantry")
        assert [r.kind for r in rows] == ["accelerate", "decelerate"], rows
        assert_calm(rig, rows, "gantry")
        recorded = recording(rig)
        for other in ("trolley", "bridge"):
            assert float(plane_swing_deg(recorded, other).max()) <= 1e-9, other
        assert rig.inputs("gantry").position_m > 0.3
        assert rig.inputs("trolley").position_m == 0.0 == rig.inputs("bridge").position_m
        # The cycle record carries the third axis's block and decodes it back.
        layout = RecordLayout(profile.axis_names)
        buffer = memoryview(bytearray(ring_bytes(layout.size, 4)))
        RecordWriter(RingWriter(buffer, layout.struct, 4), layout).write(
            sample.t,
            sample,
            rig.status,
            LinkState.CONNECTED,
            rig.link.counters,
            CycleCounters(1, 0, 0),
        )
        [(seq, payload)], _ = RingReader(buffer, layout.size, 4).read_since(0)
        decoded = layout.decode(seq, payload)
        assert decoded.sample.axes == sample.axes
        assert decoded.status.axes["gantry"] == rig.status.axes["gantry"]
        # One metric series per axis, the third among them.
        exposed = rig.loop.metrics.registry.get_sample_value(
            "crane_axis_state", {"crane": "", "axis": "gantry"}
        )
        assert exposed == float(GatewayState.IDLE)
