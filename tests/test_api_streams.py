"""Telemetry stream admission under a burst, over a real uvicorn on 127.0.0.1 (issue 9).

The limit used to be checked in the route and the slot taken only once the response began
streaming: a burst of 500 stream requests was admitted 41 times against a limit of 8.
Here 500 connections ask at once; each reads its answer's status line, the admitted ones
hold their stream until every request has been answered, then all disconnect. No live
crane is needed (a service that never started has a telemetry ring, empty).
"""

from __future__ import annotations

import asyncio
import json
from collections.abc import AsyncIterator
from pathlib import Path

import httpx
import pytest
from starlette.requests import ClientDisconnect

from gateway.api.app import create_app
from gateway.api.server import ApiServer
from gateway.api.stream import MAX_CLIENTS, TelemetryStreams
from tests.api_support import TOKEN, offline_service, serving
from tests.sim_support import until

pytestmark = [pytest.mark.protocol]

BURST = 500
STREAM = "/api/v1/telemetry/stream"


class Burst:
    """``BURST`` stream requests at once; the admitted ones are held open until every
    request has its answer, then all disconnect."""

    def __init__(self, port: int) -> None:
        self.port = port
        self.answered = 0
        self.release = asyncio.Event()

    async def ask(self) -> tuple[int, bytes]:
        """One request: its status and, if refused, its body."""
        reader, writer = await asyncio.open_connection("127.0.0.1", self.port)
        try:
            writer.write(f"GET {STREAM} HTTP/1.1\r\nHost: 127.0.0.1\r\n\r\n".encode())
            status = int((await reader.readline()).split()[1])
            head = (await reader.readuntil(b"\r\n\r\n")).lower()
            self.answered += 1
            if status == 200:
                await self.release.wait()
                return status, b""
            length = int(head.split(b"content-length:")[1].split(b"\r\n")[0])
            return status, await reader.readexactly(length)
        finally:
            writer.close()

    async def run(self) -> list[tuple[int, bytes]]:
        asks = [asyncio.create_task(self.ask()) for _ in range(BURST)]
        try:
            await until(lambda: self.answered == BURST, 60, "every request answered")
        finally:
            self.release.set()
        return await asyncio.wait_for(asyncio.gather(*asks), 30)


@pytest.fixture
async def app_server(tmp_path: Path) -> AsyncIterator[tuple[ApiServer, TelemetryStreams]]:
    app = create_app(offline_service(tmp_path), TOKEN, tmp_path)
    async with serving(app) as server:
        yield server, app.state.api.streams


async def admitted_again(server: ApiServer) -> tuple[int, int]:
    """Open the limit's worth of streams one after another, then one more: their statuses."""
    limits = httpx.Limits(max_connections=MAX_CLIENTS + 1)
    async with httpx.AsyncClient(base_url=server.url, timeout=5, limits=limits) as client:
        responses: list[httpx.Response] = []
        try:
            for _ in range(MAX_CLIENTS + 1):
                request = client.build_request("GET", STREAM)
                responses.append(await client.send(request, stream=True))
            return sum(r.status_code == 200 for r in responses), responses[-1].status_code
        finally:
            for response in responses:
                await response.aclose()


@pytest.mark.parametrize("uvicorn_limit", [True, False], ids=["as-served", "app-only"])
async def test_a_burst_of_streams_admits_the_limit_and_leaks_no_slot(
    app_server: tuple[ApiServer, TelemetryStreams], uvicorn_limit: bool
) -> None:
    """As served, uvicorn's own connection limit refuses most of the burst before the app;
    "app-only" lifts it, so that all 500 requests race for the 8 slots in the app."""
    server, streams = app_server
    if not uvicorn_limit:
        server.server.config.limit_concurrency = None  # read by each new connection
    answers = await Burst(server.port).run()
    admitted = sum(status == 200 for status, _ in answers)
    refused_by_app = sum(
        status == 503 and body.startswith(b"{")  # the route's JSON, not uvicorn's text
        for status, body in answers
    )
    print(f"burst of {BURST}: {admitted} admitted, {refused_by_app} refused by the app")
    assert all(status in (200, 503) for status, _ in answers)
    if uvicorn_limit:
        assert admitted <= MAX_CLIENTS
    else:
        assert admitted == MAX_CLIENTS and refused_by_app == BURST - MAX_CLIENTS
        details = {json.loads(body)["detail"] for status, body in answers if status == 503}
        assert details == {f"at most {MAX_CLIENTS} telemetry streams at a time"}
    await until(lambda: streams.active == 0, 5, "every slot released on disconnect")
    assert await admitted_again(server) == (MAX_CLIENTS, 503)
    await until(lambda: streams.active == 0, 5, "every slot released again")


async def test_a_stream_that_fails_before_its_first_event_gives_its_slot_back(
    tmp_path: Path,
) -> None:
    streams = TelemetryStreams(offline_service(tmp_path).telemetry)
    response = streams.open(None)
    assert streams.active == 1

    async def receive() -> dict[str, str]:
        await asyncio.Event().wait()  # the client never says anything
        return {"type": "http.disconnect"}

    async def send(_message: object) -> None:
        raise OSError("the client is gone")

    scope = {"type": "http", "asgi": {"spec_version": "2.4"}}
    with pytest.raises(ClientDisconnect):  # Starlette's word for the OSError
        await response(scope, receive, send)
    assert streams.active == 0
