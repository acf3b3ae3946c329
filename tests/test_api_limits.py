"""Token and size before the body, over a real uvicorn on 127.0.0.1 (issue 9, item 1).

A 10 MB JSON body used to be read and parsed before the token was checked: 434 ms of
holding the GIL, the control thread's cycle stalled and the PLC's 200 ms watchdog tripped.
Here a thread ticking every 20 ms stands in for the control cycle (the service itself is
never started: no crane is needed to be refused), the client sending the body is a
process of its own (as it would be), and an outermost middleware counts the body bytes
anything in the app read.

Why a worst gap under 60 ms: that is three cycle periods, a margin for a shared 2-core
machine's scheduling, still well inside the soft-PLC's 200 ms watchdog, and far below what
parsing the body cost (a 10 MB parse holds the GIL for 434 ms, so even a 1 MB one would
break the bound). Each figure is the quietest of up to three tries: other engineers' work
on the machine can delay any thread now and then, a parse in the server delays every try.
(Measured before the guard, here: 401 after 126-192 ms with the whole body read and an
84-130 ms gap; with the token, 422 after 7-8.5 s, a 73 MB answer and a 2 s gap.)
"""

from __future__ import annotations

import asyncio
import json
import logging
from collections.abc import AsyncIterator
from dataclasses import dataclass, field
from pathlib import Path

import httpx
import pytest
from fastapi import FastAPI
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from gateway.api.app import create_app
from gateway.api.guard import MAX_BODY_BYTES
from gateway.api.server import MAX_HEAD_BYTES, ApiServer
from gateway.planning.solve_tables import MAX_GRID_POINTS
from tests import loopback_http
from tests.api_support import AUTH, TOKEN, offline_service, serving
from tests.cycle_probe import TickProbe
from tests.tiers import WALL_CLOCK

pytestmark = [pytest.mark.protocol, WALL_CLOCK]

BIG = 10 * 1024 * 1024
WORST_GAP_S = 0.060
ANSWER_S = 0.1  # "in milliseconds": far below the 434 ms a parse took
TRIES = 3
JSON = {"Content-Type": "application/json"}


@dataclass
class Received:
    """The body bytes the app read, one count per request it was called for."""

    per_request: list[int] = field(default_factory=list)


class BodyMeter:
    """Outermost middleware: counts the body bytes the app (guard and all) pulled in."""

    def __init__(self, app: ASGIApp, received: Received) -> None:
        self.app = app
        self.received = received

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        counts = self.received.per_request
        index = len(counts)
        counts.append(0)

        async def counted() -> Message:
            message = await receive()
            if message["type"] == "http.request":
                counts[index] += len(message.get("body", b""))
            return message

        await self.app(scope, counted, send)


@pytest.fixture
def received() -> Received:
    return Received()


async def metered_app(folder: Path, received: Received, token: str | None) -> FastAPI:
    app = create_app(offline_service(folder), token, folder)
    app.add_middleware(BodyMeter, received=received)
    return app


@pytest.fixture
async def server(tmp_path: Path, received: Received) -> AsyncIterator[ApiServer]:
    async with serving(await metered_app(tmp_path, received, TOKEN)) as running:
        yield running


async def put_while_ticking(
    port: int,
    received: Received,
    headers: dict[str, str],
    size: int,
    *,
    chunk: int = 65536,
    chunked: bool = False,
) -> tuple[loopback_http.Answer, TickProbe]:
    """PUT config/crane with a ``size``-byte JSON body, the tick probe running meanwhile.

    The quietest of up to ``TRIES``: other work on a shared machine can delay any thread
    now and then, while a parse in the server would delay every try.
    """
    tries: list[tuple[loopback_http.Answer, TickProbe]] = []
    while len(tries) < TRIES:
        async with loopback_http.client_process(
            port,
            "PUT",
            "/api/v1/config/crane",
            {**JSON, **headers},
            size,
            chunk=chunk,
            chunked=chunked,
        ) as send:
            with TickProbe() as probe:
                answer = await send()
                await asyncio.sleep(0.2)  # whatever the server still does with the connection
        tries.append((answer, probe))
        if probe.worst_gap_s < WORST_GAP_S and answer.after_s < ANSWER_S:
            break
    answer, probe = min(tries, key=lambda t: t[1].worst_gap_s)
    print(
        f"answer {answer.status} after {answer.after_s * 1000:.1f} ms, "
        f"{answer.sent} bytes sent by then, worst tick gap {probe.worst_gap_s * 1000:.1f} ms "
        f"(best of {len(tries)})"
    )
    return answer, probe


async def test_an_unauthenticated_10_mb_put_is_refused_unread(
    server: ApiServer, received: Received
) -> None:
    answer, probe = await put_while_ticking(
        server.port, received, {"Content-Length": str(BIG)}, BIG
    )
    assert answer.status == 401
    assert 'www-authenticate: bearer realm="crane-gateway"' in answer.head.lower()
    assert set(received.per_request) == {0}, "the guard answered from the headers alone"
    assert answer.after_s < ANSWER_S
    assert probe.worst_gap_s < WORST_GAP_S and probe.ticks > 0


async def test_an_authenticated_10_mb_put_is_413_unread(
    server: ApiServer, received: Received
) -> None:
    answer, probe = await put_while_ticking(
        server.port, received, {**AUTH, "Content-Length": str(BIG)}, BIG
    )
    assert answer.status == 413
    assert set(received.per_request) == {0}
    assert answer.after_s < ANSWER_S
    assert probe.worst_gap_s < WORST_GAP_S


async def test_a_chunked_body_is_cut_off_at_the_limit(
    server: ApiServer, received: Received
) -> None:
    answer, probe = await put_while_ticking(
        server.port, received, AUTH, BIG, chunk=16384, chunked=True
    )
    assert answer.status == 413
    assert all(MAX_BODY_BYTES < n <= MAX_BODY_BYTES + 65536 for n in received.per_request)
    assert answer.after_s < ANSWER_S
    assert probe.worst_gap_s < WORST_GAP_S


async def test_a_read_only_gateway_refuses_unread(tmp_path: Path, received: Received) -> None:
    async with serving(await metered_app(tmp_path, received, None)) as server:
        headers = {**AUTH, "Content-Length": str(BIG)}
        answer, _probe = await put_while_ticking(server.port, received, headers, BIG)
    assert answer.status == 403 and set(received.per_request) == {0}


async def test_a_body_just_under_the_limit_does_not_stall_the_cycle(
    server: ApiServer, received: Received
) -> None:
    """The worst a client with the token can send: parsed, and refused naming the fields."""
    headers = {**AUTH, "Content-Length": str(MAX_BODY_BYTES)}
    answer, probe = await put_while_ticking(server.port, received, headers, MAX_BODY_BYTES)
    assert answer.status == 422 and set(received.per_request) == {MAX_BODY_BYTES}
    assert probe.worst_gap_s < WORST_GAP_S


def largest_legitimate_body() -> bytes:
    """An ERL solve for a proposed crane on the longest grid, indented as a person might."""
    grid = [round(0.3 + 0.0123456789012345 * i, 15) for i in range(MAX_GRID_POINTS)]
    crane = {
        "l_p": 0.3333333333333333,
        "l_2": 0.2222222222222222,
        "m1": 1.1111111111111112,
        "m2": 5.555555555555555,
        "g": 9.81,
        "l1_min": 0.3,
        "l1_max": 1.2222222222222223,
        "v_max": 0.17777777777777778,
        "a_max": 0.4444444444444444,
    }
    request = {
        "grid": grid,
        "crane": crane,
        "fitness": "itae",
        "relation": "both",
        "seed": 123456789,
        "target_ratio": 0.0003,
        "payload_id": 15,  # no such payload: refused by the route, after the guard let it by
        "apply": True,
    }
    return json.dumps(request, indent=4).encode()


async def test_the_largest_legitimate_body_passes_the_guard_even_chunked(
    server: ApiServer, received: Received
) -> None:
    body = largest_legitimate_body()
    print(f"largest legitimate body: {len(body)} bytes, limit {MAX_BODY_BYTES}")
    assert len(body) * 8 < MAX_BODY_BYTES, "ample room for what a client may add"
    for chunked in (False, True):
        headers = {**JSON, **AUTH}
        if not chunked:
            headers["Content-Length"] = str(len(body))
        answer = await asyncio.to_thread(
            loopback_http.request,
            server.port,
            "POST",
            "/api/v1/erl/solve",
            headers,
            loopback_http.chunks(body, 1000),
            chunked=chunked,
        )
        assert answer.status == 422, answer.head  # refused by the route, having read it all
    assert received.per_request == [len(body), len(body)]


async def test_an_oversized_head_is_refused_by_uvicorn(
    server: ApiServer, received: Received
) -> None:
    """h11 bounds the head it buffers while incomplete: one that does not arrive in a single
    read (asyncio reads up to 256 KiB) past ``MAX_HEAD_BYTES`` is refused."""
    headers = {"X-Padding": "x" * (20 * MAX_HEAD_BYTES)}
    answer = await asyncio.to_thread(
        loopback_http.request, server.port, "GET", "/api/v1/health", headers, []
    )
    assert answer.status == 400 and received.per_request == [], "the app was never called"


async def test_refusals_are_logged_rate_limited(
    tmp_path: Path, received: Received, caplog: pytest.LogCaptureFixture
) -> None:
    caplog.set_level(logging.WARNING, logger="gateway.api")
    async with (
        serving(await metered_app(tmp_path, received, TOKEN)) as server,
        httpx.AsyncClient(base_url=server.url) as client,
    ):
        for _ in range(50):
            assert (await client.post("/api/v1/stop")).status_code == 401
    refusals = [r.getMessage() for r in caplog.records if r.name == "gateway.api"]
    # the first one, then the count, told when the app shut down (uvicorn ran its lifespan)
    assert len(refusals) == 2, refusals
    assert refusals[0].startswith("refused 401: POST /api/v1/stop from 127.0.0.1")
    assert "[49 more like this in" in refusals[1]
