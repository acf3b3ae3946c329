"""A site of two cranes in one `run`: one crane's dead cycle or dead PLC disturbs no other.

Wired as an integrator runs it: `crane-gateway run --site SITE.toml` in a process of its
own, two soft-PLCs (the lab rig and the industrial example: two geometries, two maps), a
real mosquitto broker and a Sparkplug B subscriber of the test's own (paho, the payloads
decoded by the test's wire reader). While bay-1's cycle process is killed with SIGKILL and
later its PLC is switched off, bay-2 is polled through the site's one API: its cycle
process, its cycle count, its link and its fault must not notice, and the broker must see
bay-1's DDEATH and DBIRTH only. Then bay-2 alone is restarted over REST, and bay-1's
cycle does not notice that either.
"""

from __future__ import annotations

import asyncio
import os
import re
import signal
import sys
import time
from collections.abc import AsyncIterator, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import httpx
import pytest
import tomlkit

from gateway.cli_commands.run_command import TOKEN_ENV, TOKEN_FILE_ENV
from gateway.codes import FaultCode, GatewayState
from gateway.demo.simulator import SimulatorProcess
from gateway.demo.swing_report import load_recording
from tests.api_support import AUTH, TOKEN
from tests.hil_support import plane_swing_deg, recorded_until
from tests.mosquitto_support import Mosquitto, Subscriber
from tests.sim_support import LAB_RIG_MODBUS, REPO, wait_until

pytestmark = [pytest.mark.hil]

INDUSTRIAL = REPO / "plc_profiles" / "industrial-example-modbus.toml"
CRANES = {"bay-1": LAB_RIG_MODBUS, "bay-2": INDUSTRIAL}
API_LINE = re.compile(r"API on (http://127\.0\.0\.1:\d+)/api/v1 ")
POLL_S = 0.05
WATCH_S = 4.0  # longer than either crane's pendulum periods: the swing's full amplitude
SWING_LEFT_DEG = 0.05  # as a one-crane gateway's kill -9 (tests/test_hil_process_faults.py)


@dataclass
class Site:
    url: str
    process: asyncio.subprocess.Process
    plcs: dict[str, SimulatorProcess]
    host: Subscriber


def _profile_copy(folder: Path, source: Path, port: int) -> Path:
    document = tomlkit.parse(source.read_text(encoding="utf-8"))
    document["plc"]["modbus"]["port"] = port  # type: ignore[index]
    target = folder / source.name
    target.write_text(tomlkit.dumps(document), encoding="utf-8")
    return target


@pytest.fixture
def plcs(tmp_path: Path) -> Iterator[dict[str, SimulatorProcess]]:
    started: dict[str, SimulatorProcess] = {}
    try:
        for name, profile in CRANES.items():
            folder = tmp_path / name
            folder.mkdir()
            plc = SimulatorProcess(profile, folder / "rec.csv", modbus_port=0, log=folder / "log")
            plc.start()
            started[name] = plc
        yield started
    finally:
        for plc in started.values():
            plc.close()


@pytest.fixture
async def site(
    tmp_path: Path, plcs: dict[str, SimulatorProcess], broker: Mosquitto
) -> AsyncIterator[Site]:
    lines = []
    for name, profile in CRANES.items():
        port = plcs[name].modbus_port
        assert port
        copy = _profile_copy(tmp_path / name, profile, port)
        lines.append(f'[cranes.{name}]\nprofile = "{copy.relative_to(tmp_path)}"\n')
    lines.append(
        f'[north.mqtt]\nenabled = true\nport = {broker.port}\ngroup_id = "plant"\n'
        'edge_node_id = "hall-gw"\nbuffer_dir = "mqtt-buffer"\n'
    )
    site_file = tmp_path / "site.toml"
    site_file.write_text("".join(lines), encoding="utf-8")
    token_file = tmp_path / "token"
    token_file.write_text(TOKEN, encoding="utf-8")
    environ = {k: v for k, v in os.environ.items() if k not in (TOKEN_ENV, TOKEN_FILE_ENV)}
    host = Subscriber(broker.port).start()
    process = await asyncio.create_subprocess_exec(
        *(sys.executable, "-m", "gateway.cli", "run", "--site", str(site_file)),
        *("--api", "127.0.0.1:0", "--stop-api", "off"),
        env={**environ, TOKEN_FILE_ENV: str(token_file)},
        stdout=asyncio.subprocess.PIPE,
        stderr=asyncio.subprocess.PIPE,
    )
    assert process.stdout is not None
    try:
        url = ""
        while not url:
            line = (await asyncio.wait_for(process.stdout.readline(), 60)).decode()
            assert line, "run ended before its API listened"
            found = API_LINE.search(line)
            url = found.group(1) if found else ""
        yield Site(url, process, plcs, host)
        if process.returncode is None:  # a test that killed it has waited for it
            process.send_signal(signal.SIGTERM)
            _out, err = await asyncio.wait_for(process.communicate(), 30)
            assert process.returncode == 143, err.decode()[-2000:]
    finally:
        if process.returncode is None:
            process.kill()
            await process.wait()
        host.stop()


async def _cranes(client: httpx.AsyncClient) -> dict[str, dict[str, Any]]:
    answer = await client.get("/api/v1/cranes")
    assert answer.status_code == 200, answer.text
    return {crane["name"]: crane for crane in answer.json()}


async def _state(client: httpx.AsyncClient, name: str) -> dict[str, Any]:
    answer = await client.get(f"/api/v1/cranes/{name}/state")
    assert answer.status_code == 200, answer.text
    body: dict[str, Any] = answer.json()
    return body


async def _until(what: str, timeout_s: float, check: Any) -> None:
    deadline = time.monotonic() + timeout_s
    while not await check():
        assert time.monotonic() < deadline, f"timed out waiting for {what}"
        await asyncio.sleep(POLL_S)


@dataclass
class Watch:
    """bay-2 as the site's API shows it, polled while something happens to bay-1."""

    pid: int
    cycles: int
    started_s: float
    polls: int = 0
    worst_answer_s: float = 0.0

    async def poll(self, client: httpx.AsyncClient, name: str) -> dict[str, Any]:
        sent = time.monotonic()
        state = await _state(client, name)
        self.worst_answer_s = max(self.worst_answer_s, time.monotonic() - sent)
        self.polls += 1
        assert state["process"]["pid"] == self.pid and state["process"]["restarts"] == 0
        assert state["link"]["state"] == "connected", state["link"]
        assert state["supervisor"]["fault"] == 0, state["supervisor"]["fault_text"]
        return state

    def cycles_expected(self, cycle_s: float) -> int:
        """Half the cycles the elapsed time holds: a loaded host delays, it does not halt."""
        return int(0.5 * (time.monotonic() - self.started_s) / cycle_s)


async def _watch_while(
    client: httpx.AsyncClient, watch: Watch, name: str, done: Any, timeout_s: float
) -> dict[str, Any]:
    deadline = time.monotonic() + timeout_s
    while True:
        state = await watch.poll(client, name)
        if await done():
            return state
        assert time.monotonic() < deadline, f"{name} watched for {timeout_s} s: not done"
        await asyncio.sleep(POLL_S)


async def test_one_crane_s_dead_cycle_and_dead_plc_leave_the_other_crane_undisturbed(
    site: Site,
) -> None:
    async with httpx.AsyncClient(base_url=site.url, timeout=5.0) as client:

        async def both_ready() -> bool:
            cranes = await _cranes(client)
            return all(c["cycle_alive"] and c["link"] == "connected" for c in cranes.values())

        await _until("both cranes' cycles and links", 60, both_ready)
        await _until("both DBIRTHs", 30, _births(site.host, {"bay-1", "bay-2"}))
        one, two = await _state(client, "bay-1"), await _state(client, "bay-2")
        watch = Watch(two["process"]["pid"], two["cycle"]["cycles"], time.monotonic())
        cycle_s = two["cycle"]["cycle_s"]

        # 1. bay-1's cycle process killed: the site restarts it; bay-2 runs on.
        killed = one["process"]["pid"]
        os.kill(killed, signal.SIGKILL)

        async def bay_1_restarted() -> bool:
            state = await _state(client, "bay-1")
            process = state["process"]
            return bool(process["running"] and process["pid"] != killed and process["restarts"])

        state = await _watch_while(client, watch, "bay-2", bay_1_restarted, 60)
        assert state["cycle"]["cycles"] - watch.cycles >= watch.cycles_expected(cycle_s)
        deaths = site.host.received("DDEATH")
        assert {m.device for m in deaths} == {"bay-1"}, [m.topic for m in deaths]
        assert not site.host.received("NDEATH")
        await _until("bay-1 born again", 30, _births(site.host, {"bay-1"}, at_least=2))

        # 2. bay-1's PLC switched off: its link is lost; bay-2's is not.
        site.plcs["bay-1"].stop()

        async def bay_1_link_lost() -> bool:
            return (await _state(client, "bay-1"))["link"]["state"] != "connected"

        state = await _watch_while(client, watch, "bay-2", bay_1_link_lost, 30)
        assert state["cycle"]["cycles"] - watch.cycles >= watch.cycles_expected(cycle_s)
        cranes = await _cranes(client)
        assert not cranes["bay-1"]["ready"] and "PLC link" in " ".join(cranes["bay-1"]["reasons"])
        assert {m.device for m in site.host.received("DDEATH")} <= {"bay-1"}

        # 3. bay-2 restarted alone over REST: bay-1's cycle keeps its process.
        bay_1_pid = (await _state(client, "bay-1"))["process"]["pid"]
        restarted = await client.post("/api/v1/cranes/bay-2/restart", headers=AUTH, timeout=60)
        assert restarted.status_code == 200, restarted.text
        assert restarted.json()["pid"] not in (None, watch.pid)
        after = await _state(client, "bay-1")
        assert after["process"]["pid"] == bay_1_pid
        assert (await _state(client, "bay-2"))["process"]["restarts"] == 0  # not a death

    print(
        f"\nbay-2 polled {watch.polls} times while bay-1 died and lost its PLC: its pid, link "
        f"and fault unchanged, slowest answer {watch.worst_answer_s * 1e3:.0f} ms"
    )


async def test_when_the_site_process_dies_every_moving_crane_makes_its_shaped_stop(
    site: Site,
) -> None:
    """kill -9 of the site process while both cranes cruise: each cycle reads end of file
    on its command pipe and stops its crane with the anti-sway profile (STOPPING, not a
    bare 0 Hz), then latches API_LOST; the swing left on each load stays small."""
    async with httpx.AsyncClient(base_url=site.url, timeout=5.0) as client:

        async def both_ready() -> bool:
            return all(crane["ready"] for crane in (await _cranes(client)).values())

        await _until("both cranes ready", 60, both_ready)
    for plc in site.plcs.values():
        plc.operate("press_forward")
    for name, plc in site.plcs.items():
        wait_until(lambda plc=plc: plc.state()["inputs"]["trolley_speed_mps"] > 0.1, 20, name)
    await asyncio.sleep(1.0)
    killed_at = {name: float(plc.state()["time_s"]) for name, plc in site.plcs.items()}
    site.process.kill()
    await site.process.wait()
    for name, plc in site.plcs.items():
        wait_until(lambda plc=plc: plc.state()["inputs"]["trolley_speed_mps"] == 0.0, 15, name)
    for name, plc in site.plcs.items():
        wait_until(lambda plc=plc: plc.state()["outputs"]["fault_code"] != 0, 10, name)
        outputs = plc.state()["outputs"]
        assert outputs["fault_code"] == FaultCode.API_LOST and not outputs["run"], outputs
    await asyncio.sleep(WATCH_S)
    for name, plc in site.plcs.items():
        until = float(plc.state()["time_s"])
        wait_until(lambda plc=plc, u=until: recorded_until(plc.record) >= u, 10, "recorded")
        recording = load_recording(plc.record)
        t = recording["t_s"]
        stop = t >= killed_at[name]
        assert GatewayState.STOPPING in set(recording["gateway_state"][stop].astype(int)), name
        moving = recording["trolley_speed_mps"] > 0.0
        at_rest = float(t[stop & moving][-1])
        left = float(plane_swing_deg(recording, "trolley")[t >= at_rest].max())
        print(
            f"\n{name}: at rest {at_rest - killed_at[name]:.1f} s after the kill, "
            f"swing left {left:.4f} deg"
        )
        assert left <= SWING_LEFT_DEG, (name, left)


def _births(host: Subscriber, devices: set[str], at_least: int = 1) -> Any:
    async def born() -> bool:
        births = [m.device for m in host.received("DBIRTH")]
        return all(births.count(device) >= at_least for device in devices)

    return born
