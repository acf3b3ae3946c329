"""The clients of bench/api_siege.py, each run as a process of its own on loopback.

    python bench/siege_clients.py siege URL --seconds S
    python bench/siege_clients.py probe URL --seconds S [--door URL] [--floor URL]
    python bench/siege_clients.py bare http://127.0.0.1:0 --seconds S

``siege``: 100 connections that each send half a request head and then nothing; one the
server closes is opened again at once (an attacker holding 100). It prints one line once
all 100 are open, then for ``--seconds``, then one JSON line of what it did.
``probe``: every 0.25 s a ``POST /api/v1/stop`` with the bench's operator token and a
``GET /api/v1/health``, each on a fresh connection (a REST client pressing stop, a
container health check); every 0.1 s a ``GET /api/v1/health`` on one kept-alive
connection; every 0.5 s a ``GET /api/v1/state`` on another (the dashboard's poll, an
ordinary request: past the bound on requests in flight it may get 503). With ``--door``
the same stop and health requests go to the stop door too, at the same times, from the
same event loop (so that a delay of the client's own shows in both alike); the state poll
only to the main API, as the door does not serve it; with ``--floor`` the same to a bare
responder, at the same times: what the host alone cost a request at that moment. All over
raw sockets
(``RawConnection``), so that the times are the server's. One JSON line: per target
(``main``, ``door``, ``floor``) each request's status (0: no answer) and seconds.
``bare``: that bare responder (every head answered at once with a fixed 200; no parser,
no app), on the port given (0: any; one line says which) for ``--seconds``.
Bounded in count and time, stops by itself; light imports, so that it starts at once.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import time
from collections import Counter
from urllib.parse import urlsplit

HALF_OPEN = 100
PROBE_PERIOD_S = 0.25
KEPT_PERIOD_S = 0.1
HALF_HEAD = b"GET /api/v1/state HTTP/1.1\r\nHost: gateway\r\nUser-Agent: siege\r\n"
POLL_PERIOD_S = 0.5  # the dashboard's state poll
STOP = "/api/v1/stop"
STATE = "/api/v1/state"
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


async def siege(url: str, seconds: float) -> dict[str, object]:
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


class RawConnection:
    """HTTP/1.1 over a bare asyncio stream: a request written in one send, the answer's head
    and its content-length body read back. No client library between the clock and the
    socket (httpx adds about 10 ms a request here), so what is timed is the server."""

    def __init__(self, host: str, port: int, token: str) -> None:
        self.host, self.port, self.token = host, port, token
        self.stream: tuple[asyncio.StreamReader, asyncio.StreamWriter] | None = None

    async def request(self, method: str, path: str) -> int:
        """The answer's status; the connection kept unless the server closes it."""
        if self.stream is None:
            self.stream = await asyncio.open_connection(self.host, self.port)
        reader, writer = self.stream
        auth = f"Authorization: Bearer {self.token}\r\n" if method == "POST" else ""
        writer.write(
            f"{method} {path} HTTP/1.1\r\nHost: {self.host}\r\n{auth}"
            "Content-Length: 0\r\n\r\n".encode()
        )
        head = (await reader.readuntil(b"\r\n\r\n")).decode("latin-1").lower()
        fields = dict(line.split(":", 1) for line in head.split("\r\n")[1:] if ":" in line)
        await reader.readexactly(int(fields.get("content-length", "0")))
        if fields.get("connection", "").strip() == "close":
            self.close()
        return int(head.split()[1])

    def close(self) -> None:
        if self.stream is not None:
            self.stream[1].close()
            self.stream = None


async def timed(
    connection: RawConnection, method: str, path: str, fresh: bool
) -> tuple[int, float]:
    """Status (0: no answer) and seconds, the connect included for a fresh connection."""
    start = time.perf_counter()
    try:
        status = await asyncio.wait_for(connection.request(method, path), 5.0)
    except (OSError, TimeoutError, asyncio.IncompleteReadError, ValueError, IndexError):
        status = 0
        connection.close()
    elapsed = time.perf_counter() - start
    if fresh:
        connection.close()
    return status, elapsed


Rows = list[tuple[int, float]]


async def probe_one(url: str, until: float, token: str, poll: bool) -> dict[str, list[list[float]]]:
    """Stop and health on fresh connections, health on a kept-alive one (and the state poll
    on another, if ``poll``) until ``until``; answers and times."""
    parts = urlsplit(url)
    host, port = parts.hostname or "", parts.port or 80
    names = ("stop", "fresh", "kept", "poll") if poll else ("stop", "fresh", "kept")
    results: dict[str, Rows] = {name: [] for name in names}
    kept, polling = RawConnection(host, port, token), RawConnection(host, port, token)

    async def every(
        period: float, name: str, method: str, path: str, connection: RawConnection | None
    ) -> None:
        next_at = time.monotonic()
        while next_at < until:
            await asyncio.sleep(max(0.0, next_at - time.monotonic()))
            on = connection or RawConnection(host, port, token)
            results[name].append(await timed(on, method, path, fresh=connection is None))
            next_at += period

    await kept.request("GET", HEALTH)  # the connection's first request: not a kept-alive one
    tasks = [
        every(PROBE_PERIOD_S, "stop", "POST", STOP, None),
        every(PROBE_PERIOD_S, "fresh", "GET", HEALTH, None),
        every(KEPT_PERIOD_S, "kept", "GET", HEALTH, kept),
    ]
    if poll:
        tasks.append(every(POLL_PERIOD_S, "poll", "GET", STATE, polling))
    try:
        await asyncio.gather(*tasks)
    finally:
        kept.close()
        polling.close()
    return {name: [[status, round(s, 6)] for status, s in rows] for name, rows in results.items()}


async def probe(
    url: str, seconds: float, token: str, door: str | None = None, floor: str | None = None
) -> dict[str, object]:
    """``probe_one`` on the main API and, if given, on the door and the floor, side by side."""
    until = time.monotonic() + seconds
    targets = {"main": probe_one(url, until, token, poll=True)}
    for name, other in (("door", door), ("floor", floor)):
        if other is not None:
            targets[name] = probe_one(other, until, token, poll=False)
    answers = await asyncio.gather(*targets.values())
    return dict(zip(targets, answers, strict=True))


async def bare_answer(reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
    """Each head answered at once with a fixed 200: no parser, no app, no gateway."""
    try:
        while True:
            await reader.readuntil(b"\r\n\r\n")
            writer.write(b"HTTP/1.1 200 OK\r\ncontent-length: 2\r\n\r\n{}")
    except (asyncio.IncompleteReadError, ConnectionError):
        writer.close()


async def bare(url: str, seconds: float) -> dict[str, object]:
    """``bare_answer`` on ``url``'s port (asyncio sets TCP_NODELAY on its TCP sockets)."""
    parts = urlsplit(url)
    server = await asyncio.start_server(bare_answer, parts.hostname, parts.port or 0)
    port = server.sockets[0].getsockname()[1]
    print(f"bare: listening on http://{parts.hostname}:{port}", flush=True)
    async with server:
        await asyncio.sleep(seconds)
    return {"port": port}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("role", choices=("siege", "probe", "bare"))
    parser.add_argument("url")
    parser.add_argument("--seconds", type=float, required=True)
    parser.add_argument("--token", default="", help="probe: the operator's token for stop")
    parser.add_argument("--door", default=None, help="probe: the stop door's URL too")
    parser.add_argument("--floor", default=None, help="probe: a bare responder's URL too")
    args = parser.parse_args()
    for url in (args.url, args.door or args.url, args.floor or args.url):
        host = urlsplit(url).hostname or ""
        if host not in ("127.0.0.1", "::1", "localhost"):
            raise SystemExit(f"loopback only, not {host!r}")
    seconds = min(args.seconds, 600.0)
    if args.role == "siege":
        result = asyncio.run(siege(args.url, seconds))
    elif args.role == "bare":
        result = asyncio.run(bare(args.url, seconds))
    else:
        result = asyncio.run(probe(args.url, seconds, args.token, args.door, args.floor))
    print(json.dumps(result), flush=True)


if __name__ == "__main__":
    main()
