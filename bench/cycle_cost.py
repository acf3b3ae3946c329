"""CPU per control cycle of one idle crane against a real soft-PLC.

    python bench/cycle_cost.py [--seconds 20] [--repeat 3] [--rig lab-rig-2axis ...]

Per crane geometry (by default the two-axis lab rig and the industrial example), one real
gateway service (its cycle process) against a soft-PLC process of its own over Modbus on
loopback, idle once its link is up and its planner worker has warmed up. Over
``--seconds`` it reads the cycle process's user + system CPU time (/proc/PID/stat) and its
cycle count (the state's ``cycle.cycles``), and prints the CPU per cycle (us) and what
that is at the profile's cycle rate (% of one core). That figure is far less sensitive to
the host's load than lateness: it is work, not waiting. ``--repeat`` windows are taken on
the same process, and the lowest and the median are printed.

Then the gateway is stopped and the same soft-PLC is driven by this process's bare loops
on the same deadline timer (``MonotonicClock.sleep_until``) for ``--floor`` cycles each,
timed by this thread's CPU clock: the timer alone; the cycle's requests (the map's input
reads and output writes every cycle, its sensor reads every 5th) over a bare
pymodbus client (no decoding, no checks, no supervisor); and the same request frames over
a bare asyncio socket protocol. They are what the wait and the Modbus round trips cost
with nothing of the gateway's around them: the floor that Python-level work in the cycle
cannot go below.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import math
import shutil
import statistics
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "bench"))

from crane_cost import cpu_s, warmed_up  # noqa: E402

RIGS: dict[str, str | Path] = {
    "lab-rig-2axis": "lab-rig-2axis",
    "industrial-example": REPO / "plc_profiles" / "industrial-example-modbus.toml",
}


def one(
    name: str, seconds: float, repeat: int, floor: int, workdir: Path
) -> tuple[list[float], dict[str, float]]:
    """CPU us per cycle of ``name``'s cycle process, one figure per window; and the bare
    loops' (``floors``) against the same soft-PLC."""
    from gateway.demo.runner import DemoRig, clear_start_up_fault, wait_for

    crane = RIGS[name]
    where = workdir / name
    where.mkdir()
    if isinstance(crane, Path):
        copy = where / crane.name
        shutil.copyfile(crane, copy)
        rig = DemoRig("modbus", where, profile=copy)
    else:
        rig = DemoRig("modbus", where, rig=crane)
    with contextlib.ExitStack() as stack:
        stack.enter_context(rig)
        service = rig.service
        wait_for(lambda: service.snapshot().link.state == "connected", 30, "the PLC link")
        clear_start_up_fault(service)
        warmed_up([rig])
        pid = service.snapshot().process.pid
        assert pid is not None
        figures = []
        for _ in range(repeat):
            cycles0, cpu0 = service.snapshot().cycle.cycles, cpu_s(pid)
            time.sleep(seconds)
            cycles1, cpu1 = service.snapshot().cycle.cycles, cpu_s(pid)
            figures.append((cpu1 - cpu0) / (cycles1 - cycles0) * 1e6)
        service.stop()
        floors = asyncio.run(floors_of(rig.profile, rig.port, floor)) if floor else {}
        return figures, floors


async def floors_of(profile_path: Path, port: int, cycles: int) -> dict[str, float]:
    """CPU us per cycle of the bare loops (see the module's docstring)."""
    import struct

    from pymodbus.client import AsyncModbusTcpClient

    from gateway.clock import MONOTONIC
    from gateway.plc.maps import ModbusMap
    from gateway.plc.modbus_requests import input_reads, output_writes, sensor_reads
    from gateway.profiles import load_profile

    modbus = load_profile(profile_path).plc.modbus
    assert isinstance(modbus, ModbusMap)
    unit = modbus.unit_id
    reads, sensors, writes = input_reads(modbus), sensor_reads(modbus), output_writes(modbus)
    assert all(r.table == "holding" for r in (*reads, *sensors, *writes)), "registers only"

    async def timed(request) -> float:  # type: ignore[no-untyped-def]
        start, cpu = MONOTONIC.now(), time.thread_time()
        for k in range(cycles):
            await MONOTONIC.sleep_until(start + (k + 1) * 0.02)
            await request(k)
        return (time.thread_time() - cpu) / cycles * 1e6

    async def nothing(_k: int) -> None:
        return None

    client = AsyncModbusTcpClient("127.0.0.1", port=port, timeout=0.03, retries=0)
    await client.connect()
    bare: Bare

    async def bare_pymodbus(k: int) -> None:
        for r in reads:
            async with asyncio.timeout(0.015):
                await client.read_holding_registers(r.start, count=r.count, device_id=unit)
        for r in writes:
            async with asyncio.timeout(0.015):
                await client.write_registers(r.start, [0] * r.count, device_id=unit)
        if k % 5 == 0:
            for r in sensors:
                async with asyncio.timeout(0.015):
                    await client.read_holding_registers(r.start, count=r.count, device_id=unit)

    loop = asyncio.get_running_loop()

    class Bare(asyncio.Protocol):
        def __init__(self) -> None:
            self.answer: asyncio.Future[bytes] | None = None
            self.buffer = b""

        def data_received(self, data: bytes) -> None:
            self.buffer += data
            if len(self.buffer) >= 6 and len(self.buffer) >= 6 + int.from_bytes(
                self.buffer[4:6], "big"
            ):
                answer, self.answer, self.buffer = self.answer, None, b""
                if answer is not None and not answer.done():
                    answer.set_result(data)

    tid = 0

    async def exchange(pdu: bytes) -> None:
        nonlocal tid
        tid = (tid + 1) & 0xFFFF
        bare.answer = loop.create_future()
        transport.write(struct.pack(">HHHB", tid, 0, len(pdu) + 1, unit) + pdu)
        async with asyncio.timeout(0.015):
            await bare.answer

    async def bare_socket(k: int) -> None:
        for r in reads:
            await exchange(struct.pack(">BHH", 3, r.start, r.count))
        for r in writes:
            words = struct.pack(f">{r.count}H", *([0] * r.count))
            await exchange(struct.pack(">BHHB", 16, r.start, r.count, 2 * r.count) + words)
        if k % 5 == 0:
            for r in sensors:
                await exchange(struct.pack(">BHH", 3, r.start, r.count))

    floors = {"timer alone": await timed(nothing)}
    try:
        floors["bare pymodbus"] = await timed(bare_pymodbus)
    except TimeoutError:  # a host stall beyond the request timeout: no figure, say so
        floors["bare pymodbus"] = math.nan
    finally:
        client.close()
    await asyncio.sleep(0.5)  # one client at a time
    transport, bare = await loop.create_connection(Bare, "127.0.0.1", port)
    try:
        floors["bare socket"] = await timed(bare_socket)
    except TimeoutError:
        floors["bare socket"] = math.nan
    finally:
        transport.close()
    return floors


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=20.0)
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--rig", action="append", choices=sorted(RIGS))
    parser.add_argument("--floor", type=int, default=1000, help="cycles of each bare loop")
    args = parser.parse_args()
    cycle_hz = 50.0
    print(f"idle cycle process, {args.repeat} x {args.seconds:g} s; CPU us per cycle")
    with tempfile.TemporaryDirectory(prefix="cycle-cost-") as tmp:
        for name in args.rig or list(RIGS):
            figures, floors = one(name, args.seconds, args.repeat, args.floor, Path(tmp))
            low, mid = min(figures), statistics.median(figures)
            print(
                f"{name:<20} min {low:7.0f} us  median {mid:7.0f} us"
                f"  ({low * cycle_hz / 1e4:.2f}-{mid * cycle_hz / 1e4:.2f} % of a core at"
                f" {cycle_hz:g} Hz)  windows: {', '.join(f'{f:.0f}' for f in figures)}"
            )
            for what, us in floors.items():
                print(f"  {what:<18} {us:7.0f} us  ({us * cycle_hz / 1e4:.2f} % of a core)")


if __name__ == "__main__":
    main()
