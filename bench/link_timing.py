"""False link losses on a loaded host: the default timings against those `io check` proposes.

Two lanes run side by side in the same run, each the gateway's ``ModbusLink`` in a process
of its own (as the cycle process holds it) against a soft-PLC server in a process of its
own (the lab map over loopback, nothing injected: every loss counted is false). Each lane
cycles as the control cycle does, on an absolute schedule: read the inputs, write the
outputs with a moving heartbeat, ask ``link.lost``. Lane "defaults" runs the profile's
timings as shipped, lane "proposed" runs ``gateway.plc.timing.propose`` applied to an
`io check`-style measurement (``TagReader.latency``, 40 requests) taken under the load,
before the lanes start.

The load generator: busy processes (a tight arithmetic loop each, at normal priority, each
ending with the bench and by its own deadline), one added every ``STEP_S`` while the
1-minute load average is below ``--load`` less 0.5 and one removed while it is above
``--load`` plus 0.5, at most ``--busy-max``. The load average of the run is printed with the
table (this 2-core machine is shared: the figure is what was measured, not what was asked).

    python bench/link_timing.py [--minutes 60] [--load 4] [--scan-ms 0]

``--scan-ms`` puts ``sim_plant.scan_relay.ScanRelay`` in front of each soft-PLC (a PLC that
answers at the end of its scan).
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import math
import multiprocessing as mp
import os
import time
from multiprocessing.connection import Connection
from pathlib import Path

from gateway.plc.link import LinkError
from gateway.plc.maps import ModbusMap
from gateway.plc.modbus_link import ModbusLink
from gateway.plc.modbus_requests import requests_per_cycle
from gateway.plc.signals import AxisOutputs, PlcOutputs
from gateway.plc.tag_reader import TagReader
from gateway.plc.timing import CYCLE_CAP_S, LatencySummary, TimingProposal, propose
from gateway.profiles import ControlConfig, load_profile

PROFILE = Path(__file__).resolve().parent.parent / "plc_profiles" / "lab-rig-modbus.toml"
STEP_S = 5.0
CONTEXT = mp.get_context("spawn")


def _busy(deadline: float) -> None:
    """One busy process: arithmetic until ``deadline`` (monotonic), then exit."""
    x = 0
    while time.monotonic() < deadline:
        for _ in range(100_000):
            x = (x * 1103515245 + 12345) & 0xFFFF_FFFF


async def _serve(modbus: ModbusMap, scan_ms: float, conn: Connection) -> None:
    from sim_plant.modbus_server import serve_modbus
    from sim_plant.process_image import ProcessImage
    from sim_plant.scan_relay import ScanRelay

    server = await serve_modbus(ProcessImage(), modbus, port=0)
    port = server.port
    relay = None
    if scan_ms > 0:
        relay = ScanRelay(server.port, scan_ms / 1000)
        port = await relay.start()
    conn.send(port)
    while not conn.poll():  # noqa: ASYNC110 - the parent's word comes through a pipe
        await asyncio.sleep(0.2)
    if relay is not None:
        await relay.close()
    await server.stop()


def _plc(modbus: ModbusMap, scan_ms: float, conn: Connection) -> None:
    asyncio.run(_serve(modbus, scan_ms, conn))


async def _lane(modbus: ModbusMap, control: ControlConfig, seconds: float) -> dict[str, float]:
    link = ModbusLink(modbus, control)
    await link.start()
    async with asyncio.timeout(10.0):
        while not link.connected:  # noqa: ASYNC110 - the link has no event to await
            await asyncio.sleep(0.01)
    outputs = PlcOutputs(axes={"trolley": AxisOutputs()})
    cycle = control.cycle_s
    losses, late, was_lost, heartbeat = 0, 0, False, 0
    start = time.monotonic()
    slot = 0
    while (now := time.monotonic()) < start + seconds:
        deadline = start + slot * cycle
        if deadline > now:
            await asyncio.sleep(deadline - now)
        with contextlib.suppress(LinkError):
            await link.read_inputs()
        heartbeat = (heartbeat + 1) % 0x10000
        with contextlib.suppress(LinkError):
            await link.write_outputs(outputs.model_copy(update={"heartbeat": heartbeat}))
        lost = link.lost
        losses += lost and not was_lost
        was_lost = lost
        finished = time.monotonic()
        slot += 1
        if finished > start + slot * cycle:
            late += 1
            slot = math.floor((finished - start) / cycle) + 1
    counters = link.counters
    await link.close()
    return {
        "losses": losses,
        "requests": counters.requests,
        "timeouts": counters.timeouts,
        "late": late,
        "reconnects": counters.reconnects,
    }


def _run_lane(modbus: ModbusMap, control: ControlConfig, seconds: float, conn: Connection) -> None:
    conn.send(asyncio.run(_lane(modbus, control, seconds)))


async def _measure(modbus: ModbusMap) -> LatencySummary:
    async with TagReader(modbus, 1.0) as reader:
        return await reader.latency(40)


class Load:
    """The busy processes, kept near a target load average."""

    def __init__(self, target: float, most: int, deadline: float) -> None:
        self.target, self.most, self.deadline = target, most, deadline
        self.workers: list[mp.process.BaseProcess] = []
        self.samples: list[float] = []

    def adjust(self) -> None:
        load = os.getloadavg()[0]
        self.samples.append(load)
        self.workers = [w for w in self.workers if w.is_alive()]
        if load < self.target - 0.5 and len(self.workers) < self.most:
            worker = CONTEXT.Process(target=_busy, args=(self.deadline,), daemon=True)
            worker.start()
            self.workers.append(worker)
        elif load > self.target + 0.5 and self.workers:
            self.workers.pop().terminate()

    def stop(self) -> None:
        for worker in self.workers:
            worker.terminate()
            worker.join(2.0)


def _start_plc(modbus: ModbusMap, scan_ms: float) -> tuple[mp.process.BaseProcess, Connection, int]:
    mine, theirs = CONTEXT.Pipe()
    process = CONTEXT.Process(target=_plc, args=(modbus, scan_ms, theirs), daemon=True)
    process.start()
    return process, mine, int(mine.recv())


def _row(name: str, control: ControlConfig, result: dict[str, float], minutes: float) -> str:
    per_hour = result["losses"] / minutes * 60
    return (
        f"{name:<9} {control.cycle_s:>7g} {control.request_timeout_s:>9g} "
        f"{control.link_loss_s:>11g} {int(result['losses']):>7d} {per_hour:>9.1f} "
        f"{int(result['timeouts']):>9d} {int(result['requests']):>9d} {int(result['late']):>6d}"
    )


def _proposed_control(base: ControlConfig, proposal: TimingProposal) -> ControlConfig:
    """The proposal as a profile takes it: a cycle above the cap (a host so loaded that
    its answers need one) at the cap, the request timeout then just inside it."""
    cycle = min(proposal.cycle_s, CYCLE_CAP_S)
    timeout = min(proposal.request_timeout_s, round(cycle - 0.005, 6))
    return ControlConfig.model_validate(
        {
            **base.model_dump(),
            "cycle_s": cycle,
            "request_timeout_s": timeout,
            "link_loss_s": max(proposal.link_loss_s, 2 * cycle),
            "plc_watchdog_s": proposal.plc_watchdog_s,
            "plc_heartbeat_timeout_s": max(base.plc_heartbeat_timeout_s, 2 * cycle),
        }
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--minutes", type=float, default=60.0)
    parser.add_argument("--load", type=float, default=4.0, help="target 1-minute load average")
    parser.add_argument("--busy-max", type=int, default=6, help="most busy processes")
    parser.add_argument("--scan-ms", type=float, default=0.0, help="PLC scan (0: answer at once)")
    parser.add_argument("--warmup", type=float, default=60.0, help="s of load before measuring")
    args = parser.parse_args()
    profile = load_profile(PROFILE)
    assert profile.plc is not None and profile.plc.modbus is not None
    base_map = profile.plc.modbus
    seconds = args.minutes * 60
    deadline = time.monotonic() + args.warmup + seconds + 120
    load = Load(args.load, args.busy_max, deadline)
    plcs = [_start_plc(base_map, args.scan_ms) for _ in range(2)]
    try:
        warm_until = time.monotonic() + args.warmup
        while time.monotonic() < warm_until:
            load.adjust()
            time.sleep(min(STEP_S, max(0.0, warm_until - time.monotonic())))
        maps = [base_map.model_copy(update={"port": port}) for _, _, port in plcs]
        latency = asyncio.run(_measure(maps[1]))
        proposal = propose(latency, requests_per_cycle(base_map), profile.control.cycle_s)
        lanes = {
            "defaults": profile.control,
            "proposed": _proposed_control(profile.control, proposal),
        }
        pipes = []
        for (name, control), modbus in zip(lanes.items(), maps, strict=True):
            mine, theirs = CONTEXT.Pipe()
            process = CONTEXT.Process(target=_run_lane, args=(modbus, control, seconds, theirs))
            process.start()
            pipes.append((name, control, process, mine))
        ends = time.monotonic() + seconds
        while time.monotonic() < ends:
            load.adjust()
            time.sleep(min(STEP_S, max(0.0, ends - time.monotonic())))
        results = [(name, control, mine.recv()) for name, control, _, mine in pipes]
        for _, _, lane, _ in pipes:
            lane.join(10.0)
    finally:
        load.stop()
        for plc, conn, _ in plcs:
            conn.send("stop")
            plc.join(5.0)
    samples = load.samples[-max(1, int(seconds / STEP_S)) :]
    print(
        f"link timing, lab map over loopback, {args.minutes:g} min per lane, side by side; "
        f"PLC scan {args.scan_ms:g} ms; load average (1 min) during the lanes: "
        f"mean {sum(samples) / len(samples):.2f}, min {min(samples):.2f}, max {max(samples):.2f} "
        f"(target {args.load:g}, busy processes at the end: {len(load.workers)})"
    )
    capped = " (its cycle above the cap: run at the cap)" if proposal.above_cap else ""
    print(f"io check measurement under load: {latency.line()}; proposed {proposal}{capped}")
    print(
        f"{'lane':<9} {'cycle_s':>7} {'timeout_s':>9} {'link_loss_s':>11} {'losses':>7} "
        f"{'per hour':>9} {'timeouts':>9} {'requests':>9} {'late':>6}"
    )
    for name, control, result in results:
        print(_row(name, control, result, args.minutes))


if __name__ == "__main__":
    main()
