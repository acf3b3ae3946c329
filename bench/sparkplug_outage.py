"""A broker outage of a two-crane site, end to end: buffered, born again, replayed in order.

    python bench/sparkplug_outage.py [--outage 30] [--press 2]

The site as an integrator runs it: ``crane-gateway run --site SITE.toml`` with two cranes
(the two-axis lab rig and the industrial example, each against a soft-PLC process of its
own) and its Sparkplug B edge node on Debian's mosquitto (started here on a free loopback
port, as the tests do: ``tests/mosquitto_support.py``), watched by a subscriber that is
not the product's client (paho) and decodes the payloads with the tests' own wire reader
(``tests/sparkplug_wire.py``). The broker is stopped for ``--outage`` seconds while both
trolleys move (pressed for ``--press`` s, then released), then started again on its port.

Printed: the records the node had buffered on disk when the broker came back, the
historical DDATA the subscriber received after the new session's NBIRTH and DBIRTHs,
whether they came after those births, in time order and one for one with the buffered
records (device and timestamp), how many were lost or dropped, and how long the replay
took. Target (issue 20): after a 30 s outage the new session is born again and the
buffered data arrive as historical metrics, in order, none lost. The baseline in the same
run: the live DDATA the node sent before the outage (its sequence unbroken).
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import os
import re
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path

import tomlkit

from gateway.demo.simulator import SimulatorProcess

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))  # the tests' broker and subscriber: not part of the package
from tests.mosquitto_support import Mosquitto, Received, Subscriber  # noqa: E402

CRANES = {
    "bay-1": REPO / "plc_profiles" / "lab-rig-2axis-modbus.toml",
    "bay-2": REPO / "plc_profiles" / "industrial-example-modbus.toml",
}
API_LINE = re.compile(r"API on (http://127\.0\.0\.1:\d+)/api/v1 ")


@contextlib.contextmanager
def soft_plcs(folder: Path) -> Iterator[dict[str, SimulatorProcess]]:
    plcs: dict[str, SimulatorProcess] = {}
    try:
        for name, profile in CRANES.items():
            (folder / name).mkdir()
            plc = SimulatorProcess(profile, folder / name / "rec.csv", modbus_port=0)
            plc.start()
            plcs[name] = plc
        yield plcs
    finally:
        for plc in plcs.values():
            plc.close()


def write_site(folder: Path, plcs: dict[str, SimulatorProcess], broker_port: int) -> Path:
    lines = []
    for name, source in CRANES.items():
        document = tomlkit.parse(source.read_text(encoding="utf-8"))
        document["plc"]["modbus"]["port"] = plcs[name].modbus_port  # type: ignore[index]
        (folder / name / source.name).write_text(tomlkit.dumps(document), encoding="utf-8")
        lines.append(f'[cranes.{name}]\nprofile = "{name}/{source.name}"\n')
    lines.append(
        f'[north.mqtt]\nenabled = true\nport = {broker_port}\ngroup_id = "plant"\n'
        'edge_node_id = "hall-gw"\nbuffer_dir = "mqtt-buffer"\n'
    )
    site = folder / "site.toml"
    site.write_text("".join(lines), encoding="utf-8")
    return site


def buffered(folder: Path) -> list[dict[str, object]]:
    """The records waiting on disk, oldest first (``gateway.north.sparkplug_buffer``)."""
    return [
        json.loads(line)
        for segment in sorted(folder.glob("sparkplug-buffer-*.jsonl"))
        for line in segment.read_text(encoding="utf-8").splitlines()
    ]


def historical(messages: list[Received]) -> list[tuple[int, str | None, int]]:
    """(index, device, timestamp) of each DDATA whose metrics are historical, in order."""
    found = []
    for index, message in enumerate(messages):
        if message.kind != "DDATA":
            continue
        metrics = message.decoded().metrics
        if metrics and all(metric.is_historical for metric in metrics):
            found.append((index, message.device, metrics[0].timestamp or 0))
    return found


def run(outage_s: float, press_s: float, folder: Path) -> None:
    broker_dir = folder / "broker"
    broker_dir.mkdir()
    broker = Mosquitto(broker_dir)
    broker.start()
    host = Subscriber(broker.port).start()
    try:
        with soft_plcs(folder) as plcs:
            site = write_site(folder, plcs, broker.port)
            argv = [sys.executable, "-m", "gateway.cli", "run", "--site", str(site)]
            argv += ["--api", "127.0.0.1:0", "--stop-api", "off", "--log-level", "warning"]
            with (folder / "gateway.log").open("w") as log:
                gateway = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=log, text=True)
            try:
                asyncio.run(outage(gateway, broker, host, plcs, outage_s, press_s, folder))
            finally:
                gateway.send_signal(signal.SIGTERM)
                gateway.wait(60)
    finally:
        host.stop()
        broker.stop()


async def outage(
    gateway: subprocess.Popen[str],
    broker: Mosquitto,
    host: Subscriber,
    plcs: dict[str, SimulatorProcess],
    outage_s: float,
    press_s: float,
    folder: Path,
) -> None:
    assert gateway.stdout is not None
    while not API_LINE.search(gateway.stdout.readline()):
        assert gateway.poll() is None, "run ended before its API listened"
    for name in CRANES:
        await host.wait_for("DBIRTH", name, timeout_s=60)
    await asyncio.sleep(2.0)
    live = host.received("DDATA")
    broker.stop()
    began = time.monotonic()
    for plc in plcs.values():
        plc.operate("press_forward")
    await asyncio.sleep(press_s)
    for plc in plcs.values():
        plc.operate("release_forward")
    await asyncio.sleep(max(0.0, outage_s - (time.monotonic() - began)))
    on_disk = buffered(folder / "mqtt-buffer")
    seen = host.count()
    broker.start()
    back = time.monotonic()
    await host.wait_for("NBIRTH", after=seen, timeout_s=60)
    for name in CRANES:
        await host.wait_for("DBIRTH", name, after=seen, timeout_s=60)
    replayed: list[tuple[int, str | None, int]] = []
    settled = time.monotonic()
    while time.monotonic() - settled < 3.0:  # until nothing new has come for 3 s
        now = historical(host.received()[seen:])
        if len(now) != len(replayed):
            replayed, settled = now, time.monotonic()
        await asyncio.sleep(0.2)
    replay_s = settled - back
    session = host.received()[seen:]
    births = [i for i, m in enumerate(session) if m.kind in ("NBIRTH", "DBIRTH")]
    first_history = replayed[0][0] if replayed else len(session)
    expected = [(str(r["device"]), int(str(r["timestamp_ms"]))) for r in on_disk]
    one_for_one = [(device, stamp) for _, device, stamp in replayed[: len(expected)]] == expected
    stamps = [stamp for _, _, stamp in replayed]
    print(f"two-crane site, broker stopped {outage_s:g} s with both trolleys moving")
    print(f"{'':<44} {'count':>8}")
    print(f"{'live DDATA before the outage (baseline)':<44} {len(live):>8}")
    print(f"{'records buffered on disk at the restart':<44} {len(on_disk):>8}")
    print(f"{'historical DDATA received after it':<44} {len(replayed):>8}")
    print(f"{'lost (buffered, never received)':<44} {max(0, len(on_disk) - len(replayed)):>8}")
    print(
        f"births first: {max(births[: 1 + len(CRANES)]) < first_history}; "
        f"in time order: {stamps == sorted(stamps)}; one for one with the buffer: "
        f"{one_for_one}; replay done {replay_s:.1f} s after the broker came back"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--outage", type=float, default=30.0)
    parser.add_argument("--press", type=float, default=2.0)
    args = parser.parse_args()
    os.environ.pop("CRANE_GATEWAY_TOKEN", None)
    with tempfile.TemporaryDirectory(prefix="sparkplug-outage-") as tmp:
        run(args.outage, args.press, Path(tmp))


if __name__ == "__main__":
    main()
