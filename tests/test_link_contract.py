"""The PLC link's contract (``gateway.plc.link``, ``link_health``), the same for every transport.

One set of assertions, run against each transport's real soft-PLC server on 127.0.0.1:
Modbus TCP, OPC UA with policy None and OPC UA Basic256Sha256/SignAndEncrypt (certificate
pinned, user and password). The cycle sees only ``PlcLink``, so whatever holds for one
transport must hold for all: values through the map's scaling, requests bounded by
``request_timeout_s``, a wrong answer a ``PlcAnswerError`` that keeps the connection, the
link lost after ``link_loss_s`` without a good request and at once on a closed connection,
one reconnect backoff rule, the counters, nothing replayed after a drop, and the encoder's
full scale. A ``TcpRelay`` between link and server hangs or cuts connections the same way
for every protocol. What only one transport has (word order, node ids, namespace
renumbering, certificates) stays in its own file.

One server per transport serves the whole module (an OPC UA address space takes about a
second to build); every test gets a fresh link. Timings are the loopback ones of
test_opcua_link (a server in the same process and loop as its client), and address spaces
are moved out of the garbage collector's reach there for the same reason.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import os
import time
from collections.abc import AsyncIterator, Callable, Coroutine
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest
import pytest_asyncio

from gateway.codes import GatewayState
from gateway.control.from_profile import rope_full_scale
from gateway.plc.link import LinkError, LinkState, PlcAnswerError, PlcLink
from gateway.plc.maps import ModbusMap, OpcUaMap, OpcUaSecurity
from gateway.plc.modbus_link import ModbusLink
from gateway.plc.opcua_link import OpcUaLink
from gateway.plc.signals import PlcInputs, PlcOutputs
from gateway.profiles import Profile, load_profile
from sim_plant.modbus_server import serve_modbus
from sim_plant.opcua_security import ServerSecurity, generate_certificates
from sim_plant.process_image import ProcessImage
from tests.image_support import as_map, inputs, outputs, sensors
from tests.sim_support import (
    LAB_RIG_MODBUS,
    LAB_RIG_OPCUA,
    LOOPBACK_CONTROL,
    endpoint_port,
    loop_lag,
    opcua_server,
    port_nobody_serves,
    until,
)
from tests.tcp_relay import TcpRelay

pytestmark = [pytest.mark.protocol, pytest.mark.asyncio(loop_scope="module")]

# Up to 400 ms between reconnects: the backoff test sees it double three times.
CONTROL = LOOPBACK_CONTROL.model_copy(update={"reconnect_max_s": 0.4})
USER, PASSWORD, PASSWORD_ENV = "gateway", "correct horse battery", "CRANE_TEST_CONTRACT_PASSWORD"
LinkMap = ModbusMap | OpcUaMap


@dataclass
class Plc:
    """One transport's soft-PLC server, reached through a relay, and how to link to it."""

    profile: Profile
    image: ProcessImage
    relay: TcpRelay
    link_map: LinkMap  # the gateway's map, pointed at the relay
    publish: Callable[[], Coroutine[Any, Any, None]]  # make image.inputs readable

    def link(self, link_map: LinkMap | None = None) -> PlcLink:
        link_map = link_map or self.link_map
        if isinstance(link_map, ModbusMap):
            return ModbusLink(link_map, CONTROL)
        return OpcUaLink(link_map, CONTROL, connect_timeout_s=1.0)

    def with_input_scale(self, signal: str, scale: float) -> LinkMap:
        """The gateway's map with one input's scale changed (the server keeps its own)."""
        if isinstance(self.link_map, ModbusMap):
            data = self.link_map.model_dump()
            for entry in data["inputs"]["entries"]:
                if entry["signal"] == signal:
                    entry["scale"] = scale
            return ModbusMap.model_validate(data)
        inputs = tuple(
            entry.model_copy(update={"scale": scale}) if entry.signal == signal else entry
            for entry in self.link_map.inputs
        )
        return self.link_map.model_copy(update={"inputs": inputs})

    def pointed_at(self, port: int) -> LinkMap:
        if isinstance(self.link_map, ModbusMap):
            return self.link_map.model_copy(update={"port": port})
        return self.link_map.model_copy(update={"endpoint": f"opc.tcp://127.0.0.1:{port}/crane"})


async def _nothing() -> None:
    return None


@contextlib.asynccontextmanager
async def modbus_plc() -> AsyncIterator[Plc]:
    profile = load_profile(LAB_RIG_MODBUS)
    assert profile.plc is not None and profile.plc.modbus is not None
    image = ProcessImage()
    async with await serve_modbus(image, profile.plc.modbus, port=0) as server:
        relay = TcpRelay(server.port)
        port = await relay.start()
        try:
            yield Plc(
                profile,
                image,
                relay,
                profile.plc.modbus.model_copy(update={"port": port}),
                _nothing,
            )
        finally:
            await relay.close()


@contextlib.asynccontextmanager
async def opcua_plc(pki: Path | None) -> AsyncIterator[Plc]:
    profile = load_profile(LAB_RIG_OPCUA)
    assert profile.plc is not None and profile.plc.opcua is not None
    security: ServerSecurity | None = None
    gateway_security = profile.plc.opcua.security
    if pki is not None:
        certs = await asyncio.to_thread(generate_certificates, pki)
        security = ServerSecurity(
            certificate=certs.server_certificate,
            private_key=certs.server_private_key,
            users={USER: PASSWORD},
            trusted_client_certificates=(certs.client_certificate,),
        )
        gateway_security = OpcUaSecurity(
            policy="Basic256Sha256",
            mode="SignAndEncrypt",
            certificate=str(certs.client_certificate),
            private_key=str(certs.client_private_key),
            server_certificate=str(certs.server_certificate),
            username=USER,
            password_env=PASSWORD_ENV,
        )
    image = ProcessImage()
    async with opcua_server(image, profile.plc.opcua, security) as served:
        relay = TcpRelay(endpoint_port(served.map.endpoint))
        port = await relay.start()
        link_map = served.map.model_copy(
            update={"endpoint": f"opc.tcp://127.0.0.1:{port}/crane", "security": gateway_security}
        )
        try:
            yield Plc(profile, image, relay, link_map, served.server.publish)
        finally:
            await relay.close()


@pytest_asyncio.fixture(
    scope="module",
    loop_scope="module",
    params=["modbus", "opcua-none", "opcua-basic256sha256"],
)
async def plc(
    request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory
) -> AsyncIterator[Plc]:
    previous = os.environ.get(PASSWORD_ENV)
    os.environ[PASSWORD_ENV] = PASSWORD
    try:
        if request.param == "modbus":
            context = modbus_plc()
        elif request.param == "opcua-none":
            context = opcua_plc(None)
        else:
            context = opcua_plc(tmp_path_factory.mktemp("pki"))
        async with context as plc:
            yield plc
    finally:
        if previous is None:
            os.environ.pop(PASSWORD_ENV, None)
        else:
            os.environ[PASSWORD_ENV] = previous


@contextlib.asynccontextmanager
async def linked(plc: Plc, link_map: LinkMap | None = None) -> AsyncIterator[PlcLink]:
    link = plc.link(link_map)
    await link.start()
    try:
        await until(lambda: link.connected, within=3.0)
        yield link
    finally:
        await link.close()


def raises_without_waiting(call: Coroutine[Any, Any, object]) -> LinkError:
    """The LinkError ``call`` raises before it first waits for anything (stepped by hand:
    had it awaited a connection or a timer, ``send`` would have returned)."""
    with pytest.raises(LinkError) as raised:
        call.send(None)
    return raised.value


# --- values -------------------------------------------------------------------------------


# Values at both maps' resolution (Modbus: 0.001 m, 0.01 Hz; OPC UA: Double and UInt16).
def _flags(image: PlcInputs | PlcOutputs) -> list[str]:
    """The map names of ``image``'s signals that are flags and False by default."""
    return [name for name, value in vars(as_map(image)).items() if value is False]


INPUTS = [
    inputs(
        rope_length_m=1.234,
        trolley_speed_mps=-0.176,
        trolley_position_m=-12.345,
        plc_heartbeat=65535,
        drive_frequency_hz=-29.33,
        payload_id=15,
    ),
    *[inputs(**{name: True}) for name in _flags(inputs())],
]
OUTPUTS = [
    outputs(
        frequency_setpoint_hz=29.33,
        heartbeat=65535,
        state=GatewayState.CRUISING,
        planned_speed_mps=-0.176,
        fault_code=7,
    ),
    *[outputs(**{name: True}) for name in _flags(outputs())],
]


def mapped(plc: Plc, model: PlcInputs | PlcOutputs) -> dict[str, object]:
    """The signals of ``model`` that the transport's map carries (the rest keep defaults),
    by their map names."""
    names = {e.signal for e in _entries(plc.link_map, type(model) is PlcInputs)}
    return {k: v for k, v in vars(as_map(model)).items() if k in names}


def _entries(link_map: LinkMap, inputs: bool) -> list[Any]:
    if isinstance(link_map, ModbusMap):
        return list((link_map.inputs if inputs else link_map.outputs).entries)
    return list(link_map.inputs if inputs else link_map.outputs)


async def test_inputs_outputs_and_sensors_round_trip_through_the_map_one_request_each(
    plc: Plc,
) -> None:
    async with linked(plc) as link:
        for image in INPUTS:
            plc.image.inputs = image
            await plc.publish()
            assert mapped(plc, await link.read_inputs()) == pytest.approx(mapped(plc, image))
        for image in OUTPUTS:
            await link.write_outputs(image)
            assert mapped(plc, plc.image.outputs) == pytest.approx(mapped(plc, image))
        plc.image.sensors = sensors(
            theta1_rad=-0.0125, theta2_rad=0.0031, hook_x_m=2.25, sim_time_s=3600.125
        )
        await plc.publish()
        read = await link.read_sensors()
        assert read is not None
        expected = vars(as_map(plc.image.sensors))
        assert vars(as_map(read)) == pytest.approx(expected, rel=1e-7)
        assert link.counters.requests == len(INPUTS) + len(OUTPUTS) + 1
        assert (link.counters.errors, link.counters.timeouts) == (0, 0)


async def test_the_encoder_full_scale_is_known_and_reads_back(plc: Plc) -> None:
    """A rope encoder stuck at its maximum reads ``rope_full_scale``: 65.535 m for the lab
    rig's uint16 register in mm, none (inf) for OPC UA's Double node."""
    full_scale = rope_full_scale(plc.profile)
    rope = next(e for e in _entries(plc.link_map, True) if e.signal == "rope_length_m")
    assert (full_scale == 65.535) is (rope.type == "uint16" and rope.scale == 0.001)
    assert math.isinf(full_scale) is (rope.type == "Double")
    top = full_scale if math.isfinite(full_scale) else 1e6
    async with linked(plc) as link:
        plc.image.inputs = inputs(rope_length_m=top)
        await plc.publish()
        assert (await link.read_inputs()).rope_length_m == pytest.approx(top)


async def test_an_output_that_does_not_fit_is_a_value_error_and_sends_nothing(plc: Plc) -> None:
    async with linked(plc) as link:
        writes = plc.image.output_writes
        with pytest.raises(ValueError, match="heartbeat"):
            await link.write_outputs(outputs(heartbeat=65536))  # uint16 / UInt16
        assert plc.image.output_writes == writes
        assert (link.counters.requests, link.connected) == (0, True)


# --- failures -------------------------------------------------------------------------------


async def test_an_answer_that_does_not_validate_is_a_plc_answer_error_and_keeps_the_link(
    plc: Plc, caplog: pytest.LogCaptureFixture
) -> None:
    """The server's heartbeat 3 arrives as 1.5 through a map that scales it by 0.5."""
    async with linked(plc, plc.with_input_scale("plc_heartbeat", 0.5)) as link:
        plc.image.inputs = inputs(plc_heartbeat=3)
        await plc.publish()
        with pytest.raises(PlcAnswerError, match="read inputs: decoded values do not validate"):
            await link.read_inputs()
        assert link.connected and not link.lost  # the PLC answered: the connection works
        assert (link.counters.errors, link.counters.timeouts) == (1, 0)
        await link.write_outputs(outputs(heartbeat=9))
        assert plc.image.outputs.heartbeat == 9
    assert not [r for r in caplog.records if r.exc_info], "a traceback was logged"


async def test_a_plc_that_stops_answering_bounds_each_request_and_is_lost_after_link_loss_s(
    plc: Plc,
) -> None:
    async with linked(plc) as link:
        await link.read_inputs()
        plc.relay.freeze()
        frozen = time.monotonic()
        elapsed: list[float] = []
        while not link.lost:
            started = time.monotonic()
            with pytest.raises(LinkError, match="no answer within 100 ms"):
                await link.read_inputs()
            elapsed.append(time.monotonic() - started)
            # generous above for a loaded host; never the transport's own seconds
            assert (
                CONTROL.request_timeout_s - 0.002 <= elapsed[-1] < CONTROL.request_timeout_s + 0.1
            )
            assert link.connected  # a late answer, or a few, is not a lost PLC
        # lost by time since the last good request, not after so many timeouts
        assert time.monotonic() - frozen > CONTROL.link_loss_s
        assert sum(elapsed) <= CONTROL.link_loss_s + max(elapsed)
        n = len(elapsed)
        assert (link.counters.requests, link.counters.errors, link.counters.timeouts) == (
            n + 1,
            n,
            n,
        )
        # The write after that finds nothing answered for link_loss_s: the connection goes.
        with pytest.raises(LinkError, match="no answer"):
            await link.write_outputs(outputs())
        assert not link.connected and "nothing answered for" in link.counters.last_error
        raises_without_waiting(link.read_inputs())
        assert link.counters.requests == n + 2  # not on the wire
        await until(lambda: link.connected, within=CONTROL.reconnect_max_s + 2.0)
        assert link.counters.reconnects == 1
        await link.read_inputs()
        assert not link.lost


async def test_a_closed_connection_is_lost_at_once_and_nothing_is_replayed(plc: Plc) -> None:
    async with linked(plc) as link:
        await link.write_outputs(outputs(run=True, heartbeat=1))
        writes = plc.image.output_writes
        async with loop_lag() as lag:
            cut = time.monotonic()
            plc.relay.cut()
            await until(lambda: link.lost, within=CONTROL.link_loss_s)  # without a request
            lost_s = time.monotonic() - cut
        # at once, not by the link_loss_s timer: late only by what the loop went unrun
        assert lost_s < CONTROL.link_loss_s / 2 + lag.worst_s, (lost_s, lag.worst_s)
        assert link.state is not LinkState.CONNECTED
        raises_without_waiting(link.write_outputs(outputs(run=True, heartbeat=2)))
        assert link.counters.reconnects == 0

        await until(lambda: link.connected, within=CONTROL.reconnect_max_s + 2.0)
        assert link.counters.reconnects == 1
        await asyncio.sleep(0.1)
        assert (plc.image.output_writes, plc.image.outputs.heartbeat) == (writes, 1)
        await link.write_outputs(outputs(run=True, heartbeat=3))
        assert (plc.image.output_writes, plc.image.outputs.heartbeat) == (writes + 1, 3)


async def test_no_plc_fails_every_request_at_once_and_is_retried_with_backoff(plc: Plc) -> None:
    with port_nobody_serves() as port:
        link = plc.link(plc.pointed_at(port))
        try:
            raises_without_waiting(link.read_inputs())  # not even started
            assert link.state is LinkState.CONNECTING  # before the first attempt: nothing lost
            await link.start()
            await asyncio.sleep(1.0)
            assert not link.connected and link.lost
            raises_without_waiting(link.read_inputs())
            raises_without_waiting(link.write_outputs(outputs()))
            assert link.counters.requests == 0
            # waits of 50, 100, 200, 400 ms: about 5 attempts in a second, never hundreds
            assert 3 <= link.connect_attempts <= 7
            assert link.counters.last_error == f"connect: connection refused by {link.peer}"
        finally:
            await link.close()


async def test_the_backoff_doubles_and_restarts_only_after_a_successful_request(
    plc: Plc,
) -> None:
    """Cut a connection that carried a request, then three that carried none, then one that
    did: the waits before the next connection are at least 50, 100, 200, 400 ms (doubling
    up to reconnect_max_s), and then below 400 ms again. Seen where the connections arrive,
    so a reconnect by the transport itself would show too. Lower bounds are exact; what is
    above them is the loop's latency, which a loaded host stretches."""

    async def cut_and_wait() -> float:
        before = len(plc.relay.accepted)
        cut = time.monotonic()
        plc.relay.cut()
        await until(lambda: len(plc.relay.accepted) > before, within=3.0)
        wait = plc.relay.accepted[before] - cut
        await until(lambda: link.connected, within=3.0)
        return wait

    async with linked(plc) as link:
        await link.read_inputs()
        waits = [await cut_and_wait() for _ in range(4)]
        for wait, minimum in zip(waits, [0.05, 0.1, 0.2, 0.4], strict=True):
            assert wait >= minimum * 0.9, waits
        await link.read_inputs()
        restarted = await cut_and_wait()
        assert CONTROL.reconnect_min_s * 0.9 <= restarted < CONTROL.reconnect_max_s * 0.9, waits
        assert link.counters.reconnects == 5


async def test_a_closed_link_stays_closed(plc: Plc) -> None:
    async with linked(plc) as link:
        await link.close()
        assert link.state is LinkState.CLOSED and link.lost
        assert "closed" in str(raises_without_waiting(link.read_inputs()))
        accepted = len(plc.relay.accepted)
        await link.start()  # a closed link stays closed
        await asyncio.sleep(CONTROL.reconnect_min_s * 2)
        assert link.state is LinkState.CLOSED and len(plc.relay.accepted) == accepted
