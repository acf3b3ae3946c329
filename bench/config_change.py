"""What a configuration costs on its way to the control cycle, per bundled profile.

    python bench/config_change.py [--repeat 20]

Printed per profile (best and median of ``--repeat`` runs, milliseconds): validating the
profile from JSON (what the cycle process did with every change before it received the
checked result), planning it (``plan_profile``: the freshness check and every payload's
shaper on every axis), and pickling and unpickling the ``PlannedProfile`` that now crosses
the pipe, with the sizes of both representations; and how long the supervisor takes a
configuration with its plans given, against planning it where it is taken (the cycle's
lock is held for that long, and a cycle is 20 ms).
"""

from __future__ import annotations

import argparse
import pickle
import statistics
import time
from collections.abc import Callable
from pathlib import Path

from gateway.control.payload_plans import plan_profile
from gateway.control.supervisor import Supervisor
from gateway.profiles import Profile, load_profile

PROFILES = Path(__file__).resolve().parents[1] / "plc_profiles"
BUNDLED = (
    "lab-rig-modbus.toml",
    "lab-rig-2axis-modbus.toml",
    "industrial-example-modbus.toml",
)


def timed(action: Callable[[], object], repeat: int) -> str:
    times = []
    for _ in range(repeat):
        start = time.perf_counter()
        action()
        times.append(time.perf_counter() - start)
    return f"{min(times) * 1e3:7.2f} / {statistics.median(times) * 1e3:7.2f} ms"


def measure(name: str, repeat: int) -> None:
    profile = load_profile(PROFILES / name)
    planned = plan_profile(profile)
    as_json = profile.model_dump_json()
    blob = pickle.dumps(planned)
    assert pickle.loads(blob).profile == profile
    supervisor = Supervisor(profile, plans=planned.plans)
    print(f"{name}: JSON {len(as_json)} bytes, PlannedProfile pickled {len(blob)} bytes")
    rows: dict[str, Callable[[], object]] = {
        "validate from JSON": lambda: Profile.model_validate_json(as_json),
        "plan_profile": lambda: plan_profile(profile),
        "pickle PlannedProfile": lambda: pickle.dumps(planned),
        "unpickle PlannedProfile": lambda: pickle.loads(blob),
        "supervisor takes it, plans given": lambda: supervisor.reconfigure(
            profile, plans=planned.plans
        ),
        "supervisor takes it, plans there": lambda: supervisor.reconfigure(profile),
    }
    for label, action in rows.items():
        print(f"  {label:34} {timed(action, repeat)}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=20)
    args = parser.parse_args()
    print("best / median of", args.repeat)
    for name in BUNDLED:
        measure(name, args.repeat)


if __name__ == "__main__":
    main()
