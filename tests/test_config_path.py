"""One way through for a profile: a PUT and a start, counted in both processes.

A real gateway with its real cycle process, whose PLC link points at a loopback port
nobody listens on (the cycle runs with its link down, enough to take a change at rest).
The cycle process is the product's ``cycle_process.main`` started from
``tests.call_counting``, which counts in that process too (see there); the file's writes
are counted with the interpreter's audit hooks.
"""

from __future__ import annotations

import asyncio
import os
import signal
import socket
import threading
import time
from collections import Counter
from collections.abc import AsyncIterator, Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest

from gateway import cli
from gateway.control import cycle_process
from gateway.control.cycle_host import CycleHost
from gateway.control.payload_plans import plan_profile
from gateway.control.realtime import RealtimeConfig
from gateway.control.telemetry import TelemetryBuffer
from gateway.exit_codes import SIGTERM_STATUS
from gateway.profiles import load_profile
from gateway.service import GatewayService
from tests.api_support import AUTH, TOKEN, profile_copy, running_app
from tests.call_counting import (
    CHANGED,
    COUNTS_ENV,
    PLAN,
    SHAPER,
    TAKEN,
    VALIDATE,
    calls_in_every_thread,
    counted_cycle_main,
    counts_env,
    only_counts,
    read_cycle_counts,
    writes_of,
)
from tests.sim_support import port_nobody_serves

pytestmark = [pytest.mark.slow]  # real cycle processes, each start several seconds here

PAYLOADS = 2  # the lab rig's: every planning builds one shaper for each
ONE_OF_EACH = {VALIDATE: 1, PLAN: 1, SHAPER: PAYLOADS}
NONE = {VALIDATE: 0, PLAN: 0, SHAPER: 0}


@pytest.fixture
def cycle_counts(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """Where the cycle processes started meanwhile write their counts."""
    counts = tmp_path / "cycle-counts.json"
    monkeypatch.setenv(COUNTS_ENV, counts_env(counts))
    monkeypatch.setattr(cycle_process, "main", counted_cycle_main)
    return counts


@pytest.fixture
def counted() -> Iterator[Counter[str]]:
    """Counts in this process for the whole test, so in every thread its gateway starts."""
    with calls_in_every_thread() as counted:
        yield counted


@pytest.fixture
def no_plc() -> Iterator[int]:
    """A port where no PLC answers (held, so that nothing starts serving it meanwhile)."""
    with port_nobody_serves() as port:
        yield port


@pytest.fixture
async def gateway(
    tmp_path: Path, cycle_counts: Path, counted: Counter[str], no_plc: int
) -> AsyncIterator[httpx.AsyncClient]:
    service = GatewayService(profile_copy(tmp_path, no_plc))
    await asyncio.to_thread(service.start)
    try:
        async with running_app(service, TOKEN, tmp_path) as (_app, client):
            yield client
    finally:
        await asyncio.to_thread(service.stop)


async def put(
    client: httpx.AsyncClient,
    section: str,
    body: dict[str, Any],
    counted: Counter[str],
    cycle_counts: Path,
) -> tuple[httpx.Response, Counter[str], Counter[str]]:
    """The answer to one PUT and what it cost in this process and in the cycle process."""
    here, there = counted.copy(), read_cycle_counts(cycle_counts)
    response = await client.put(f"/api/v1/config/{section}", json=body, headers=AUTH)
    in_gateway, in_cycle = counted - here, read_cycle_counts(cycle_counts) - there
    assert (in_gateway[CHANGED], in_cycle[TAKEN]) == (1, 1)  # both threads were watched
    return response, in_gateway, in_cycle


async def test_one_put_validates_and_plans_once_across_both_processes(
    tmp_path: Path, cycle_counts: Path, counted: Counter[str], gateway: httpx.AsyncClient
) -> None:
    profile = tmp_path / "lab-rig-modbus.toml"
    with writes_of(profile) as writes:
        response, in_gateway, in_cycle = await put(
            gateway, "shaping", {"method": "zv-zv"}, counted, cycle_counts
        )
    assert response.status_code == 200, response.text
    assert (only_counts(in_gateway), only_counts(in_cycle)) == (ONE_OF_EACH, NONE)
    assert writes.events == ["renamed onto"]
    # The cycle said yes before the PUT answered; /state shows its records, which arrive
    # one feed tick later (a loaded CI host saw the one before): within the deadline.
    await _until_method(gateway, "zv-zv")


async def test_a_restart_only_change_validates_the_saved_and_the_running_profile_once_each(
    tmp_path: Path, cycle_counts: Path, counted: Counter[str], gateway: httpx.AsyncClient
) -> None:
    """A new cycle time is saved, and runs after a restart: until then the cycle runs the
    saved profile with the cycle time it started with, a profile of its own that is
    validated too. Both have the same crane, payloads and shaping: one planning."""
    profile = tmp_path / "lab-rig-modbus.toml"
    control = (await gateway.get("/api/v1/config")).json()["control"]
    with writes_of(profile) as writes:
        response, in_gateway, in_cycle = await put(
            gateway, "control", {**control, "cycle_s": 0.025}, counted, cycle_counts
        )
    assert response.status_code == 200, response.text
    assert response.json()["applies"] == {"control.cycle_s": "after restart"}
    assert (only_counts(in_gateway), only_counts(in_cycle)) == (
        {**ONE_OF_EACH, VALIDATE: 2},
        NONE,
    )
    assert writes.events == ["renamed onto"]


async def test_a_change_the_cycle_cannot_take_is_never_written(tmp_path: Path, no_plc: int) -> None:
    """No cycle process to ask (here: stopped; in the field: restarting): 503, and the file
    was never opened for writing nor replaced, not written and then restored."""
    profile = profile_copy(tmp_path, no_plc)
    service = GatewayService(profile)
    await asyncio.to_thread(service.start)
    await asyncio.to_thread(service.stop)
    before, inode = profile.read_bytes(), profile.stat().st_ino
    async with running_app(service, TOKEN, tmp_path) as (_app, client):
        with writes_of(profile) as writes:
            response = await client.put(
                "/api/v1/config/shaping", json={"method": "zv-zv"}, headers=AUTH
            )
    assert response.status_code == 503, response.text
    assert writes.events == []
    assert profile.read_bytes() == before and profile.stat().st_ino == inode
    assert service.profile.shaping.method == "erl"
    assert [name for name in os.listdir(tmp_path) if name.startswith(".")] == []  # no temporary


async def test_a_change_whose_rename_fails_after_the_cycle_took_it_is_taken_back(
    tmp_path: Path, cycle_counts: Path, gateway: httpx.AsyncClient
) -> None:
    """The OS refuses the one step after the cycle's yes (the rename, refused here by the
    test's audit hook): 500, the file as it was, and the cycle back on what the file says."""
    profile = tmp_path / "lab-rig-modbus.toml"
    before, taken = profile.read_bytes(), read_cycle_counts(cycle_counts)[TAKEN]
    with writes_of(profile) as writes:
        writes.fail_renames = True
        response = await gateway.put(
            "/api/v1/config/shaping", json={"method": "zv-zv"}, headers=AUTH
        )
    assert response.status_code == 500, response.text
    assert "not saved" in response.json()["detail"]
    assert writes.events == ["renamed onto"]  # attempted, refused
    assert profile.read_bytes() == before
    assert (await gateway.get("/api/v1/config")).json()["shaping"]["method"] == "erl"
    await _until_method(gateway, "erl")
    assert read_cycle_counts(cycle_counts)[TAKEN] - taken == 2  # zv-zv, then back to erl
    assert [name for name in os.listdir(tmp_path) if name.startswith(".")] == []


async def _until_method(client: httpx.AsyncClient, method: str) -> None:
    deadline = time.monotonic() + 5
    while (await client.get("/api/v1/state")).json()["supervisor"]["method"] != method:
        assert time.monotonic() < deadline, f"the cycle runs {method}"
        await asyncio.sleep(0.02)


def test_going_back_when_the_process_that_took_the_change_died_restarts_on_the_saved_one(
    tmp_path: Path, no_plc: int
) -> None:
    """The one way back from a taken, unsaved change that has no process to ask: the next
    process starts from the saved configuration, and is not killed for it."""
    profile = load_profile(profile_copy(tmp_path, no_plc))
    saved = plan_profile(profile)
    shaping = profile.shaping.model_copy(update={"method": "zv-zv"})
    unsaved = plan_profile(profile.model_copy(update={"shaping": shaping}))
    host = CycleHost(saved, TelemetryBuffer(), RealtimeConfig())
    host.start()
    try:
        assert host.reconfigure(unsaved).outcome == "accepted"
        taker = host.status().pid
        assert taker is not None
        os.kill(taker, signal.SIGKILL)
        host.restore(saved)
        deadline = time.monotonic() + 30
        while not (host.running and host.status().pid != taker):
            assert time.monotonic() < deadline, "a new cycle process"
            time.sleep(0.02)
        time.sleep(1.0)  # long enough to see it killed, were it
        newest = host.newest()
        assert newest is not None and newest.status.method == "erl"
        assert host.config is saved and host.status().restarts == 1 and host.running
    finally:
        host.stop()


def test_a_start_validates_and_plans_once_across_both_processes(
    tmp_path: Path, cycle_counts: Path, no_plc: int
) -> None:
    """`crane-gateway run` in this process until systemd's READY=1, then SIGTERM."""
    profile = profile_copy(tmp_path, no_plc)
    notify = tmp_path / "notify"
    ready = _ReadyThenTerminate(notify)
    os.environ["NOTIFY_SOCKET"] = str(notify)
    try:
        with calls_in_every_thread() as counted:
            code = cli.main(["run", "--profile", str(profile), "--api", "127.0.0.1:0"])
    finally:
        del os.environ["NOTIFY_SOCKET"]
        ready.close()
    assert ready.seen and code == SIGTERM_STATUS
    in_cycle = read_cycle_counts(cycle_counts)
    assert (only_counts(counted), only_counts(in_cycle)) == (ONE_OF_EACH, NONE)


class _ReadyThenTerminate:
    """The systemd end: on READY=1 this process is sent SIGTERM, as systemd stops a unit."""

    def __init__(self, path: Path) -> None:
        self._socket = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self._socket.bind(str(path))
        self._socket.settimeout(0.1)
        self.seen = False
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._receive, daemon=True)
        self._thread.start()

    def _receive(self) -> None:
        deadline = time.monotonic() + 120
        while not self._stop.is_set() and time.monotonic() < deadline:
            try:
                data = self._socket.recv(4096)
            except TimeoutError:
                continue
            if "READY=1" in data.decode().splitlines():
                self.seen = True
                os.kill(os.getpid(), signal.SIGTERM)
                return

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2)
        self._socket.close()
