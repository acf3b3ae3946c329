"""Shared helpers for the soft-PLC tests: the lab rig, a scripted stand-in for the gateway,
the control timing of the loopback link tests, the soft-PLC's OPC UA server on a loopback
port of its own, a port nobody serves, the waits of the tests that poll, and a probe of how
long the event loop itself went unrun (what a bound on a reaction time must allow)."""

from __future__ import annotations

import asyncio
import contextlib
import gc
import socket
import time
from collections.abc import AsyncIterator, Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any
from urllib.parse import urlsplit

from gateway.physics.params import CraneParams
from gateway.plc.maps import OpcUaMap
from gateway.plc.signal_names import outputs_from_signals
from gateway.profiles import ControlConfig, load_profile
from sim_plant.config import SimConfig
from sim_plant.opcua_security import ServerSecurity
from sim_plant.opcua_server import SoftPlcOpcUaServer, serve_opcua
from sim_plant.process_image import ProcessImage
from sim_plant.scenario import Scenario
from sim_plant.softplc import SoftPlc

REPO = Path(__file__).resolve().parents[1]
LAB_RIG_MODBUS = REPO / "plc_profiles" / "lab-rig-modbus.toml"
LAB_RIG_OPCUA = REPO / "plc_profiles" / "lab-rig-opcua.toml"
CYCLE_S = 0.020
# 0.176 m/s (the lab rig's v_max) in Hz at 50 Hz = 0.30 m/s.
CRUISE_HZ = 0.176 * 50.0 / 0.30
# A slow cycle for the loopback link tests (a loaded host must not fail them); the
# supervision times that must span cycles follow it. A test that needs other timing derives
# it from this one (``model_copy``) and says why.
LOOPBACK_CONTROL = ControlConfig(
    cycle_s=0.2,
    request_timeout_s=0.1,
    plc_heartbeat_timeout_s=0.5,
    link_loss_s=0.4,
    plc_watchdog_s=1.0,
    reconnect_min_s=0.05,
    reconnect_max_s=0.2,
)


# docs/DESIGN.md section 4.7's second lab-rig payload, until the shipped profiles carry recipes.
def lab_rig() -> CraneParams:
    return load_profile(LAB_RIG_MODBUS).crane


def two_payload_profile(directory: Path, payload_id: int = 0) -> Path:
    """The lab-rig Modbus profile (payload 1 is the short beam) with ``payload_id`` on the
    hook at the start ([simulator] payload_id)."""
    text = LAB_RIG_MODBUS.read_text(encoding="utf-8")
    start = "\npayload_id = 0 "
    assert start in text, "the lab-rig profile's [simulator] table has moved"
    path = directory / f"lab-rig-two-payloads-{payload_id}.toml"
    path.write_text(text.replace(start, f"\npayload_id = {payload_id} "))
    return path


@dataclass
class Sample:
    t: float
    speed: float
    output_hz: float
    drive_fault: bool
    drive_ready: bool
    estop_ok: bool


@dataclass
class ScriptedGateway:
    """Writes the output block every 20 ms like the gateway would, while the soft-PLC steps
    at 1 ms; the test sets the fields (run, setpoint, alive...) between calls of ``advance``.
    ``trace`` gets one sample per millisecond."""

    sim: SoftPlc
    run: bool = False
    reverse: bool = False
    setpoint_hz: float = 0.0
    fault_reset: bool = False
    hoist_inhibit: bool = False
    alive: bool = True
    heartbeat: int = 0
    trace: list[Sample] = field(default_factory=list)

    def _write(self) -> None:
        if self.alive:
            self.heartbeat = (self.heartbeat + 1) & 0xFFFF
        self.sim.image.accept_outputs(
            outputs_from_signals(
                {
                    "frequency_setpoint_hz": self.setpoint_hz,
                    "run": self.run,
                    "reverse": self.reverse,
                    "fault_reset": self.fault_reset,
                    "hoist_inhibit": self.hoist_inhibit,
                    "heartbeat": self.heartbeat,
                }
            )
        )

    def advance(self, seconds: float) -> None:
        cycle_steps = round(CYCLE_S / self.sim.config.step_s)
        for _ in range(self.sim.config.steps(seconds)):
            if self.sim.ticks % cycle_steps == 0:
                self._write()
            self.sim.step(self.sim.config.step_s)
            inputs = self.sim.image.inputs
            trolley = inputs.axes["trolley"]
            self.trace.append(
                Sample(
                    t=self.sim.time_s,
                    speed=trolley.speed_mps,
                    output_hz=trolley.drive_frequency_hz,
                    drive_fault=trolley.drive_fault,
                    drive_ready=trolley.drive_ready,
                    estop_ok=inputs.estop_ok,
                )
            )

    def pulse_reset(self) -> None:
        """Hold fault reset for one cycle, as a gateway acknowledging a fault does."""
        self.fault_reset = True
        self.advance(CYCLE_S)
        self.fault_reset = False

    def at(self, t: float) -> Sample:
        """The first sample at or after ``t``."""
        return next(s for s in self.trace if s.t >= t - 1e-9)

    def between(self, start: float, end: float) -> list[Sample]:
        return [s for s in self.trace if start - 1e-9 <= s.t <= end + 1e-9]


def moving_sim(
    config: SimConfig | None = None, scenario: Scenario | None = None
) -> tuple[SoftPlc, ScriptedGateway]:
    """A lab-rig soft-PLC whose scripted gateway has the trolley cruising at 0.176 m/s."""
    sim = SoftPlc(lab_rig(), config, scenario=scenario)
    gateway = ScriptedGateway(sim)
    gateway.advance(0.1)
    gateway.run, gateway.setpoint_hz = True, CRUISE_HZ
    gateway.advance(1.5)
    return sim, gateway


@dataclass(frozen=True)
class ServedOpcUa:
    """A running soft-PLC OPC UA server and its map, pointed at the port it bound."""

    server: SoftPlcOpcUaServer
    map: OpcUaMap


@contextlib.asynccontextmanager
async def opcua_server(
    image: ProcessImage,
    opcua_map: OpcUaMap,
    security: ServerSecurity | None = None,
    port: int = 0,
    **options: Any,
) -> AsyncIterator[ServedOpcUa]:
    """The soft-PLC's OPC UA server for ``opcua_map`` on 127.0.0.1: on the free port it
    binds (``port`` 0), or on ``port`` again (a restart). Its address space is moved out of
    the garbage collector's reach while it serves, as crane-sim does: a full collection
    over asyncua's objects takes 50-100 ms, which stalls the loop (and any cycle beside it).
    ``options``: more of ``serve_opcua``'s (``extra_namespaces``)."""
    endpoint = urlsplit(opcua_map.endpoint)._replace(netloc=f"127.0.0.1:{port}").geturl()
    server = await serve_opcua(image, opcua_map, endpoint, security, **options)
    gc.freeze()
    try:
        yield ServedOpcUa(server, opcua_map.model_copy(update={"endpoint": server.endpoint}))
    finally:
        await server.stop()
        gc.unfreeze()


def endpoint_port(endpoint: str) -> int:
    """The port of an ``opc.tcp://host:port/...`` endpoint."""
    port = urlsplit(endpoint).port
    assert port is not None, endpoint
    return port


@contextlib.contextmanager
def port_nobody_serves() -> Iterator[int]:
    """A loopback port held, bound but not listening, for as long as the block runs: a
    connection to it is refused, and no other process can start serving it meanwhile (as
    it could a port found free and let go)."""
    with socket.socket() as held:
        held.bind(("127.0.0.1", 0))
        yield held.getsockname()[1]


def wait_until(
    condition: Callable[[], bool], timeout_s: float, what: str, poll_s: float = 0.005
) -> float:
    """Poll ``condition`` until it holds (a PLC link, a server or a process offers no event
    to wait on, by design); returns the time it took, AssertionError naming ``what`` once
    ``timeout_s`` has passed."""
    start = time.monotonic()
    while not condition():
        if time.monotonic() - start > timeout_s:
            raise AssertionError(f"not within {timeout_s} s: {what}")
        time.sleep(poll_s)
    return time.monotonic() - start


async def until(
    condition: Callable[[], bool], within: float = 3.0, what: str = "the condition"
) -> float:
    """``wait_until`` for a test on the event loop: it sleeps on the loop, so the servers
    and links beside it keep running."""
    start = time.monotonic()
    while not condition():
        if time.monotonic() - start > within:
            raise AssertionError(f"not within {within} s: {what}")
        await asyncio.sleep(0.005)
    return time.monotonic() - start


@dataclass
class LoopLag:
    """The longest a short sleep on the loop overslept while the probe ran: how long the
    loop (or the whole process) went unscheduled, which a reaction seen on that loop may
    rightly take longer by."""

    worst_s: float = 0.0


@contextlib.asynccontextmanager
async def loop_lag(period_s: float = 0.005) -> AsyncIterator[LoopLag]:
    lag = LoopLag()

    async def probe() -> None:
        while True:
            asleep = time.monotonic()
            await asyncio.sleep(period_s)
            lag.worst_s = max(lag.worst_s, time.monotonic() - asleep - period_s)

    task = asyncio.create_task(probe())
    try:
        yield lag
    finally:
        task.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await task
