"""The clients of bench/api_siege.py, each run as a process of its own on loopback.

    python bench/siege_clients.py siege URL --seconds S
    python bench/siege_clients.py probe URL --seconds S

``siege``: 100 connections that each send half a request head and then nothing; one the
server closes is opened again at once (an attacker holding 100). It prints one line once
all 100 are open, then for ``--seconds``, then one JSON line of what it did.
``probe``: every 0.25 s a ``POST /api/v1/stop`` with the bench's operator token and a
``GET /api/v1/health``, each on a fresh connection (a REST client pressing stop, a
container health check); every 0.1 s a ``GET /api/v1/health`` on one kept-alive
connection. One JSON line: each request's status (0: no answer) and seconds.
Bounded in count and time, stops by itself; light imports, so that it starts at once.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import time
from collections import Counter
from urllib.parse import urlsplit

import httpx

HALF_OPEN = 100
PROBE_PERIOD_S = 0.25
KEPT_PERIOD_S = 0.1
HALF_HEAD = b"GET /api/v1/state HTTP/1.1\r\nHost: gateway\r\nUser-Agent: siege\r\n"
STOP = "/api/v1/stop"
HEALTH = "/api/v1/health"


async def held(
    host: str, port: int, until: float, counts: Counter[str], all_open: asyncio.Event
) -> None:
    """One half-open connection, opened again whenever the server closes it."""
    while time.monotonic() < until:
        try:
            reader, writer = await asyncio.open_connection(host, port)
        except OSError:
            counts["connect_failed"] += 1
            await asyncio.sleep(0.01)
            continue
        counts["opened"] += 1
        if counts["opened"] == HALF_OPEN:
            all_open.set()
        writer.write(HALF_HEAD)
        try:
            answer = await asyncio.wait_for(reader.read(), max(0.0, until - time.monotonic()))
            counts["closed_by_server"] += 1
            if answer.startswith(b"HTTP/1.1 408"):
                counts["answered_408"] += 1
        except (TimeoutError, OSError):
            pass
        writer.close()


async def siege(url: str, seconds: float, _token: str) -> dict[str, object]:
    parts = urlsplit(url)
    until = time.monotonic() + seconds
    counts: Counter[str] = Counter()
    all_open = asyncio.Event()
    host, port = parts.hostname or "", parts.port or 80
    holders = [
        asyncio.create_task(held(host, port, until, counts, all_open)) for _ in range(HALF_OPEN)
    ]
    await asyncio.wait_for(all_open.wait(), seconds)
    print(f"siege: {counts['opened']} connections opened", flush=True)
    await asyncio.gather(*holders)
    return dict(counts)


async def timed(client: httpx.AsyncClient, method: str, path: str) -> tuple[int, float]:
    start = time.perf_counter()
    try:
        status = (await client.request(method, path)).status_code
    except httpx.HTTPError:
        status = 0
    return status, time.perf_counter() - start


async def probe(url: str, seconds: float, token: str) -> dict[str, object]:
    """Stop and health on fresh connections, health on a kept-alive one; answers and times."""
    auth = {"Authorization": f"Bearer {token}"}
    fresh_limits = httpx.Limits(max_keepalive_connections=0)
    results: dict[str, list[tuple[int, float]]] = {"stop": [], "fresh": [], "kept": []}
    until = time.monotonic() + seconds
    async with (
        httpx.AsyncClient(base_url=url, timeout=5.0, limits=fresh_limits, headers=auth) as fresh,
        httpx.AsyncClient(base_url=url, timeout=5.0) as kept,
    ):

        async def every(
            period: float, name: str, client: httpx.AsyncClient, method: str, path: str
        ) -> None:
            next_at = time.monotonic()
            while next_at < until:
                await asyncio.sleep(max(0.0, next_at - time.monotonic()))
                results[name].append(await timed(client, method, path))
                next_at += period

        await kept.get(HEALTH)  # the connection's first request: not a kept-alive one
        await asyncio.gather(
            every(PROBE_PERIOD_S, "stop", fresh, "POST", STOP),
            every(PROBE_PERIOD_S, "fresh", fresh, "GET", HEALTH),
            every(KEPT_PERIOD_S, "kept", kept, "GET", HEALTH),
        )
    return {name: [[status, round(s, 6)] for status, s in rows] for name, rows in results.items()}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("role", choices=("siege", "probe"))
    parser.add_argument("url")
    parser.add_argument("--seconds", type=float, required=True)
    parser.add_argument("--token", default="", help="probe: the operator's token for stop")
    args = parser.parse_args()
    host = urlsplit(args.url).hostname or ""
    if host not in ("127.0.0.1", "::1", "localhost"):
        raise SystemExit(f"loopback only, not {host!r}")
    role = siege if args.role == "siege" else probe
    result = asyncio.run(role(args.url, min(args.seconds, 600.0), args.token))
    print(json.dumps(result), flush=True)


if __name__ == "__main__":
    main()
