"""A shaped move driven through the Modbus registers: the recording shows the offline swing.

The test plays the gateway in lockstep with the soft-PLC: every 20 ms cycle it writes the
output block and reads the input block over a real Modbus TCP connection, then steps the
plant 20 ms. So the setpoint goes through everything a real one does (0.01 Hz register
units, the control word, the heartbeat, the drive's dead time, ramp and lag), while the
run stays deterministic and takes a couple of seconds.
"""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
import pytest
from pymodbus.client import AsyncModbusTcpClient

from gateway.analysis.metrics import RESIDUAL_WINDOW_S, measure, plan_cycle, simulate_moves
from gateway.plc.register_codec import decode_block, encode_block
from gateway.plc.signal_names import outputs_from_signals, signals_of_outputs
from gateway.profiles import load_profile
from gateway.shaping.registry import make_shaper
from sim_plant.config import sim_config_from_profile
from sim_plant.modbus_server import serve_modbus
from sim_plant.recorder import Recorder
from sim_plant.softplc import SoftPlc
from tests.sim_support import CYCLE_S, LAB_RIG_MODBUS

pytestmark = [pytest.mark.slow]

L1 = 1.0
# After the planned deceleration ends, the drive's dead time and lag still move the trolley
# (10 ms + a 30 ms time constant): the residual window starts once that tail is < 1e-6.
DRIVE_TAIL_S = 0.5


async def _drive_through_modbus(method: str, record: Path) -> tuple[float, float]:
    """(residual DMP swing in the recording, offline residual of the same plan), degrees."""
    profile = load_profile(LAB_RIG_MODBUS)
    crane, modbus_map = profile.crane, profile.plc.modbus
    shaper = make_shaper(method, crane, erl=profile.erl, erl_paper=profile.erl_paper)
    plan = plan_cycle(shaper, crane, L1, cruise_s=6.0)
    offline = measure(shaper, crane, L1, simulate_moves(crane, [plan], [L1])[0])

    config = sim_config_from_profile(profile)
    config = config.model_copy(update={"initial_rope_length_m": L1})
    sim = SoftPlc(crane, config, recorder=Recorder(record))
    hz_per_mps = profile.inverter.hz_per_mps
    handle = await serve_modbus(sim.image, modbus_map, "127.0.0.1", 0)
    client = AsyncModbusTcpClient("127.0.0.1", port=handle.port)
    await client.connect()
    try:
        cycle_steps = round(CYCLE_S / (plan.t[1] - plan.t[0]))
        lead_in = 5  # cycles with run low, so the PLC's run interlock releases
        for k in range(-lead_in, len(plan.t) // cycle_steps):
            v = max(float(plan.v[k * cycle_steps]), 0.0) if k >= 0 else 0.0
            outputs = outputs_from_signals(
                {
                    "frequency_setpoint_hz": v * hz_per_mps,
                    "run": v > 1e-9,
                    "heartbeat": (k + lead_in) & 0xFFFF,
                    "anti_sway_active": True,
                }
            )
            words = encode_block(modbus_map.outputs, signals_of_outputs(outputs))
            await client.write_registers(address=10, values=words, device_id=1)
            reply = await client.read_holding_registers(
                address=0, count=modbus_map.inputs.count, device_id=1
            )
            inputs = decode_block(modbus_map.inputs, reply.registers)
            assert inputs["drive_ready"] and not inputs["drive_fault"]
            sim.step(CYCLE_S)
    finally:
        client.close()
        await handle.stop()
        sim.recorder.close()

    with record.open(newline="") as file:
        rows = list(csv.DictReader(file))
    t = np.array([float(r["t_s"]) for r in rows]) - lead_in * CYCLE_S
    dmp = np.array([float(r["theta1_rad"]) + float(r["theta2_rad"]) for r in rows])
    speed = np.array([float(r["trolley_speed_mps"]) for r in rows])
    start = plan.transitions[-1][1] + DRIVE_TAIL_S
    window = (t >= start) & (t <= start + RESIDUAL_WINDOW_S - DRIVE_TAIL_S)
    assert np.abs(speed[window]).max() < 1e-6  # the trolley is at rest in the window
    assert speed.max() == pytest.approx(crane.v_max, abs=0.001)
    return float(np.degrees(np.abs(dmp[window]).max())), offline.residual_dmp_deg


async def test_erl_through_modbus_leaves_the_offline_residual(tmp_path: Path) -> None:
    recorded, offline = await _drive_through_modbus("erl", tmp_path / "erl.csv")
    assert offline < 0.001
    # The realistic drive's target (docs/DESIGN.md section 8): 20 ms cycle, 0.01 Hz, lag.
    assert recorded < 0.01


async def test_trapezoid_through_modbus_swings_as_offline(tmp_path: Path) -> None:
    recorded, offline = await _drive_through_modbus("trapezoid", tmp_path / "trapezoid.csv")
    assert offline > 0.1
    assert recorded == pytest.approx(offline, rel=0.05)
