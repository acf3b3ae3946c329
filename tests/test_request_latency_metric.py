"""The per-request latency histogram: every request the PLC answers is counted in /metrics.

A real ModbusLink against the soft-PLC on 127.0.0.1 (port 0, printed), its answers
observed into the cycle's metrics buffer as the cycle wires them, then read back through
the Prometheus exposition the API serves.
"""

from __future__ import annotations

import asyncio

import pytest
from prometheus_client import generate_latest

from gateway.control.metrics import REQUEST_BUCKETS_S, CycleMetrics
from gateway.plc.modbus_link import ModbusLink
from gateway.profiles import load_profile
from sim_plant.modbus_server import serve_modbus
from sim_plant.process_image import ProcessImage
from tests.sim_support import LOOPBACK_CONTROL

pytestmark = [pytest.mark.protocol]


async def test_each_answered_request_lands_in_one_bucket() -> None:
    modbus = load_profile("plc_profiles/lab-rig-modbus.toml").plc.modbus
    assert modbus is not None
    server = await serve_modbus(ProcessImage(), modbus, port=0)
    print(f"soft-PLC on 127.0.0.1:{server.port}")
    control = LOOPBACK_CONTROL.model_copy(update={"request_timeout_s": 0.2, "link_loss_s": 1.0})
    link = ModbusLink(modbus.model_copy(update={"port": server.port}), control)
    metrics = CycleMetrics(crane="rig")
    link.on_answer = metrics.request_latency.observe
    await link.start()
    try:
        async with asyncio.timeout(5.0):
            while not link.connected:  # noqa: ASYNC110 - the link has no event to await
                await asyncio.sleep(0.005)
        for _ in range(20):
            await link.read_inputs()
    finally:
        await link.close()
        await server.stop()
    lines = dict(
        line.rsplit(" ", 1)
        for line in generate_latest(metrics.registry).decode().splitlines()
        if line.startswith("crane_link_request_seconds")
    )
    reads = link.counters.requests
    assert reads == 20  # lab map: one read request a cycle
    assert lines['crane_link_request_seconds_count{crane="rig"}'] == f"{reads:.1f}"
    assert lines['crane_link_request_seconds_bucket{crane="rig",le="+Inf"}'] == f"{reads:.1f}"
    counts = [
        float(lines[f'crane_link_request_seconds_bucket{{crane="rig",le="{bound}"}}'])
        for bound in ("0.0005", "0.001", "0.5")
    ]
    assert counts == sorted(counts) and len(REQUEST_BUCKETS_S) == 12
    assert 0 < float(lines['crane_link_request_seconds_sum{crane="rig"}']) < reads * 0.2
