"""What the I/O area of the cycle record costs the cycle: one record written per cycle
without it, against the same with every mapped input and output of a profile's map.

    python bench/record_io.py [--repeat 20000] [PROFILE ...]

Per profile (default: the lab rig, its two-axis and the foreign warehouse layout), the
median and the 99th percentile of ``RecordSink.append``'s work (``IoSource.values`` from
a link's last read and write, then ``RecordWriter.write``) in microseconds, beside the
same record written without the I/O area, in the same run.
"""

from __future__ import annotations

import argparse
import statistics
import time
from collections.abc import Callable
from pathlib import Path

from gateway.control.cycle_record import CycleCounters, RecordLayout, RecordWriter
from gateway.control.from_profile import make_link
from gateway.control.io_image import IoSource, io_tags
from gateway.control.shared_ring import RingWriter, ring_bytes
from gateway.control.telemetry import AxisSample, make_sample
from gateway.plc.link import LinkState
from gateway.profiles import Profile, load_profile
from gateway.service import _not_started

REPO = Path(__file__).resolve().parents[1]
PROFILES = [
    REPO / "plc_profiles" / "lab-rig-modbus.toml",
    REPO / "plc_profiles" / "lab-rig-2axis-modbus.toml",
    REPO / "tests" / "profiles" / "warehouse-foreign-modbus.toml",
]
AT_REST = AxisSample(
    state=0,
    fault_code=0,
    setpoint_mps=0.0,
    speed_mps=0.0,
    frequency_setpoint_hz=0.0,
    theta1_deg=None,
    theta2_deg=None,
    dmp_deg=None,
    bypass=False,
    speed_reference=1.0,
    positioning=False,
    target_position_m=None,
)


def percentiles(action: Callable[[], object], repeat: int) -> tuple[float, float]:
    times = []
    for _ in range(repeat):
        start = time.perf_counter()
        action()
        times.append((time.perf_counter() - start) * 1e6)
    times.sort()
    return statistics.median(times), times[min(len(times) - 1, int(0.99 * len(times)))]


def measure(profile: Profile, with_io: bool, repeat: int) -> tuple[float, float]:
    """One record per call, as ``RecordSink.append`` writes it, ``with_io`` or without."""
    tags = io_tags(profile) if with_io else []
    link = make_link(profile)
    link.last_read = {t.signal: 1.5 for t in tags if t.direction == "input"}
    link.last_written = {t.signal: 2.5 for t in tags if t.direction == "output"}
    status = _not_started(profile)
    sample = make_sample(0, 0.0, 1.0, 0.1, 0.2, {n: AT_REST for n in profile.axis_names})
    counters = CycleCounters(1, 0, 0)
    layout = RecordLayout(profile.axis_names, len(tags))
    ring = RingWriter(memoryview(bytearray(ring_bytes(layout.size, 64))), layout.struct, 64)
    writer = RecordWriter(ring, layout)
    source = IoSource(tags)

    def once() -> None:
        io = source.values(link)
        writer.write(0.0, sample, status, LinkState.CONNECTED, link.counters, counters, io)

    return percentiles(once, repeat)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=20000)
    parser.add_argument("profiles", nargs="*", type=Path, default=PROFILES)
    args = parser.parse_args()
    print("| profile | tags | record without I/O, median / p99 | with I/O, median / p99 |")
    print("|---|---|---|---|")
    for path in args.profiles:
        profile = load_profile(path)
        bare = measure(profile, False, args.repeat)
        with_io = measure(profile, True, args.repeat)
        print(
            f"| {path.name} | {len(io_tags(profile))} | {bare[0]:.1f} / {bare[1]:.1f} µs "
            f"| {with_io[0]:.1f} / {with_io[1]:.1f} µs |"
        )


if __name__ == "__main__":
    main()
