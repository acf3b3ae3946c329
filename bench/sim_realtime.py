"""Real-time pacing of the soft-PLC: clock drift over a long run, and the fastest --speed.

    python bench/sim_realtime.py [--duration 60] [--trial 3] [--no-modbus]

Three measurements in one run, all with the lab rig and (unless --no-modbus) the Modbus
server serving the image to a client in the same event loop that plays the gateway at a
20 ms cycle (one block write, one block read), the load of a hardware-in-the-loop test:

1. `SoftPlc.run` with `RealTimeClock` for ``--duration`` wall seconds at speed 1: the
   simulated clock against the wall clock (target: drift < 5 ms);
2. the baseline, a naive loop that steps 1 ms and then sleeps 1 ms, over the same duration;
3. the fastest sustained speed factor: trials of ``--trial`` wall seconds at doubling
   speeds, then bisection between the last pass and the first failure, and the ceiling.

Lag is sampled every 50 ms as simulated time minus scheduled time, in wall seconds; "drift
at end" is the same at the moment the run finishes. A run is sustained when it ends less
than 5 ms off schedule and is within 5 ms of it in 95 % of the samples: it keeps pace.
Single large lags (p99, max) are the process not getting a core while other processes
load the 2 cores; they are caught up at once and do not accumulate, which the drift at
the end shows.
The ceiling is the free-running rate under the same load (a clock that is always ahead),
the most any --speed could reach with no headroom left.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import os
import platform
import statistics
import time
from collections.abc import Awaitable, Callable
from dataclasses import dataclass
from pathlib import Path

from pymodbus.client import AsyncModbusTcpClient

from gateway.plc.register_codec import decode_block, encode_block
from gateway.plc.signal_names import outputs_from_signals, signals_of_outputs
from gateway.profiles import load_profile
from sim_plant.clock import RealTimeClock
from sim_plant.modbus_server import serve_modbus
from sim_plant.softplc import SoftPlc

PROFILE = Path(__file__).resolve().parents[1] / "plc_profiles" / "lab-rig-modbus.toml"
TARGET_DRIFT_S = 0.005
SAMPLE_S = 0.05


@dataclass
class DriftResult:
    """One run; all times in wall seconds."""

    name: str
    speed: float
    wall_s: float
    final_drift_s: float
    median_lag_s: float
    p95_lag_s: float
    p99_lag_s: float
    max_lag_s: float
    gateway_cycles: int

    @property
    def sustained(self) -> bool:
        return abs(self.final_drift_s) < TARGET_DRIFT_S and self.p95_lag_s < TARGET_DRIFT_S

    def row(self) -> str:
        return (
            f"| {self.name} | {self.speed:g} | {self.wall_s:.1f} | "
            f"{self.final_drift_s * 1e3:+.2f} | {self.median_lag_s * 1e3:.2f} | "
            f"{self.p95_lag_s * 1e3:.2f} | "
            f"{self.p99_lag_s * 1e3:.2f} | {self.max_lag_s * 1e3:.2f} | "
            f"{self.gateway_cycles} | {'yes' if self.sustained else 'no'} |"
        )


HEADER = (
    "| loop | speed | wall s | drift at end ms | median lag ms | p95 lag ms | p99 lag ms "
    "| max lag ms | gateway cycles | sustained |\n|---|---|---|---|---|---|---|---|---|---|"
)


async def _gateway(sim: SoftPlc, port: int, stop: asyncio.Event) -> int:
    """A 20 ms gateway cycle over Modbus (deadline-paced too, so it does not drift itself)."""
    modbus_map = load_profile(PROFILE).plc.modbus
    client = AsyncModbusTcpClient("127.0.0.1", port=port)
    await client.connect()
    cycles, start = 0, time.monotonic()
    while not stop.is_set():
        outputs = outputs_from_signals({"heartbeat": cycles & 0xFFFF, "run": False})
        words = encode_block(modbus_map.outputs, signals_of_outputs(outputs))
        await client.write_registers(address=10, values=words, device_id=1)
        reply = await client.read_holding_registers(address=0, count=8, device_id=1)
        decode_block(modbus_map.inputs, reply.registers)
        cycles += 1
        await asyncio.sleep(max(0.0, start + cycles * 0.020 - time.monotonic()))
    client.close()
    return cycles


async def _with_load(
    sim: SoftPlc, modbus: bool, body: Callable[[], Awaitable[None]]
) -> tuple[float, int]:
    """Run ``body`` while the Modbus server and its gateway client run; wall s and cycles."""
    stop = asyncio.Event()
    handle = await serve_modbus(sim.image, load_profile(PROFILE).plc.modbus, "127.0.0.1", 0)
    gateway = asyncio.create_task(_gateway(sim, handle.port, stop)) if modbus else None
    start = time.monotonic()
    try:
        await body()
    finally:
        wall = time.monotonic() - start
        stop.set()
        cycles = await gateway if gateway is not None else 0
        await handle.stop()
    return wall, cycles


def _new_sim() -> SoftPlc:
    sim = SoftPlc(load_profile(PROFILE).crane)
    sim.plant.theta1 = 0.05  # a live swing: the physics does real work every tick
    return sim


def _result(
    name: str, speed: float, wall: float, final: float, lags: list[float], cycles: int
) -> DriftResult:
    magnitudes = sorted(abs(lag) for lag in lags)
    return DriftResult(
        name=name,
        speed=speed,
        wall_s=wall,
        final_drift_s=final,
        median_lag_s=statistics.median(magnitudes),
        p95_lag_s=magnitudes[int(0.95 * (len(magnitudes) - 1))],
        p99_lag_s=magnitudes[int(0.99 * (len(magnitudes) - 1))],
        max_lag_s=magnitudes[-1],
        gateway_cycles=cycles,
    )


async def deadline_run(duration: float, speed: float, modbus: bool) -> DriftResult:
    sim = _new_sim()
    clock = RealTimeClock(speed)
    lags: list[float] = []
    final: list[float] = []

    async def body() -> None:
        runner = asyncio.create_task(sim.run(clock, duration * speed))
        runner.add_done_callback(lambda _: final.append(sim.time_s - clock.elapsed()))
        await asyncio.sleep(0)  # let run() start the clock
        while not runner.done():
            lags.append(sim.time_s - clock.elapsed())
            await asyncio.sleep(SAMPLE_S)
        await runner

    wall, cycles = await _with_load(sim, modbus, body)
    wall_lags = [lag / speed for lag in lags]
    return _result("deadline (SoftPlc.run)", speed, wall, final[0] / speed, wall_lags, cycles)


async def naive_run(duration: float, modbus: bool) -> DriftResult:
    sim = _new_sim()
    step = sim.config.step_s
    lags: list[float] = []
    final: list[float] = []

    async def body() -> None:
        start = time.monotonic()
        next_sample = 0.0
        while (elapsed := time.monotonic() - start) < duration:
            if elapsed >= next_sample:
                lags.append(sim.time_s - elapsed)
                next_sample += SAMPLE_S
            sim.step(step)
            await asyncio.sleep(step)
        final.append(sim.time_s - (time.monotonic() - start))

    wall, cycles = await _with_load(sim, modbus, body)
    return _result("naive (step 1 ms, sleep 1 ms)", 1.0, wall, final[0], lags, cycles)


async def max_speed(trial_s: float, modbus: bool) -> tuple[float, list[DriftResult]]:
    """Doubling, then bisection; a failed trial is repeated once, as a stall by another
    process can spoil one trial's end."""
    trials: list[DriftResult] = []

    async def sustains(speed: float) -> bool:
        for _ in range(2):
            trials.append(await deadline_run(trial_s, speed, modbus))
            if trials[-1].sustained:
                return True
        return False

    passed, speed = 1.0, 2.0
    while await sustains(speed):
        passed, speed = speed, speed * 2
    failed = speed
    for _ in range(3):
        middle = round((passed + failed) / 2)
        if middle in (passed, failed):
            break
        passed, failed = (middle, failed) if await sustains(middle) else (passed, middle)
    return passed, trials


async def ceiling(trial_s: float, modbus: bool) -> float:
    """Simulated seconds per wall second when the loop never waits."""
    sim = _new_sim()

    async def body() -> None:
        runner = asyncio.create_task(sim.run(RealTimeClock(speed=1e6)))
        await asyncio.sleep(trial_s)
        runner.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await runner

    wall, _ = await _with_load(sim, modbus, body)
    return sim.time_s / wall


def tick_cost_us() -> float:
    sim = _new_sim()
    start = time.perf_counter()
    sim.step(5.0)
    return (time.perf_counter() - start) / sim.ticks * 1e6


async def main_async(args: argparse.Namespace) -> None:
    modbus = not args.no_modbus
    load = "Modbus server + 20 ms gateway client" if modbus else "no protocol load"
    print(f"# crane-sim real-time pacing ({platform.python_version()}, {os.cpu_count()} cores)")
    print(f"# load: {load}; lag sampled every {SAMPLE_S * 1000:.0f} ms")
    print(f"# stepping-mode cost: {tick_cost_us():.1f} us per 1 ms tick\n")
    deadline = await deadline_run(args.duration, 1.0, modbus)
    naive = await naive_run(args.duration, modbus)
    print(f"{args.duration:g} s at speed 1:\n\n{HEADER}\n{deadline.row()}\n{naive.row()}")
    best, trials = await max_speed(args.trial, modbus)
    print(f"\nspeed trials, {args.trial:g} s wall each:\n\n{HEADER}")
    for trial in trials:
        print(trial.row())
    print(f"\nmax sustained --speed: {best:g}")
    print(f"ceiling (free-running, same load): {await ceiling(args.trial, modbus):.0f}x real time")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=60.0, help="drift runs, wall s")
    parser.add_argument("--trial", type=float, default=3.0, help="each speed trial, wall s")
    parser.add_argument("--no-modbus", action="store_true", help="without protocol load")
    asyncio.run(main_async(parser.parse_args()))


if __name__ == "__main__":
    main()
