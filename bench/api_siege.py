"""The stop button and liveness under siege: 100 half-open connections and 200 req/s.

    python bench/api_siege.py [--seconds 60] [--in-flight N] [--switch-interval-ms MS]

One gateway against crane-sim over Modbus (its REST API and its stop door served from a
thread, as `crane-gateway run` serves them, the soft-PLC operator pressing forward every
few seconds). Three client processes of their own on loopback, bounded in count and time
(bench/siege_clients.py and bench/api_load.py):

- the siege: 100 connections that each send half a request head and then nothing; one
  the server closes is opened again at once (an attacker holding 100), on the main port;
- the other traffic: bench/api_load.py, 200 GET requests/s over the read endpoints of the
  main port;
- the probe, on the stop door and on the main port side by side, at the same times:
  every 0.25 s a ``POST /api/v1/stop`` with the operator's token and a
  ``GET /api/v1/health``, each on a fresh connection (as a REST client pressing stop, or
  a container health check, would); every 0.1 s a ``GET /api/v1/health`` on one
  kept-alive connection, beside the fresh ones; every 0.5 s a ``GET /api/v1/state`` on
  another kept-alive one to the main port (the dashboard's poll). A raw socket client,
  so that the times are the server's, not a client library's.

``--in-flight N`` serves with that bound on ordinary requests in flight
(``gateway.api.admission.MAX_IN_FLIGHT``), ``--switch-interval-ms`` with that switch
interval (``sys.setswitchinterval``), to measure each.

First the host's floor: the probe against a bare asyncio responder in this process, for
a few seconds (the host is shared: what a request costs here before the gateway's part).
Then the baseline, a window of ``--seconds / 6`` with the probe alone against the gateway;
the window with the siege and the load on the main port; and last, not a target, a window
of ``--seconds / 6`` in which a second siege of 100 half-open connections holds the door
too (what a flood aimed at the door itself does). Printed per window: answers and latency
of stop, health (fresh) and health (kept-alive), door and main port side by side, the
state poll (p50, p99, max and the share on time), missed slots and cycle lateness, what
the sieges and the load got, and the load average (a shared host: other work runs beside
the bench). Targets (issue 17): under the siege, every stop through the door 202 within
100 ms, every health check through it 200, no slot missed; a second request on a
kept-alive connection under 5 ms (its median) with the probe alone, on the main port and
on the door, and on the door under the siege.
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
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from cycle import TOKEN, Operator, Window, bench_rig, start_load, window
from siege_clients import HALF_OPEN, bare_answer

from gateway.api import admission, stop_door
from gateway.api.app import create_app
from gateway.api.server import ApiServer
from gateway.api.stop_door import StopDoor
from gateway.control.realtime import freeze_heap
from gateway.demo.runner import DemoRig, at_rest, clear_start_up_fault, wait_for
from gateway.service import GatewayService

CLIENTS = Path(__file__).resolve().parent / "siege_clients.py"
RATE = 200.0
STOP_WITHIN_S = 0.100
KEPT_WITHIN_S = 0.005
SIEGE_EXTRA_S = 4.0  # the siege outlasts the probe's window (the load's start, the probe's)
TARGETS = ("door", "main")


def start_role(role: str, url: str, seconds: float, *options: str) -> subprocess.Popen[str]:
    argv = [sys.executable, str(CLIENTS), role, url, "--seconds", str(seconds), *options]
    return subprocess.Popen(argv, stdout=subprocess.PIPE, text=True)


def start_probe(server: ApiServer, seconds: float) -> subprocess.Popen[str]:
    assert server.door is not None
    return start_role("probe", server.url, seconds, "--token", TOKEN, "--door", server.door.url)


def start_siege(url: str, seconds: float) -> subprocess.Popen[str]:
    """The siege on ``url``, returned once all its connections are open."""
    attack = start_role("siege", url, seconds)
    assert attack.stdout is not None
    print(f"{attack.stdout.readline().strip()} on {url}", flush=True)
    return attack


def result_of(process: subprocess.Popen[str], timeout: float) -> dict[str, object]:
    """The JSON line a client process (or bench/api_load.py) printed last."""
    out, _ = process.communicate(timeout=timeout)
    result: dict[str, object] = json.loads(out.splitlines()[-1])
    return result


@contextmanager
def serving(service: GatewayService, workdir: Path, freeze: bool) -> Iterator[ApiServer]:
    """The REST API and its stop door on loopback, from a thread, as `crane-gateway run`
    serves them (bench/cycle.py's ``serving``, with the door)."""
    app = create_app(service, TOKEN, workdir)
    server = ApiServer(app, "127.0.0.1", 0, door=StopDoor(app, "127.0.0.1", 0))
    if freeze:
        print(f"API process: gc {freeze_heap(True)}, as crane-gateway run does")
    thread = threading.Thread(target=asyncio.run, args=(server.serve(),))
    thread.start()
    try:
        door = server.door
        assert door is not None
        wait_for(lambda: server.server.started and door.server.started, 10, "uvicorn to start")
        yield server
    finally:
        server.request_exit()
        thread.join(10)


COLUMNS = f"{'sent':>5} {'on time':>7} {'share':>7} {'p50 ms':>8} {'p99 ms':>8} {'max ms':>8}"
Answers = list[list[float]]


def row(label: str, answers: Answers, ok: int, within_s: float) -> tuple[str, bool, float]:
    """One table line; whether every answer was ``ok`` within ``within_s``; the median (s)."""
    statuses = Counter(int(status) for status, _ in answers)
    times = np.array([s for _, s in answers]) * 1e3
    good = sum(1 for status, s in answers if status == ok and s <= within_s)
    p50, p99 = np.percentile(times, [50, 99]) if len(times) else (0.0, 0.0)
    share = 100.0 * good / len(answers) if answers else 0.0
    text = (
        f"  {label:<26} {len(answers):>5} {good:>7} {share:>6.1f}% {p50:>8.2f} {p99:>8.2f} "
        f"{times.max(initial=0.0):>8.2f}  {dict(sorted(statuses.items()))}"
    )
    return text, bool(answers) and good == len(answers), p50 / 1e3


@dataclass
class Verdict:
    """One window against the targets."""

    stop_on_time: dict[str, bool]  # per target: every stop 202 within 100 ms
    health_ok: dict[str, bool]  # per target: every health check 200
    kept_p50_s: dict[str, float]  # per target: the kept-alive health check's median
    missed_slots: int

    def kept_met(self, target: str) -> bool:
        return self.kept_p50_s[target] < KEPT_WITHIN_S


def report(label: str, probed: dict[str, object], cycle: Window) -> Verdict:
    """Prints one window, door and main port side by side; how it did against the targets."""
    by_target: dict[str, dict[str, Answers]] = probed  # type: ignore[assignment]
    verdict = Verdict({}, {}, {}, cycle.missed_slots)
    lines: dict[str, list[str]] = {"stop": [], "fresh": [], "kept": []}
    for target in TARGETS:
        answers = by_target[target]
        line, verdict.stop_on_time[target], _ = row(
            f"stop (fresh) 202, {target}", answers["stop"], 202, STOP_WITHIN_S
        )
        lines["stop"].append(line)
        line, _, _ = row(f"health (fresh) 200, {target}", answers["fresh"], 200, KEPT_WITHIN_S)
        lines["fresh"].append(line)
        line, _, verdict.kept_p50_s[target] = row(
            f"health (kept) 200, {target}", answers["kept"], 200, KEPT_WITHIN_S
        )
        lines["kept"].append(line)
        verdict.health_ok[target] = all(
            status == 200 for status, _ in [*answers["fresh"], *answers["kept"]]
        )
    poll, _, _ = row("state poll (kept), main", by_target["main"]["poll"], 200, STOP_WITHIN_S)
    p99 = float(np.percentile(cycle.lateness, 99)) if len(cycle.lateness) else 0.0
    print(f"{label} (load average {load_average()})")
    print(f"  {'request':<26} {COLUMNS}  answers")
    for line in [*lines["stop"], *lines["fresh"], *lines["kept"], poll]:
        print(line)
    print(
        f"  cycle: {len(cycle.lateness)} cycles, lateness p99 {p99:.3f} ms, max "
        f"{cycle.lateness.max(initial=0.0):.2f} ms, {cycle.missed_slots} missed, "
        f"{cycle.late_cycles} late\n",
        flush=True,
    )
    return verdict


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
        probed = result_of(start_role("probe", url, seconds, "--token", TOKEN), 60)
    answers: dict[str, Answers] = probed["main"]  # type: ignore[assignment]
    print(f"host floor: the probe against a bare asyncio responder, {seconds:g} s")
    print(f"  {'request':<26} {COLUMNS}  answers")
    print(row("fresh connection", answers["fresh"], 200, KEPT_WITHIN_S)[0])
    print(row("kept-alive connection", answers["kept"], 200, KEPT_WITHIN_S)[0] + "\n")


def probed_window(
    rig: DemoRig, operator: Operator, server: ApiServer, seconds: float
) -> tuple[dict[str, object], Window]:
    probing = start_probe(server, seconds)
    cycle = window(rig, operator, seconds)
    return result_of(probing, 60), cycle


def run(seconds: float, freeze: bool) -> bool:
    short_s = max(5.0, seconds / 6)
    print(f"load average {load_average()} (a shared host: other work runs beside the bench)")
    print(
        f"api_siege: {HALF_OPEN} half-open connections held + {RATE:g} GET/s for {seconds:g} s "
        f"on the main port (baseline: the probe alone for {short_s:g} s; then {short_s:g} s "
        f"with a second siege on the door); 'on time': stop 202 within "
        f"{STOP_WITHIN_S * 1e3:g} ms, health 200 within {KEPT_WITHIN_S * 1e3:g} ms\n"
    )
    floor(short_s / 2)
    workdir = Path(tempfile.mkdtemp(prefix="bench-siege-"))
    rig = bench_rig("modbus", workdir)
    with rig, serving(rig.service, workdir, freeze) as server:
        assert server.door is not None
        wait_for(lambda: at_rest(rig.service), 20, "gateway idle")
        clear_start_up_fault(rig.service)
        operator = Operator(rig)
        idle = report("baseline: probe alone", *probed_window(rig, operator, server, short_s))
        besieged_s = seconds + short_s
        attack = start_siege(server.url, besieged_s + SIEGE_EXTRA_S)
        load = start_load(
            server.url, besieged_s + 2.0, "--rate", str(RATE), "--streams", "0", "--big-mb", "0"
        )
        sieged = report(
            f"siege: {HALF_OPEN} half-open + {RATE:g} GET/s on the main port",
            *probed_window(rig, operator, server, seconds),
        )
        door_attack = start_siege(server.door.url, short_s + SIEGE_EXTRA_S)
        report(
            f"not a target: {HALF_OPEN} half-open on the door too",
            *probed_window(rig, operator, server, short_s),
        )
        operator.release()
        got_siege, got_door = result_of(attack, 60), result_of(door_attack, 60)
        got_load = result_of(load, 60)
    print(
        f"siege on the main port: {got_siege}\nsiege on the door: {got_door}\nload: {RATE:g} "
        f"GET/s offered, {got_load.get('reads_per_s', 0):.0f}/s sent (the client skips past 64 "
        f"waiting), {got_load.get('reads_ok')} answered 200, {got_load.get('reads_503')} 503 "
        f"({got_load.get('reads_503_in_flight')} past the bound of {admission.MAX_IN_FLIGHT} "
        f"in flight, the rest past the connection limit), {got_load.get('reads_failed')} not "
        f"200 in all; load average {load_average()}"
    )
    met = sieged.stop_on_time["door"] and sieged.health_ok["door"] and sieged.missed_slots == 0
    kept = {
        "main, probe alone": idle.kept_met("main"),
        "door, probe alone": idle.kept_met("door"),
        "door, under the siege": sieged.kept_met("door"),
    }
    print(
        f"\ntarget under siege (through the door: every stop 202 <= {STOP_WITHIN_S * 1e3:g} ms, "
        f"every health 200; no slot missed): {'MET' if met else 'NOT MET'} (through the main "
        f"port: stop {'all' if sieged.stop_on_time['main'] else 'not all'} on time)"
    )
    print(
        f"kept-alive median < {KEPT_WITHIN_S * 1e3:g} ms: "
        + ", ".join(f"{name} {'MET' if ok else 'NOT MET'}" for name, ok in kept.items())
        + f" (main under the siege: {sieged.kept_p50_s['main'] * 1e3:.1f} ms, not a target)"
    )
    return met and all(kept.values())


def load_average() -> str:
    return " ".join(f"{value:.2f}" for value in os.getloadavg())


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=60.0)
    parser.add_argument(
        "--in-flight", type=int, default=admission.MAX_IN_FLIGHT, help="the bound to measure"
    )
    parser.add_argument(
        "--switch-interval-ms",
        type=float,
        default=stop_door.SWITCH_INTERVAL_S * 1e3,
        help="the interpreter's switch interval in the gateway's process while the door "
        "serves (how long a thread that wants the GIL waits before the holder must give it "
        "up), to measure it",
    )
    parser.add_argument(
        "--no-gc-freeze",
        action="store_true",
        help="leave the start-up heap to the collector (crane-gateway run freezes it)",
    )
    args = parser.parse_args()
    admission.MAX_IN_FLIGHT = args.in_flight
    stop_door.SWITCH_INTERVAL_S = args.switch_interval_ms / 1e3
    print(f"switch interval {stop_door.SWITCH_INTERVAL_S * 1e3:g} ms while the door serves")
    return 0 if run(min(args.seconds, 600.0), not args.no_gc_freeze) else 1


if __name__ == "__main__":
    raise SystemExit(main())
