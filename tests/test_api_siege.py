"""The API under siege, over a real uvicorn on 127.0.0.1 (issue 17, items 1 and 2).

100 connections that send half a request head and then nothing made every request 503,
the operator's stop and ``/health`` included, for as long as they were held; and every
request after the first on a kept-alive connection waited 40-50 ms for the client's
delayed ACK, because the accepted sockets lacked TCP_NODELAY. Here the server is the one
``crane-gateway run`` serves (``ApiServer`` with its stop door), on ports the OS chose;
the stop and health checks run against a real gateway service on the soft-PLC, as they
answer 503 without a cycle. The short version of bench/api_siege.py (which holds the
siege 60 s beside 200 req/s).
"""

from __future__ import annotations

import asyncio
import json
import socket
import sys
import time
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from pathlib import Path
from typing import Any

import httpx
import pytest

from gateway.api import admission, http_protocol, stop_door
from gateway.api.app import create_app
from gateway.api.server import ApiServer
from gateway.audit import DEFAULT_NAME as AUDIT_NAME
from gateway.audit import read_audit
from tests.api_support import (
    AUTH,
    TOKEN,
    SoftPlcProcess,
    offline_service,
    profile_copy,
    serving,
    started_service,
)
from tests.fault_matrix_table import ROWS_KEY, Row
from tests.host_faults import ATTEMPTS, HostStall
from tests.sim_support import until
from tests.tiers import WALL_CLOCK

pytestmark = [pytest.mark.protocol, WALL_CLOCK]

CLIENTS = Path(__file__).resolve().parents[1] / "bench" / "siege_clients.py"
HALF_HEAD = b"GET /api/v1/state HTTP/1.1\r\nHost: 127.0.0.1\r\n"
SIEGE_S = 3.0
PROBE_PERIOD_S = 0.25
STOP_BOUND_S = 1.0  # the bench judges 100 ms on a quiet host; here: answered, not starved
DOOR_STOP_WITHIN_S = 0.100  # issue 17's bound for stop, held through the door, plus...
# ...this many times what a bare responder in a process of its own (the floor) took at about
# the same moment (the probe's same tick, or the one before or after): a busy host slows
# both. On this host, at load average 4-9, a stop through the door took 2-5 times the
# floor's answer; when quiet the floor answers in 1-5 ms.
HOST_FACTOR = 5
FLOOR_SLOW_S = 0.020  # a floor answer this slow: the host was busy in that window


@asynccontextmanager
async def siege(url: str, seconds: float) -> AsyncIterator[dict[str, int]]:
    """bench/siege_clients.py's siege, from a process of its own (an attacker's connections
    are not the server's work): 100 connections, each sending half a head and then
    nothing, one the server closes opened again at once. Entered once all 100 are open;
    yields what it did, filled in once it is over."""
    process = await asyncio.create_subprocess_exec(
        sys.executable,
        str(CLIENTS),
        "siege",
        url,
        "--seconds",
        str(seconds),
        stdout=asyncio.subprocess.PIPE,
    )
    assert process.stdout is not None
    result: dict[str, int] = {}
    try:
        print((await asyncio.wait_for(process.stdout.readline(), 30)).decode().strip())
        yield result
        out, _ = await asyncio.wait_for(process.communicate(), seconds + 10)
        result.update(json.loads(out))
    finally:
        if process.returncode is None:
            process.kill()
            await process.wait()


@pytest.fixture
async def gateway(tmp_path: Path) -> AsyncIterator[ApiServer]:
    """The API of a real gateway service (soft-PLC, cycle and all), served as in production."""
    plc = SoftPlcProcess()
    await asyncio.to_thread(plc.start)
    try:
        profile = profile_copy(tmp_path, plc.port)
        async with (
            started_service(profile) as service,
            serving(create_app(service, TOKEN, tmp_path), door=True) as server,
        ):
            assert server.door is not None
            print(f"API on 127.0.0.1:{server.port}, stop door on 127.0.0.1:{server.door.port}")
            yield server
    finally:
        await asyncio.to_thread(plc.stop)


@pytest.fixture
async def offline(tmp_path: Path) -> AsyncIterator[ApiServer]:
    """The API of a gateway that is never started: enough for the transport's behaviour."""
    async with serving(create_app(offline_service(tmp_path), TOKEN, tmp_path)) as server:
        print(f"API on 127.0.0.1:{server.port}")
        yield server


async def timed(
    client: httpx.AsyncClient, method: str, path: str, headers: dict[str, str] | None = None
) -> tuple[int, float]:
    """The status (0: no answer) and the seconds it took."""
    start = time.perf_counter()
    try:
        status = (await client.request(method, path, headers=headers)).status_code
    except httpx.HTTPError:
        status = 0
    return status, time.perf_counter() - start


async def test_stop_and_health_answer_while_100_half_open_connections_are_held(
    gateway: ApiServer, pytestconfig: pytest.Config
) -> None:
    fresh = httpx.Limits(max_keepalive_connections=0)  # each probe connects anew
    stops: list[tuple[int, float]] = []
    healths: list[tuple[int, float]] = []
    async with httpx.AsyncClient(base_url=gateway.url, timeout=5.0, limits=fresh) as client:
        # Once before: the first stop opens the audit log, the first request warms the app.
        assert (await timed(client, "POST", "/api/v1/stop", AUTH))[0] == 202
        async with siege(gateway.url, SIEGE_S + 1.0) as attacked:
            end = time.monotonic() + SIEGE_S
            while time.monotonic() < end:
                stops.append(await timed(client, "POST", "/api/v1/stop", AUTH))
                healths.append(await timed(client, "GET", "/api/v1/health"))
                await asyncio.sleep(PROBE_PERIOD_S)
    worst_ms = max(s for _, s in stops + healths) * 1e3
    print(
        f"{len(stops)} stops {sorted({st for st, _ in stops})}, {len(healths)} health checks "
        f"{sorted({st for st, _ in healths})}, slowest {worst_ms:.1f} ms; siege {attacked}; "
        f"stops {[round(s * 1e3) for _, s in stops]} ms"
    )
    ok = all(st == 202 for st, _ in stops) and all(st == 200 for st, _ in healths)
    pytestconfig.stash.setdefault(ROWS_KEY, []).append(
        Row(
            case="100 half-open connections held (issue 17.1)",
            transport="http",
            expected="stop 202, /health 200",
            observed=(
                f"{sum(st == 202 for st, _ in stops)}/{len(stops)} stops 202, "
                f"{sum(st == 200 for st, _ in healths)}/{len(healths)} health 200, "
                f"slowest {worst_ms:.0f} ms"
            ),
            time_to_fault_ms=None,
            bound_ms=STOP_BOUND_S * 1e3,
            safe_outputs=None,
            recovered=ok,
        )
    )
    assert ok, (stops, healths)
    assert worst_ms < STOP_BOUND_S * 1e3
    assert attacked["closed_by_server"] > 0, "the server bounds the connections waiting"


@asynccontextmanager
async def bare_responder(seconds: float) -> AsyncIterator[str]:
    """bench/siege_clients.py's bare responder, in a process of its own: its URL."""
    process = await asyncio.create_subprocess_exec(
        *(sys.executable, str(CLIENTS), "bare", "http://127.0.0.1:0", "--seconds", str(seconds)),
        stdout=asyncio.subprocess.PIPE,
    )
    assert process.stdout is not None
    try:
        line = (await asyncio.wait_for(process.stdout.readline(), 30)).decode()
        yield line.split("listening on ")[1].strip()
    finally:
        if process.returncode is None:
            process.kill()
            await process.wait()


async def probed(server: ApiServer, floor: str, seconds: float) -> dict[str, dict[str, Any]]:
    """bench/siege_clients.py's probe, from a process of its own (so that its times are not
    this event loop's, which serves the main port), on the main port, the door and the
    floor at the same moments."""
    assert server.door is not None
    process = await asyncio.create_subprocess_exec(
        *(sys.executable, str(CLIENTS), "probe", server.url, "--seconds", str(seconds)),
        *("--token", TOKEN, "--door", server.door.url, "--floor", floor),
        stdout=asyncio.subprocess.PIPE,
    )
    out, _ = await asyncio.wait_for(process.communicate(), seconds + 30)
    result: dict[str, dict[str, Any]] = json.loads(out.decode().splitlines()[-1])
    return result


def floor_near(floor: dict[str, list[list[float]]], tick: int) -> float:
    """The slowest of the floor's answers on fresh connections (the stop's and the health
    check's, which keep the stop's ticks) at ``tick`` and the ticks beside it."""
    rows = (floor["stop"], floor["fresh"])
    near = [s for answers in rows for _, s in answers[max(tick - 1, 0) : tick + 2]]
    return max(near, default=0.0)


@pytest.mark.flaky(reruns=ATTEMPTS - 1, only_rerun=[HostStall.__name__])
async def test_stop_through_the_door_answers_in_time_while_the_main_port_is_besieged(
    gateway: ApiServer, pytestconfig: pytest.Config
) -> None:
    """100 half-open connections on the main port: every stop through the door 202 within
    100 ms (plus ``HOST_FACTOR`` times what the floor took at about that moment), every
    health check through it 200. A stop later than that, in a window where the floor was
    slow at other moments, runs the test again (a busy host's slowness is not always at
    the same instant for two processes); one in a window where the floor was never slow
    fails it at once. A health check is 503, rightly, while the
    cycle itself has not run for 0.5 s: where the cycle missed slots meanwhile (a host that
    starved even its real-time process), that too runs the test again."""
    assert gateway.door is not None
    service = gateway.server.config.app.state.api.service
    missed_before = service.snapshot().cycle.missed_slots
    async with httpx.AsyncClient(base_url=gateway.door.url, timeout=5.0) as client:
        # Once before: the first stop opens the audit log, the first request warms the app.
        assert (await timed(client, "POST", "/api/v1/stop", AUTH))[0] == 202
    async with (
        bare_responder(SIEGE_S + 30) as floor,
        siege(gateway.url, SIEGE_S + 3.0) as attacked,
    ):
        answers = await probed(gateway, floor, SIEGE_S)
    missed = service.snapshot().cycle.missed_slots - missed_before
    door, main, bare = answers["door"], answers["main"], answers["floor"]
    stops = [(int(status), float(s)) for status, s in door["stop"]]
    healths = [int(status) for status, _ in [*door["fresh"], *door["kept"]]]
    floor_s = [floor_near(bare, tick) for tick in range(len(stops))]
    late = [i for i, (_, s) in enumerate(stops) if s > DOOR_STOP_WITHIN_S]
    host_slow = [i for i in late if stops[i][1] <= DOOR_STOP_WITHIN_S + HOST_FACTOR * floor_s[i]]
    unexcused = [i for i in late if i not in host_slow]
    floor_slow = [i for i, s in enumerate(floor_s) if s > FLOOR_SLOW_S]

    def ms(rows: list[list[float]]) -> list[int]:
        return [round(s * 1e3) for _, s in rows]

    print(
        f"through the door: {len(stops)} stops {sorted({st for st, _ in stops})} "
        f"{ms(door['stop'])} ms, health {sorted(set(healths))}; the main port's stops "
        f"{ms(main['stop'])} ms; the floor's {ms(bare['stop'])} ms; late {late}, of them "
        f"within the floor's allowance {host_slow}; the cycle missed {missed} slots; "
        f"siege {attacked}"
    )
    stops_ok = all(st == 202 for st, _ in stops)
    ok = stops_ok and all(st == 200 for st in healths)
    if stops_ok and not ok and missed:
        raise HostStall(f"health {sorted(set(healths))} while the cycle missed {missed} slots")
    if ok and unexcused and floor_slow:
        raise HostStall(f"stops {unexcused} late, the floor slow at ticks {floor_slow}")
    pytestconfig.stash.setdefault(ROWS_KEY, []).append(
        Row(
            case="stop door, 100 half-open on the main port (issue 17.1)",
            transport="http",
            expected="stop 202 within 100 ms, /health 200",
            observed=(
                f"{sum(st == 202 for st, _ in stops)}/{len(stops)} stops 202, "
                f"{len(stops) - len(late)} within 100 ms ({len(host_slow)} late with the "
                f"host), {sum(st == 200 for st in healths)}/{len(healths)} health 200"
            ),
            time_to_fault_ms=None,
            bound_ms=DOOR_STOP_WITHIN_S * 1e3,
            safe_outputs=None,
            recovered=ok and not unexcused,
        )
    )
    assert ok, (door["stop"], healths)
    assert not unexcused, f"stops {unexcused} late through the door, the floor never slow"
    assert max(s for _, s in stops) < STOP_BOUND_S
    assert attacked["closed_by_server"] > 0, "the siege was on"


async def test_the_door_serves_only_stop_and_health(gateway: ApiServer, tmp_path: Path) -> None:
    """Anything else gets 404 from the door without reaching the app; stop is authenticated
    and audited there as on the main port (the same audit log)."""
    assert gateway.door is not None
    async with httpx.AsyncClient(base_url=gateway.door.url, timeout=5.0) as client:
        state = await client.get("/api/v1/state")
        anonymous = await client.post("/api/v1/stop")
        stop = await client.post("/api/v1/stop", headers=AUTH)
        health = await client.get("/api/v1/health")
    print(f"state {state.status_code} {state.text!r}; stop {stop.status_code} {stop.text!r}")
    assert state.status_code == 404 and "only POST /api/v1/stop" in state.text
    assert anonymous.status_code == 401
    assert stop.status_code == 202 and health.status_code == 200
    lines = [
        r for r in read_audit(tmp_path / AUDIT_NAME) if r.request == stop.headers["x-request-id"]
    ]
    assert [(r.who, r.outcome, r.status) for r in lines] == [
        ("admin", "intent", None),
        ("admin", "done", 202),
    ]


async def test_the_switch_interval_is_short_while_the_door_serves(tmp_path: Path) -> None:
    """The door's thread waits at most this long for the GIL at each of its system calls
    while the main thread is busy (``stop_door`` says why); the interpreter's own value
    comes back when it stops."""
    before = sys.getswitchinterval()
    async with serving(create_app(offline_service(tmp_path), TOKEN, tmp_path), door=True):
        during = sys.getswitchinterval()
    print(f"switch interval {before * 1e3:g} ms, {during * 1e3:g} ms while the door serves")
    assert during == min(stop_door.SWITCH_INTERVAL_S, before)
    assert sys.getswitchinterval() == before


async def test_a_slow_loris_head_is_closed_with_408_at_its_deadline(offline: ApiServer) -> None:
    """One byte every 0.25 s keeps a per-read timer alive; the head's deadline is not one."""
    reader, writer = await asyncio.open_connection("127.0.0.1", offline.port)
    first = time.monotonic()
    writer.write(HALF_HEAD)
    answer = b""
    while time.monotonic() - first < 3 * http_protocol.HEAD_TIMEOUT_S:
        try:
            answer = await asyncio.wait_for(reader.read(), 0.25)
            break
        except TimeoutError:
            writer.write(b"X")
    closed_after = time.monotonic() - first
    writer.close()
    print(f"closed after {closed_after:.2f} s: {answer[:40]!r}")
    assert answer.startswith(b"HTTP/1.1 408 ")
    assert http_protocol.HEAD_TIMEOUT_S <= closed_after < http_protocol.HEAD_TIMEOUT_S + 0.5


async def test_past_the_bound_on_heads_in_progress_the_oldest_is_closed(
    offline: ApiServer,
) -> None:
    """``MAX_PENDING_HEADS`` half heads, then one more once they are old enough: the first
    is closed (without an answer, long before its head deadline), the others stay."""
    held: list[tuple[asyncio.StreamReader, asyncio.StreamWriter]] = []
    for _ in range(http_protocol.MAX_PENDING_HEADS):
        reader, writer = await asyncio.open_connection("127.0.0.1", offline.port)
        writer.write(HALF_HEAD)
        await writer.drain()
        held.append((reader, writer))
        await asyncio.sleep(0.005)  # each head begun after the one before
    await asyncio.sleep(http_protocol.EVICT_AFTER_S + 0.1)
    start = time.monotonic()
    extra = await asyncio.open_connection("127.0.0.1", offline.port)
    extra[1].write(HALF_HEAD)
    oldest = await asyncio.wait_for(held[0][0].read(), 1.0)
    closed_after = time.monotonic() - start
    still_open = [not reader.at_eof() for reader, _ in held[1:]]
    for _, writer in [*held, extra]:
        writer.close()
    print(f"the oldest closed {closed_after * 1e3:.0f} ms after the extra head began")
    assert oldest == b"" and closed_after < http_protocol.HEAD_TIMEOUT_S / 2
    assert all(still_open)


async def test_past_the_connection_limit_only_stop_and_health_reach_the_app(
    offline: ApiServer,
) -> None:
    """4 idle kept-alive connections fill a limit of 4; then a read gets uvicorn's own 503
    (text), while stop and health reach the app (its JSON: this gateway never started, so
    both answer its own 503) on a connection closed after the answer."""
    offline.server.config.limit_concurrency = 4  # read by each new connection
    limit = httpx.Limits(max_connections=1)
    holders = [httpx.AsyncClient(base_url=offline.url, limits=limit) for _ in range(4)]
    try:
        for holder in holders:
            assert (await holder.get("/api/v1/state")).status_code == 200
        fresh = httpx.Limits(max_keepalive_connections=0)
        async with httpx.AsyncClient(base_url=offline.url, limits=fresh) as client:
            read = await client.get("/api/v1/state")
            stop = await client.post("/api/v1/stop", headers=AUTH)
            health = await client.get("/api/v1/health")
    finally:
        for holder in holders:
            await holder.aclose()
    print(f"read {read.status_code} {read.text!r}; stop {stop.text!r}; health {health.text!r}")
    assert read.status_code == 503 and read.text == "Service Unavailable"
    for answer in (stop, health):
        assert answer.headers["content-type"] == "application/json", answer.text
        assert answer.headers["connection"] == "close"


async def test_a_body_that_stops_coming_is_closed_at_its_deadline(
    offline: ApiServer, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(http_protocol, "BODY_TIMEOUT_S", 0.5)
    reader, writer = await asyncio.open_connection("127.0.0.1", offline.port)
    head = (
        "PUT /api/v1/config/shaping HTTP/1.1\r\nHost: 127.0.0.1\r\n"
        f"Authorization: Bearer {TOKEN}\r\nContent-Type: application/json\r\n"
        "Content-Length: 100\r\n\r\n"
    )
    writer.write(head.encode() + b'{"method": ')
    start = time.monotonic()
    answer = await asyncio.wait_for(reader.read(), 3.0)
    closed_after = time.monotonic() - start
    writer.close()
    print(f"closed after {closed_after:.2f} s: {answer[:40]!r}")
    assert answer.startswith(b"HTTP/1.1 408 ")
    assert 0.5 <= closed_after < 1.0


async def test_a_connection_that_sends_nothing_is_closed_after_the_keep_alive_time(
    offline: ApiServer,
) -> None:
    offline.server.config.timeout_keep_alive = 1  # read by each new connection
    # timed from before the connect: the server arms its timer when it accepts, which can
    # be before this coroutine resumes (seen in CI: closed after 0.997 s from after it)
    start = time.monotonic()
    reader, writer = await asyncio.open_connection("127.0.0.1", offline.port)
    answer = await asyncio.wait_for(reader.read(), 3.0)
    closed_after = time.monotonic() - start
    writer.close()
    assert answer == b"" and 1.0 <= closed_after < 1.5


async def test_accepted_connections_have_tcp_nodelay(
    offline: ApiServer, pytestconfig: pytest.Config
) -> None:
    """Checked on the server's side of the connection, then what it is for: the second and
    later requests on a kept-alive connection (printed beside fresh ones, not judged: the
    bench judges the 5 ms on a quiet host)."""
    kept: list[float] = []
    async with httpx.AsyncClient(base_url=offline.url, timeout=5.0) as client:
        await client.get("/api/v1/state")
        (connection,) = offline.server.server_state.connections
        sock = connection.transport.get_extra_info("socket")  # type: ignore[attr-defined]
        nodelay = sock.getsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY)
        for _ in range(20):
            kept.append((await timed(client, "GET", "/api/v1/state"))[1])
    fresh_limits = httpx.Limits(max_keepalive_connections=0)
    async with httpx.AsyncClient(base_url=offline.url, limits=fresh_limits) as client:
        fresh = [(await timed(client, "GET", "/api/v1/state"))[1] for _ in range(20)]
    kept_ms, fresh_ms = sorted(kept)[10] * 1e3, sorted(fresh)[10] * 1e3
    print(f"TCP_NODELAY {nodelay}; median kept-alive {kept_ms:.1f} ms, fresh {fresh_ms:.1f} ms")
    pytestconfig.stash.setdefault(ROWS_KEY, []).append(
        Row(
            case="second request on a kept-alive connection (issue 17.2)",
            transport="http",
            expected="TCP_NODELAY on the accepted socket",
            observed=(
                f"TCP_NODELAY {'on' if nodelay else 'off'}; median {kept_ms:.1f} ms kept-alive, "
                f"{fresh_ms:.1f} ms fresh"
            ),
            time_to_fault_ms=None,
            bound_ms=None,
            safe_outputs=None,
            recovered=bool(nodelay),
        )
    )
    assert nodelay


async def held_in_the_app(port: int) -> tuple[asyncio.StreamReader, asyncio.StreamWriter]:
    """A request the app is serving and cannot answer yet: a PUT whose head has come and
    whose body has not (a slow client), so it stays in flight until its body ends."""
    reader, writer = await asyncio.open_connection("127.0.0.1", port)
    writer.write(
        (
            "PUT /api/v1/config/shaping HTTP/1.1\r\nHost: 127.0.0.1\r\n"
            f"Authorization: Bearer {TOKEN}\r\nContent-Type: application/json\r\n"
            "Content-Length: 100\r\n\r\n"
        ).encode()
    )
    await writer.drain()
    return reader, writer


async def test_past_the_bound_on_requests_in_flight_stop_and_health_are_still_answered(
    gateway: ApiServer, monkeypatch: pytest.MonkeyPatch
) -> None:
    """2 slow PUTs fill a bound of 2: a read gets 503 with Retry-After at once, stop 202 and
    health 200 from the app; an open telemetry stream does not hold a place (it is in
    flight only until its head); once one PUT is over, reads are served again."""
    monkeypatch.setattr(admission, "MAX_IN_FLIGHT", 2)
    async with (
        httpx.AsyncClient(base_url=gateway.url, timeout=5.0) as client,
        client.stream("GET", "/api/v1/telemetry/stream") as stream,
    ):
        assert stream.status_code == 200
        held = [await held_in_the_app(gateway.port) for _ in range(2)]
        try:
            await until(lambda: in_flight(gateway) == 2, 5, "both PUTs in the app")
            read = await client.get("/api/v1/state")
            stop = await timed(client, "POST", "/api/v1/stop", AUTH)
            health = await timed(client, "GET", "/api/v1/health")
            held[0][1].write(b" " * 100)  # its body complete: the app answers it
            answered = (await held[0][0].readline()).decode().strip()
            await until(lambda: in_flight(gateway) == 1, 5, "its place given back")
            again = await client.get("/api/v1/state")
        finally:
            for _, writer in held:
                writer.close()
    print(
        f"read {read.status_code} {read.headers.get('retry-after')!r} {read.text!r}; stop "
        f"{stop}; health {health}; the PUT answered {answered!r}; read again {again.status_code}"
    )
    assert read.status_code == 503 and read.headers["retry-after"] == "1"
    assert read.text == admission.BUSY.decode()
    assert stop[0] == 202 and health[0] == 200
    assert answered.startswith("HTTP/1.1 ") and not answered.startswith("HTTP/1.1 503")
    assert again.status_code == 200


def in_flight(server: ApiServer) -> int:
    state = server.server.server_state
    assert isinstance(state, http_protocol.GuardedState)
    return state.in_flight.count
