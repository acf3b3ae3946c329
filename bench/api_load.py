"""REST load for bench/cycle.py, from a process of its own: reads, live streams, big bodies.

    python bench/api_load.py URL --seconds S [--rate 200] [--streams 50] [--big-mb 10]

(``--streams 0`` / ``--big-mb 0``: reads only.)
For ``--seconds``: GET requests at ``--rate`` per second over the read endpoints (at most
64 in flight: a slow server gets fewer, never a pile-up), ``--streams`` telemetry streams
held open and read, and every ``--big-period`` seconds one unauthenticated PUT with a
``--big-mb`` MB JSON body (a list of zeros: the slowest thing to parse per byte that a
client can send a JSON API). Prints one JSON line of what was sent and answered.
Loopback only, bounded in count and time, stops by itself.
"""

from __future__ import annotations

import argparse
import asyncio
import ipaddress
import json
import time
from collections import Counter
from urllib.parse import urlsplit

import httpx

READS = ("/api/v1/state", "/api/v1/telemetry?limit=50", "/api/v1/health", "/metrics")
IN_FLIGHT = 64


async def reads(url: str, rate: float, until: float, result: dict[str, object]) -> None:
    limits = httpx.Limits(max_connections=16)
    async with httpx.AsyncClient(base_url=url, timeout=5.0, limits=limits) as client:
        codes: Counter[int] = Counter()
        busy: Counter[str] = Counter()
        tasks: set[asyncio.Task[None]] = set()

        async def one(n: int) -> None:
            try:
                response = await client.get(READS[n % len(READS)])
                codes[response.status_code] += 1
                if response.status_code == 503 and "retry-after" in response.headers:
                    busy["in_flight"] += 1  # the API's bound on requests in flight, not its limit
            except httpx.HTTPError:
                codes[0] += 1

        start, sent, skipped = time.monotonic(), 0, 0
        while time.monotonic() < until:
            await asyncio.sleep(max(0.0, start + sent / rate - time.monotonic()))
            if len(tasks) < IN_FLIGHT:
                task = asyncio.create_task(one(sent))
                tasks.add(task)
                task.add_done_callback(tasks.discard)
            else:
                skipped += 1
            sent += 1
        await asyncio.gather(*tasks)
        result["reads_per_s"] = (sent - skipped) / (time.monotonic() - start)
        result["reads_ok"] = codes[200]
        result["reads_failed"] = sum(codes.values()) - codes[200]
        result["reads_503"] = codes[503]
        result["reads_503_in_flight"] = busy["in_flight"]
        result["reads_skipped"] = skipped


async def stream(client: httpx.AsyncClient, until: float, counts: Counter[str]) -> None:
    try:
        async with client.stream("GET", "/api/v1/telemetry/stream") as response:
            counts[f"streams_{response.status_code}"] += 1
            async for chunk in response.aiter_bytes():
                counts["stream_events"] += chunk.count(b"event: sample")
                if time.monotonic() >= until:
                    break
    except httpx.HTTPError:
        counts["streams_failed"] += 1


async def streams(url: str, count: int, until: float, result: dict[str, object]) -> None:
    limits = httpx.Limits(max_connections=count)
    timeout = httpx.Timeout(5.0, read=30.0)
    async with httpx.AsyncClient(base_url=url, timeout=timeout, limits=limits) as client:
        counts: Counter[str] = Counter()
        await asyncio.gather(*(stream(client, until, counts) for _ in range(count)))
        result.update(counts)


async def big_puts(
    url: str, megabytes: float, period: float, until: float, result: dict[str, object]
) -> None:
    body = ("[" + ",".join(["0"] * int(megabytes * 1e6 / 2)) + "]").encode()
    answered: list[float] = []
    codes: Counter[int] = Counter()
    async with httpx.AsyncClient(base_url=url, timeout=30.0) as client:
        next_at = time.monotonic()
        while next_at < until:
            await asyncio.sleep(max(0.0, next_at - time.monotonic()))
            sent = time.monotonic()
            try:
                response = await client.put(
                    "/api/v1/config/shaping",
                    content=body,
                    headers={"Content-Type": "application/json"},
                )
                codes[response.status_code] += 1
            except httpx.HTTPError:
                codes[0] += 1
            answered.append(time.monotonic() - sent)
            next_at += period
    result["big_puts"] = len(answered)
    result["big_put_codes"] = dict(codes)
    result["big_put_max_s"] = max(answered, default=0.0)


async def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("url")
    parser.add_argument("--seconds", type=float, required=True)
    parser.add_argument("--rate", type=float, default=200.0)
    parser.add_argument("--streams", type=int, default=50)
    parser.add_argument("--big-mb", type=float, default=10.0)
    parser.add_argument("--big-period", type=float, default=1.0)
    args = parser.parse_args()
    host = urlsplit(args.url).hostname or ""
    if host != "localhost" and not ipaddress.ip_address(host).is_loopback:
        raise SystemExit(f"loopback only, not {host}")
    until = time.monotonic() + min(args.seconds, 600.0)
    result: dict[str, object] = {}
    loads = [reads(args.url, args.rate, until, result)]
    if args.streams:
        loads.append(streams(args.url, args.streams, until, result))
    if args.big_mb:
        loads.append(big_puts(args.url, args.big_mb, args.big_period, until, result))
    await asyncio.gather(*loads)
    print(json.dumps(result), flush=True)


if __name__ == "__main__":
    asyncio.run(main())
