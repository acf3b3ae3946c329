"""Telemetry and metrics through a real uvicorn server on 127.0.0.1, against the soft-PLC."""

from __future__ import annotations

import asyncio
import json
import time
from collections.abc import AsyncIterator
from pathlib import Path

import httpx
import pytest

from gateway.api.server import ApiServer
from gateway.api.stream import TelemetryStreams
from gateway.control.telemetry import RING_CAPACITY
from tests.api_support import Rig, rig
from tests.sim_support import until

pytestmark = [pytest.mark.hil]


@pytest.fixture
async def gw(tmp_path: Path) -> AsyncIterator[Rig]:
    async with rig(tmp_path) as running:
        yield running


async def sse_samples(response: httpx.Response, count: int) -> list[dict]:
    """The data of the first ``count`` ``sample`` events."""
    samples: list[dict] = []
    event = ""
    async for line in response.aiter_lines():
        if line.startswith("event: "):
            event = line.removeprefix("event: ")
        elif line.startswith("data: ") and event == "sample":
            samples.append(json.loads(line.removeprefix("data: ")))
            if len(samples) == count:
                break
    return samples


async def test_recent_samples_page_by_sequence_number(gw: Rig) -> None:
    await until(lambda: gw.service.telemetry.next_seq() > 20, 5, "20 cycles")
    first = (await gw.client.get("/api/v1/telemetry", params={"limit": 5})).json()
    assert len(first["samples"]) == 5
    seqs = [s["seq"] for s in first["samples"]]
    assert seqs == list(range(seqs[0], seqs[0] + 5))
    assert first["next_seq"] == seqs[-1] + 1
    await until(lambda: gw.service.telemetry.next_seq() > first["next_seq"], 2, "a cycle")
    after = (await gw.client.get("/api/v1/telemetry", params={"since": first["next_seq"]})).json()
    assert after["samples"][0]["seq"] == first["next_seq"] and after["missed"] == 0
    assert after["samples"][0]["rope_length_m"] == pytest.approx(1.0)
    bad = await gw.client.get("/api/v1/telemetry", params={"limit": 0})
    assert bad.status_code == 422 and bad.json()["detail"][0]["loc"] == ["query", "limit"]

    # The whole ring in one page (the dashboard's backfill), and one more is refused.
    whole = (await gw.client.get("/api/v1/telemetry", params={"limit": RING_CAPACITY})).json()
    assert whole["samples"][0]["seq"] <= seqs[0] and whole["next_seq"] >= after["next_seq"]
    too_many = await gw.client.get("/api/v1/telemetry", params={"limit": RING_CAPACITY + 1})
    assert too_many.status_code == 422

    # Times of day: the newest sample is a cycle old on the gateway's wall clock.
    newest = whole["samples"][-1]
    asked = time.time()
    assert asked - 1.0 < whole["epoch_unix"] + newest["t"] <= asked + 0.01


async def test_stream_metrics_and_health_over_a_real_server(gw: Rig) -> None:
    server = ApiServer(gw.app, "127.0.0.1", 0)
    serving = asyncio.create_task(server.serve())
    streams: TelemetryStreams = gw.app.state.api.streams
    try:
        await until(lambda: server.server.started, 5, "uvicorn to start")
        async with httpx.AsyncClient(base_url=server.url, timeout=5) as client:
            health = await client.get("/api/v1/health")
            assert health.status_code == 200 and health.json()["status"] == "ok"

            async with client.stream("GET", "/api/v1/telemetry/stream") as response:
                assert response.headers["content-type"].startswith("text/event-stream")
                samples = await sse_samples(response, 25)
            seqs = [s["seq"] for s in samples]
            assert seqs == list(range(seqs[0], seqs[0] + 25)), "live, in order, none lost"
            times = [s["t"] for s in samples]
            assert times == sorted(times) and times[-1] - times[0] == pytest.approx(0.48, abs=0.1)
            await until(lambda: streams.active == 0, 3, "the stream to end on disconnect")

            metrics = await client.get("/metrics")
            assert metrics.status_code == 200
            count = next(
                line
                for line in metrics.text.splitlines()
                if line.startswith("crane_cycle_lateness_seconds_count")
            )
            assert float(count.split()[-1]) > 25
            crane = gw.service.profile.name
            assert f'crane_cycle_lateness_seconds_bucket{{crane="{crane}",le="0.001"}}' in (
                metrics.text
            )
            assert f'crane_gateway_build_info{{crane="{crane}",version=' in metrics.text
            assert "process_cpu_seconds_total " in metrics.text  # the API's process
            assert "crane_cycle_process_cpu_seconds_total " in metrics.text  # the cycle's

            # An open stream does not hold up a graceful shutdown.
            async with client.stream("GET", "/api/v1/telemetry/stream") as response:
                await sse_samples(response, 1)
                server.request_exit()
                await asyncio.wait_for(serving, 3)
            assert streams.active == 0
    finally:
        server.request_exit()
        await asyncio.wait_for(serving, 10)
