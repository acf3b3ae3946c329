"""`crane-gateway io check | watch`: the PLC's I/O as the gateway would read it, writing nothing.

A wrong address otherwise shows up as a crane that does not move. `io check` connects with
the profile's map, reads every tag by a request of its own (``gateway.plc.tag_reader``; over
OPC UA every node's own status in one Read, ``gateway.plc.opcua_tag_reader``),
prints one line per tag, then measures the PLC's response time over the map's own cycle
reads and judges the profile's timings by the rules of ``gateway.plc.timing``, with the
settings it proposes for this PLC. It exits 0 only when every tag reads plausibly and no
timing is refused; otherwise 2 (``exit_codes.CONFIG``: the map or the profile does not fit
this PLC) with one line per failing tag, naming the signal, the address and the PLC's
answer. No connection at all is 4 (``RUNTIME``). It never writes, so it may run beside a
running gateway, and says so when the gateway's heartbeat (an output it reads back) moves
between two reads.

`io watch` redraws the same table in place until Ctrl-C. `--format csv` prints the tag
list as CSV (with the readings; `--offline` without connecting). `io jog` is
``gateway.cli_commands.io_jog``.
"""

from __future__ import annotations

import argparse
import asyncio
import sys
import time
from urllib.parse import urlsplit

from gateway.cli_commands import io_jog
from gateway.cli_commands.io_table import csv_table, text_table
from gateway.exit_codes import ExitCode, ExitError
from gateway.plc.maps import ModbusMap, OpcUaMap
from gateway.plc.modbus_requests import requests_per_cycle
from gateway.plc.opcua_tag_reader import OPCUA_REQUESTS, OpcUaTagReader
from gateway.plc.tag_list import tag_list
from gateway.plc.tag_reader import PlcAnswer, TagReader, TagReading
from gateway.plc.timing import CYCLE_CAP_S, LatencySummary, TimingVerdict, judge, propose
from gateway.profiles import ControlConfig, Profile, load_profile

CLEAR, HOME = "\x1b[2J", "\x1b[H"
LinkMap = ModbusMap | OpcUaMap


def register(commands: argparse._SubParsersAction) -> None:
    io = commands.add_parser("io", help="I/O checkout: read the PLC's tags, write nothing")
    actions = io.add_subparsers(dest="io_command", required=True, metavar="ACTION")
    check = actions.add_parser(
        "check",
        help="read every tag once, measure the PLC's response time (exit 2 if a tag fails)",
        description="Read every mapped tag by a request of its own, print a table, measure "
        "the PLC's response time and propose timings. Writes nothing. Exit 0: every tag reads "
        "and the timing fits; 2: a tag or the timing fails; 4: no connection.",
    )
    _common(check)
    check.add_argument("--format", choices=("table", "csv"), default="table")
    check.add_argument("--offline", action="store_true", help="list the tags, do not connect")
    check.add_argument(
        "--requests", type=int, default=40, help="requests timed for the latency (default 40)"
    )
    check.set_defaults(handler=run_io_check)
    watch = actions.add_parser("watch", help="the same table, live, until Ctrl-C")
    _common(watch)
    watch.add_argument("--period", type=float, default=0.5, help="seconds between reads")
    watch.add_argument("--count", type=int, default=0, help="stop after N tables (0: never)")
    watch.set_defaults(handler=run_io_watch)
    io_jog.register(actions)


def _common(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--profile", required=True, help="profile TOML file")
    parser.add_argument("--host", default=None, help="PLC host (default: the profile's)")
    parser.add_argument("--port", type=int, default=None, help="PLC port (default: the profile's)")
    parser.add_argument(
        "--timeout",
        type=float,
        default=1.0,
        help="longest wait for one answer, s (default 1.0: measure the PLC, do not judge it)",
    )


def link_map_of(profile: Profile, host: str | None, port: int | None) -> LinkMap:
    """The profile's map in use, at ``host``/``port`` where given."""
    if profile.plc is None:
        raise ExitError("the profile has no [plc] table: nothing to read", ExitCode.CONFIG)
    link_map = profile.plc.link_map
    if isinstance(link_map, ModbusMap):
        changes = {k: v for k, v in (("host", host), ("port", port)) if v is not None}
        return link_map.model_copy(update=changes)
    parts = urlsplit(link_map.endpoint)
    netloc = f"{host or parts.hostname}:{port or parts.port or 4840}"
    return link_map.model_copy(update={"endpoint": parts._replace(netloc=netloc).geturl()})


def _where(link_map: LinkMap) -> str:
    if isinstance(link_map, ModbusMap):
        return f"{link_map.host}:{link_map.port}, unit {link_map.unit_id}"
    return link_map.endpoint


def _reader(link_map: LinkMap, answer_s: float) -> TagReader | OpcUaTagReader:
    if isinstance(link_map, ModbusMap):
        return TagReader(link_map, answer_s)
    return OpcUaTagReader(link_map, answer_s)


def _requests(link_map: LinkMap) -> int:
    return requests_per_cycle(link_map) if isinstance(link_map, ModbusMap) else OPCUA_REQUESTS


async def _check(
    link_map: LinkMap, answer_s: float, rounds: int
) -> tuple[list[TagReading], LatencySummary | None, str | None, tuple[int | None, int | None]]:
    try:
        async with _reader(link_map, answer_s) as reader:
            before = await reader.heartbeat()
            watched_from = time.monotonic()
            readings = await reader.read_all(tag_list(link_map))
            latency: LatencySummary | None = None
            why: str | None = None
            try:
                latency = await reader.latency(rounds, readings)
            except PlcAnswer as answer:
                why = str(answer)
            # A fast PLC can answer the whole check within one of a gateway's cycles, in
            # which its heartbeat need not move: watch it as long as the jog does.
            watched_s = time.monotonic() - watched_from
            await asyncio.sleep(max(0.0, io_jog.OWNER_WATCH_S - watched_s))
            after = await reader.heartbeat()
    except ConnectionError as error:
        raise ExitError(str(error), ExitCode.RUNTIME) from None
    return readings, latency, why, (before, after)


def _verdict(control: ControlConfig, latency: LatencySummary, requests: int) -> TimingVerdict:
    return judge(latency, requests, control.cycle_s, control.request_timeout_s, control.link_loss_s)


def _timing_lines(
    control: ControlConfig, latency: LatencySummary, requests: int
) -> tuple[list[str], TimingVerdict]:
    verdict = _verdict(control, latency, requests)
    proposal = propose(latency, requests, control.cycle_s)
    lines = [
        f"PLC response time, {latency.line()}",
        f"the map costs {requests} requests a cycle",
        "proposed for this PLC: "
        f"cycle_s = {proposal.cycle_s:g}, request_timeout_s = {proposal.request_timeout_s:g}, "
        f"link_loss_s = {proposal.link_loss_s:g} (and the PLC's watchdog, plc_watchdog_s, "
        f"at least {proposal.plc_watchdog_s:g})",
        *(
            [
                f"the PLC's answers need cycle_s = {proposal.cycle_s:g}, above the cap of "
                f"{CYCLE_CAP_S:g} s: have the PLC answer outside its scan, or make the map "
                "cost fewer requests (declared blocks, max_gap, write = 'multiple')"
            ]
            if proposal.above_cap
            else []
        ),
        f"the profile has: cycle_s = {control.cycle_s:g}, request_timeout_s = "
        f"{control.request_timeout_s:g}, link_loss_s = {control.link_loss_s:g}, "
        f"plc_watchdog_s = {control.plc_watchdog_s:g}",
        *(f"timing refused: {line}" for line in verdict.refusals),
        *(f"timing does not fit: {line}" for line in verdict.misfits),
        *(f"timing warning: {line}" for line in verdict.warnings),
    ]
    return lines, verdict


def run_io_check(args: argparse.Namespace) -> int:
    profile = load_profile(args.profile)
    link_map = link_map_of(profile, args.host, args.port)
    tags = tag_list(link_map)
    if args.offline:
        print(csv_table(tags), end="")
        return ExitCode.OK
    readings, latency, why, (before, after) = asyncio.run(
        _check(link_map, args.timeout, max(1, args.requests))
    )
    if args.format == "csv":
        print(csv_table(tags, readings), end="")
    else:
        print(f"PLC at {_where(link_map)}")
        print(text_table(readings))
    out = sys.stdout if args.format == "table" else sys.stderr
    if before is not None and after is not None and before != after:
        print(
            f"a gateway is running beside this check: the heartbeat output moved from {before} "
            f"to {after} between two reads (this check wrote nothing)",
            file=out,
        )
    failing = [reading for reading in readings if reading.status != "ok"]
    for reading in failing:
        print(reading.failure(), file=out)
    refused = bool(failing)
    if latency is None:
        print(f"PLC response time: not measured ({why})", file=out)
        refused = True
    else:
        lines, verdict = _timing_lines(profile.control, latency, _requests(link_map))
        print("\n".join(lines), file=out)
        refused = refused or bool(verdict.refusals or verdict.misfits)
    tally = f"{len(readings) - len(failing)} of {len(readings)} tags read"
    print(f"io check: {tally}; {'FAILED' if refused else 'ok'}", file=out)
    return ExitCode.CONFIG if refused else ExitCode.OK


async def _watch(link_map: LinkMap, answer_s: float, period: float, count: int) -> None:
    async with _reader(link_map, answer_s) as reader:
        tags = tag_list(link_map)
        shown = 0
        sys.stdout.write(CLEAR)
        while count == 0 or shown < count:
            began = time.monotonic()
            readings = await reader.read_all(tags)
            stamp = time.strftime("%H:%M:%S")
            sys.stdout.write(
                f"{HOME}PLC at {_where(link_map)}, {stamp} "
                f"(every {period:g} s, Ctrl-C ends)\n{text_table(readings)}\n"
            )
            sys.stdout.flush()
            shown += 1
            await asyncio.sleep(max(0.0, period - (time.monotonic() - began)))


def run_io_watch(args: argparse.Namespace) -> int:
    profile = load_profile(args.profile)
    link_map = link_map_of(profile, args.host, args.port)
    try:
        asyncio.run(_watch(link_map, args.timeout, args.period, args.count))
    except ConnectionError as error:
        raise ExitError(str(error), ExitCode.RUNTIME) from None
    except KeyboardInterrupt:
        print()
    return ExitCode.OK
