"""Shared helpers for the REST API tests: a real soft-PLC, a real gateway service, the app.

The soft-PLC is `crane-sim` in a process of its own, serving Modbus TCP on the free
loopback port it binds (and says which). Not a thread of the tests: the gateway's cycle
runs in its own process and never waits for this one, so a soft-PLC sharing the test
process's interpreter answered late whenever a test or the ASGI app held it (6-13 ms
stalls, now and then long enough for five timeouts in a row), and the cycle then rightly
reported the PLC link lost.
"""

from __future__ import annotations

import asyncio
import shutil
import tempfile
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import httpx
import tomlkit
from fastapi import FastAPI

from gateway.api.app import create_app
from gateway.api.server import ApiServer
from gateway.api.stop_door import StopDoor
from gateway.codes import GatewayState
from gateway.demo.runner import at_rest, clear_start_up_fault
from gateway.demo.simulator import SimulatorProcess
from gateway.jobs.solve_jobs import ErlJob, ErlJobRunner
from gateway.service import GatewayService
from tests.robust_support import without_robust_tables
from tests.sim_support import LAB_RIG_MODBUS, REPO, until

LAB_RIG_2AXIS = REPO / "plc_profiles" / "lab-rig-2axis-modbus.toml"

TOKEN = "test-token-0123456789abcdef"
AUTH = {"Authorization": f"Bearer {TOKEN}"}


class SoftPlcProcess:
    """The lab-rig soft-PLC serving Modbus TCP on 127.0.0.1; its files in a folder of its own.
    ``two_axis``: the two-axis lab rig, serving the bridge's registers too."""

    def __init__(self, two_axis: bool = False) -> None:
        self._folder = Path(tempfile.mkdtemp(prefix="soft-plc-"))
        self._sim = SimulatorProcess(
            LAB_RIG_2AXIS if two_axis else LAB_RIG_MODBUS,
            self._folder / "recording.csv",
            modbus_port=0,
            log=self._folder / "crane-sim.log",
        )

    def start(self) -> None:
        self._sim.start()

    @property
    def port(self) -> int:
        """The Modbus port crane-sim bound (once started)."""
        assert self._sim.modbus_port, "the soft-PLC has not started"
        return self._sim.modbus_port

    def operate(self, do: str) -> None:
        """An operator action, carried out between two soft-PLC ticks."""
        self._sim.operate(do)

    def state(self) -> dict[str, Any]:
        state: dict[str, Any] = self._sim.state()
        return state

    def halt(self) -> None:
        """The soft-PLC's process ended, as a PLC switched off; ``stop`` still cleans up."""
        self._sim.stop()

    def stop(self) -> None:
        self._sim.close()
        shutil.rmtree(self._folder, ignore_errors=True)


def profile_copy(folder: Path, port: int, robust_tables: bool = True) -> Path:
    """The lab-rig Modbus profile (comments and all) pointed at ``port``; without its solved
    robust tables where ``robust_tables`` is False."""
    target = folder / "lab-rig-modbus.toml"
    text = LAB_RIG_MODBUS.read_text(encoding="utf-8")
    document = tomlkit.parse(text if robust_tables else without_robust_tables(text))
    document["plc"]["modbus"]["port"] = port  # type: ignore[index]
    target.write_text(tomlkit.dumps(document), encoding="utf-8")
    return target


def two_axis_profile_copy(folder: Path, port: int, bridge_method: str = "zv-zv") -> Path:
    """The two-axis lab profile pointed at ``port``, the bridge on ``bridge_method``."""
    target = folder / "lab-rig-2axis-modbus.toml"
    document = tomlkit.parse(LAB_RIG_2AXIS.read_text(encoding="utf-8"))
    document["plc"]["modbus"]["port"] = port  # type: ignore[index]
    document["bridge"]["shaping"]["method"] = bridge_method  # type: ignore[index]
    target.write_text(tomlkit.dumps(document), encoding="utf-8")
    return target


def gateway_state(service: GatewayService) -> GatewayState:
    return service.snapshot().supervisor.state


def offline_service(folder: Path, robust_tables: bool = True) -> GatewayService:
    """A gateway service on a copy of the lab-rig profile that is never started: its profile
    and supervisor exist, its cycle and PLC link do not (enough for what needs no crane).
    ``robust_tables`` False leaves the profile's solved robust tables out (a changed robust
    set is then not refused as stale)."""
    profile = folder / "rig.toml"
    text = LAB_RIG_MODBUS.read_text(encoding="utf-8")
    profile.write_text(text if robust_tables else without_robust_tables(text), encoding="utf-8")
    return GatewayService(profile)


class UnsolvedJobs(ErlJobRunner):
    """ERL solve jobs that fail at once, instead of a worker process solving for minutes:
    for tests of the HTTP surface (fuzzing), where any valid request may start one."""

    async def _run(self, job: ErlJob) -> None:
        job.finish("failed", "not solved: this test runs no solver")


@asynccontextmanager
async def serving(app: FastAPI, door: bool = False) -> AsyncIterator[ApiServer]:
    """``app`` served by uvicorn (lifespan and all) on 127.0.0.1, port chosen by the OS;
    with ``door``, also its stop door as ``crane-gateway run`` serves it (on a port of its
    own, a thread and an event loop of its own), started once both listen."""
    server = ApiServer(app, "127.0.0.1", 0, door=StopDoor(app, "127.0.0.1", 0) if door else None)
    served = asyncio.create_task(server.serve())
    try:
        last = server.door or server  # the door starts once the main server has
        await until(lambda: last.server.started or served.done(), 5, "uvicorn to start")
        if served.done():
            served.result()  # raises what stopped it
        yield server
    finally:
        server.request_exit()
        await asyncio.wait_for(served, 10)


@asynccontextmanager
async def running_app(
    service: GatewayService, token: str | None, profiles_dir: Path, **options: Any
) -> AsyncIterator[tuple[FastAPI, httpx.AsyncClient]]:
    """The app with its lifespan run (ASGITransport does not) and a client on it;
    ``options`` go to ``create_app`` (users_file, audit_file)."""
    app = create_app(service, token, profiles_dir, **options)
    transport = httpx.ASGITransport(app=app)
    async with (
        app.router.lifespan_context(app),
        httpx.AsyncClient(transport=transport, base_url="http://gateway") as client,
    ):
        yield app, client


@dataclass
class Rig:
    plc: SoftPlcProcess
    service: GatewayService
    profile: Path
    app: FastAPI
    client: httpx.AsyncClient


@asynccontextmanager
async def started_service(profile: Path) -> AsyncIterator[GatewayService]:
    """A gateway service on ``profile``, started and idle; stopped afterwards.

    A gateway started again after the soft-PLC's watchdog saw the last one go (a start
    takes longer than its 200 ms) finds the watchdog's trip latched, as a real restarted
    gateway would; like an operator, this resets it once.
    """
    service = GatewayService(profile)
    await asyncio.to_thread(service.start)
    try:
        await until(lambda: at_rest(service), 10, "gateway connected and at rest")
        await asyncio.to_thread(clear_start_up_fault, service)
        await until(lambda: gateway_state(service) is GatewayState.IDLE, 10, "gateway idle")
        yield service
    finally:
        await asyncio.to_thread(service.stop)


@asynccontextmanager
async def rig(
    folder: Path, token: str | None = TOKEN, two_axis: bool = False, robust_tables: bool = True
) -> AsyncIterator[Rig]:
    """Soft-PLC + gateway service + app, all real, all stopped at the end; ``two_axis``: the
    gateway on the two-axis lab profile (``two_axis_profile_copy``); ``robust_tables``
    False: the lab rig's profile without its solved robust tables (``profile_copy``)."""
    plc = SoftPlcProcess(two_axis)
    await asyncio.to_thread(plc.start)
    try:
        if two_axis:
            profile = two_axis_profile_copy(folder, plc.port)
        else:
            profile = profile_copy(folder, plc.port, robust_tables)
        async with (
            started_service(profile) as service,
            running_app(service, token, folder) as (app, client),
        ):
            yield Rig(plc, service, profile, app, client)
    finally:
        await asyncio.to_thread(plc.stop)
