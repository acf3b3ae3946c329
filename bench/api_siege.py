"""The stop button and liveness under siege: 100 half-open connections and 200 req/s.

    python bench/api_siege.py [--seconds 60]

One gateway against crane-sim over Modbus (its REST API served from a thread, as
bench/cycle.py does, the soft-PLC operator pressing forward every few seconds). Three
processes of their own on loopback, bounded in count and time (bench/siege_clients.py
and bench/api_load.py):

- the siege: 100 connections that each send half a request head and then nothing; one
  the server closes is opened again at once (an attacker holding 100);
- the other traffic: bench/api_load.py, 200 GET requests/s over the read endpoints;
- the probe: every 0.25 s a ``POST /api/v1/stop`` with the operator's token and a
  ``GET /api/v1/health``, each on a fresh connection (as a REST client pressing stop,
  or a container health check, would); every 0.1 s a ``GET /api/v1/health`` on one
  kept-alive connection, side by side with the fresh ones; every 0.5 s a
  ``GET /api/v1/state`` on another kept-alive one (the dashboard's poll). A raw socket
  client, so that the times are the server's, not a client library's.

``--in-flight N`` serves with that bound on ordinary requests in flight
(``gateway.api.admission.MAX_IN_FLIGHT``), to measure it.

First the host's floor: the probe against a bare asyncio responder in this process, for
a few seconds (the host is shared: what a request costs here before the gateway's part).
Then the baseline, a window of ``--seconds / 6`` with the probe alone against the gateway,
and the window with the siege and the load. Printed per window: answers and latency of stop,
health (fresh) and health (kept-alive) side by side, the state poll (p50, p99, max and
the share on time), missed slots and cycle lateness, what the siege and the load got
(how many of the 200 GET/s were refused 503), and the load average before and after (a
shared host: other work runs beside the bench). Targets (issue 17): under the siege,
every stop 202 within 100 ms and every health 200, no slot missed; a request on a
kept-alive connection under 5 ms (its median).
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import subprocess
import sys
import tempfile
import threading
from collections import Counter
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import numpy as np
from cycle import TOKEN, Operator, Window, bench_rig, serving, start_load, window
from siege_clients import HALF_OPEN

from gateway.api import admission
from gateway.demo.runner import at_rest, clear_start_up_fault, wait_for

CLIENTS = Path(__file__).resolve().parent / "siege_clients.py"
RATE = 200.0
STOP_WITHIN_S = 0.100
KEPT_WITHIN_S = 0.005
SIEGE_EXTRA_S = 4.0  # the siege outlasts the probe's window (the load's start, the probe's)


def start_role(role: str, url: str, seconds: float) -> subprocess.Popen[str]:
    argv = [sys.executable, str(CLIENTS), role, url, "--seconds", str(seconds), "--token", TOKEN]
    return subprocess.Popen(argv, stdout=subprocess.PIPE, text=True)


def result_of(process: subprocess.Popen[str], timeout: float) -> dict[str, object]:
    """The JSON line a client process (or bench/api_load.py) printed last."""
    out, _ = process.communicate(timeout=timeout)
    result: dict[str, object] = json.loads(out.splitlines()[-1])
    return result


COLUMNS = f"{'sent':>5} {'on time':>7} {'share':>7} {'p50 ms':>8} {'p99 ms':>8} {'max ms':>8}"


def row(
    label: str, answers: list[list[float]], ok: int, within_s: float
) -> tuple[str, bool, float]:
    """One table line; whether every answer was ``ok`` within ``within_s``; the median (s)."""
    statuses = Counter(int(status) for status, _ in answers)
    times = np.array([s for _, s in answers]) * 1e3
    good = sum(1 for status, s in answers if status == ok and s <= within_s)
    p50, p99 = np.percentile(times, [50, 99]) if len(times) else (0.0, 0.0)
    share = 100.0 * good / len(answers) if answers else 0.0
    text = (
        f"  {label:<22} {len(answers):>5} {good:>7} {share:>6.1f}% {p50:>8.2f} {p99:>8.2f} "
        f"{times.max(initial=0.0):>8.2f}  {dict(sorted(statuses.items()))}"
    )
    return text, bool(answers) and good == len(answers), p50 / 1e3


def report(label: str, probed: dict[str, object], cycle: Window) -> tuple[bool, bool]:
    """Prints one window; whether stop and health met their targets (every answer on time,
    no slot missed), and the kept-alive one (its median under 5 ms, every answer 200)."""
    answers: dict[str, list[list[float]]] = probed  # type: ignore[assignment]
    stop, stop_met, _ = row("stop (fresh) 202", answers["stop"], 202, STOP_WITHIN_S)
    health, health_met, _ = row("health (fresh) 200", answers["fresh"], 200, KEPT_WITHIN_S)
    kept, _, kept_p50 = row("health (kept) 200", answers["kept"], 200, KEPT_WITHIN_S)
    poll, _, _ = row("state poll (kept) 200", answers["poll"], 200, STOP_WITHIN_S)
    kept_met = kept_p50 < KEPT_WITHIN_S and all(status == 200 for status, _ in answers["kept"])
    p99 = float(np.percentile(cycle.lateness, 99)) if len(cycle.lateness) else 0.0
    print(f"{label}")
    columns = f"{'sent':>5} {'on time':>7} {'share':>7} {'p50 ms':>8} {'p99 ms':>8} {'max ms':>8}"
    print(f"  {'request':<22} {columns}  answers")
    for line in (stop, health, kept, poll):
        print(line)
    print(
        f"  cycle: {len(cycle.lateness)} cycles, lateness p99 {p99:.3f} ms, max "
        f"{cycle.lateness.max(initial=0.0):.2f} ms, {cycle.missed_slots} missed, "
        f"{cycle.late_cycles} late"
    )
    health_met = all(status == 200 for status, _ in answers["fresh"])
    return stop_met and health_met and cycle.missed_slots == 0, kept_met


async def bare_answer(reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
    """Each head answered at once with a fixed 200: no parser, no app, no gateway."""
    try:
        while True:
            await reader.readuntil(b"\r\n\r\n")
            writer.write(b"HTTP/1.1 200 OK\r\ncontent-length: 2\r\n\r\n{}")
    except (asyncio.IncompleteReadError, ConnectionError):
        writer.close()


@contextmanager
def bare_server() -> Iterator[str]:
    """The host's floor for the probe: a bare asyncio responder on a thread of this process
    (asyncio sets TCP_NODELAY on its own TCP sockets)."""
    loop = asyncio.new_event_loop()
    server = loop.run_until_complete(asyncio.start_server(bare_answer, "127.0.0.1", 0))
    thread = threading.Thread(target=loop.run_forever, daemon=True)
    thread.start()
    try:
        yield f"http://127.0.0.1:{server.sockets[0].getsockname()[1]}"
    finally:
        loop.call_soon_threadsafe(loop.stop)
        thread.join(5)
        server.close()
        loop.close()


def floor(seconds: float) -> None:
    """The probe against ``bare_server``: what the host alone costs a request now."""
    with bare_server() as url:
        answers: dict[str, list[list[float]]] = result_of(  # type: ignore[assignment]
            start_role("probe", url, seconds), 60
        )
    print(f"host floor: the probe against a bare asyncio responder, {seconds:g} s")
    print(f"  {'request':<22} {COLUMNS}  answers")
    print(row("fresh connection", answers["fresh"], 200, KEPT_WITHIN_S)[0])
    print(row("kept-alive connection", answers["kept"], 200, KEPT_WITHIN_S)[0])


def run(seconds: float) -> bool:
    baseline_s = max(5.0, seconds / 6)
    print(f"load average {load_average()} (a shared host: other work runs beside the bench)")
    print(
        f"api_siege: {HALF_OPEN} half-open connections held + {RATE:g} GET/s for {seconds:g} s "
        f"(baseline: the probe alone for {baseline_s:g} s); 'on time': stop 202 within "
        f"{STOP_WITHIN_S * 1e3:g} ms, health 200, kept-alive within {KEPT_WITHIN_S * 1e3:g} ms\n"
    )
    floor(baseline_s / 2)
    workdir = Path(tempfile.mkdtemp(prefix="bench-siege-"))
    rig = bench_rig("modbus", workdir)
    with rig, serving(rig.service, workdir, streams=8) as server:
        wait_for(lambda: at_rest(rig.service), 20, "gateway idle")
        clear_start_up_fault(rig.service)
        operator = Operator(rig)
        probing = start_role("probe", server.url, baseline_s)
        idle = window(rig, operator, baseline_s)
        probed_idle = result_of(probing, 60)
        attack = start_role("siege", server.url, seconds + SIEGE_EXTRA_S)
        assert attack.stdout is not None
        print(attack.stdout.readline().strip(), flush=True)  # all its connections open
        load = start_load(
            server.url, seconds + 2.0, "--rate", str(RATE), "--streams", "0", "--big-mb", "0"
        )
        probing = start_role("probe", server.url, seconds)
        sieged = window(rig, operator, seconds)
        probed = result_of(probing, 60)
        operator.release()
        got_siege, got_load = result_of(attack, 60), result_of(load, 60)
    report("baseline: probe alone", probed_idle, idle)
    met, kept_met = report("siege: 100 half-open + 200 GET/s", probed, sieged)
    print(
        f"\nsiege: {got_siege}\nload: {RATE:g} GET/s offered, {got_load.get('reads_per_s', 0):.0f}"
        f"/s sent (the client skips past 64 waiting), {got_load.get('reads_ok')} answered 200, "
        f"{got_load.get('reads_503')} 503 ({got_load.get('reads_503_in_flight')} past the bound "
        f"of {admission.MAX_IN_FLIGHT} in flight, the rest past the connection limit), "
        f"{got_load.get('reads_failed')} not 200 in all; load average {load_average()}"
    )
    print(
        f"\ntarget under siege (stop 202 <= {STOP_WITHIN_S * 1e3:g} ms, health 200, no slot "
        f"missed): {'MET' if met else 'NOT MET'}; kept-alive median < "
        f"{KEPT_WITHIN_S * 1e3:g} ms: {'MET' if kept_met else 'NOT MET'}"
    )
    return met and kept_met


def load_average() -> str:
    return " ".join(f"{value:.2f}" for value in os.getloadavg())


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=60.0)
    parser.add_argument(
        "--in-flight", type=int, default=admission.MAX_IN_FLIGHT, help="the bound to measure"
    )
    args = parser.parse_args()
    admission.MAX_IN_FLIGHT = args.in_flight
    return 0 if run(min(args.seconds, 600.0)) else 1


if __name__ == "__main__":
    raise SystemExit(main())
