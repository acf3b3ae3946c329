"""What the audit's durability costs: an intent line appended, against appended and fsynced.

    python bench/audit_sync.py [--repeat 300] [FOLDER ...]

Per folder (default: the system's temporary folder and the current one; give the gateway's
state folder to measure its disk), the median and the 99th percentile of writing one
intent line (``AuditRequest.intent``: open, append, close, on the event loop in the
gateway) and of the same followed by ``AuditLog.sync`` (the fsync the worker thread runs
before it saves a profile change), in milliseconds, side by side in the same run.
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

from gateway.audit import AuditLog
from gateway.tokens import Identity, Role

WHO = Identity("eve", Role.ENGINEER)
BODY = '{"hoist_speed_max_mps": 0.301, "cycle_s": 0.02, "link_loss_s": 0.1}'


def percentiles(action: Callable[[], object], repeat: int) -> tuple[float, float]:
    times = []
    for _ in range(repeat):
        start = time.perf_counter()
        action()
        times.append((time.perf_counter() - start) * 1000)
    times.sort()
    return statistics.median(times), times[min(len(times) - 1, int(0.99 * len(times)))]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=300)
    parser.add_argument("folders", nargs="*", default=[tempfile.gettempdir(), "."])
    args = parser.parse_args()
    print("| folder | intent line, median / p99 | + fsync, median / p99 |")
    print("|---|---|---|")
    for folder in args.folders:
        with tempfile.TemporaryDirectory(dir=folder) as scratch:
            audit = AuditLog(Path(scratch) / "audit.jsonl")

            def intent(audit: AuditLog = audit) -> None:
                audit.begin(WHO, "config/control").intent(BODY)

            def synced(audit: AuditLog = audit) -> None:
                intent(audit)
                audit.sync()

            plain = percentiles(intent, args.repeat)
            durable = percentiles(synced, args.repeat)
        print(
            f"| {folder} | {plain[0]:.3f} / {plain[1]:.3f} ms "
            f"| {durable[0]:.3f} / {durable[1]:.3f} ms |"
        )


if __name__ == "__main__":
    main()
