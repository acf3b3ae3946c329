"""The soft-PLC owns its outputs: one owner by connection (Modbus) or session (OPC UA) and a
moving heartbeat; a rogue writer never moves the trolley; a lost owner's outputs go safe.

Real servers on 127.0.0.1 (port 0), real clients (pymodbus and asyncua for the rogues, raw
frames for the Modbus owner so that its connection can be reset as a kill -9 resets it), and
the soft-PLC in stepping mode: the test steps the plant between requests, so the watchdog
time is simulated time, tick-exact, and no verdict depends on how loaded the host is. The
fault matrix gets a row per case and transport (``ROWS_KEY``).
"""

from __future__ import annotations

import time
from collections.abc import AsyncIterator
from dataclasses import dataclass
from pathlib import Path

import pytest
import pytest_asyncio
from asyncua import Client, ua
from pymodbus.client import AsyncModbusTcpClient

from gateway.plc.maps import ModbusMap, OpcUaMap
from gateway.plc.register_codec import decode_block, encode_block
from gateway.plc.signal_names import outputs_from_signals, signals_of_outputs
from gateway.profiles import load_profile
from sim_plant.modbus_server import serve_modbus
from sim_plant.opcua_security import CertificateSet, ServerSecurity, generate_certificates
from sim_plant.process_image import ProcessImage
from sim_plant.softplc import SoftPlc
from tests.fault_matrix_table import ROWS_KEY, Row
from tests.sim_support import LAB_RIG_MODBUS, LAB_RIG_OPCUA, ServedOpcUa, opcua_server, until
from tests.test_modbus_server import RawClient, exception_of, write_pdu
from tests.test_opcua_server import secure_client

pytestmark = [pytest.mark.protocol, pytest.mark.asyncio(loop_scope="module")]

BEAT_S = 0.020  # the owner's cycle
WATCHDOG_S = 0.200  # the soft-PLC's default watchdog
TICK_S = 0.001 + 1e-9  # the scan that finds the heartbeat stale makes the outputs safe
ROGUE = {"run": True, "frequency_setpoint_hz": 20.0, "fault_reset": True}
ROGUE_WRITES = 100


def modbus_map() -> ModbusMap:
    plc = load_profile(LAB_RIG_MODBUS).plc
    assert plc is not None and plc.modbus is not None
    return plc.modbus


def opcua_map() -> OpcUaMap:
    plc = load_profile(LAB_RIG_OPCUA).plc
    assert plc is not None and plc.opcua is not None
    return plc.opcua


def soft_plc(profile: Path) -> SoftPlc:
    return SoftPlc.from_profile(load_profile(profile))


def position(sim: SoftPlc) -> float:
    return sim.plant.position_m


@pytest.fixture
def rows(pytestconfig: pytest.Config) -> list[Row]:
    return pytestconfig.stash.setdefault(ROWS_KEY, [])


# --- Modbus -------------------------------------------------------------------------------


def words(lab_map: ModbusMap, **signals: object) -> list[int]:
    """The lab rig's outputs block with ``signals`` (the rest as at rest)."""
    outputs = outputs_from_signals({"run": False, **signals})
    return encode_block(lab_map.outputs, signals_of_outputs(outputs))


@dataclass
class ModbusOwner:
    """A gateway's connection as raw frames: it beats once per write."""

    client: RawClient
    map: ModbusMap
    heartbeat: int = 0

    async def beat(self, **signals: object) -> bytes:
        self.heartbeat += 1
        block = self.map.outputs
        return await self.client.ask(
            write_pdu(block.start, words(self.map, heartbeat=self.heartbeat, **signals))
        )


@dataclass
class ModbusRig:
    sim: SoftPlc
    map: ModbusMap
    port: int

    async def owner(self) -> ModbusOwner:
        return ModbusOwner(await RawClient.connect(self.port), self.map)

    async def rogue(self) -> AsyncModbusTcpClient:
        client = AsyncModbusTcpClient("127.0.0.1", port=self.port)
        assert await client.connect(), f"no connection to 127.0.0.1:{self.port}"
        return client

    async def outputs(self, reader: AsyncModbusTcpClient) -> dict[str, float | int | bool]:
        """The outputs block as a client reads it."""
        block = self.map.outputs
        answer = await reader.read_holding_registers(block.start, count=block.count)
        assert not answer.isError(), answer
        return decode_block(block, list(answer.registers))


@pytest_asyncio.fixture(loop_scope="module")
async def modbus() -> AsyncIterator[ModbusRig]:
    sim, lab_map = soft_plc(LAB_RIG_MODBUS), modbus_map()
    async with await serve_modbus(sim.image, lab_map, port=0) as server:
        print(f"soft-PLC Modbus server on 127.0.0.1:{server.port}")
        yield ModbusRig(sim, lab_map, server.port)


async def drive(owner: ModbusOwner, sim: SoftPlc, seconds: float, **signals: object) -> None:
    """The owner's cycle for ``seconds``: a beat, then the plant's BEAT_S."""
    for _ in range(round(seconds / BEAT_S)):
        answer = await owner.beat(**signals)
        assert not answer[0] & 0x80, f"the owner's write refused: {answer.hex(' ')}"
        sim.step(BEAT_S)


async def start_moving(owner: ModbusOwner, sim: SoftPlc) -> None:
    """Armed at rest (run low after permission), then run at 29.33 Hz for a second."""
    await drive(owner, sim, 0.1)
    await drive(owner, sim, 1.0, run=True, frequency_setpoint_hz=29.33)
    assert sim.plant.speed_mps > 0.1


async def test_a_rogue_modbus_writer_never_moves_the_trolley_while_the_owner_beats(
    modbus: ModbusRig, rows: list[Row]
) -> None:
    sim = modbus.sim
    owner, rogue = await modbus.owner(), await modbus.rogue()
    await drive(owner, sim, 0.1)
    start, block = position(sim), modbus.map.outputs
    answers = []
    for n in range(ROGUE_WRITES):  # every 5 ms, the owner beating every 20 ms meanwhile
        rogue_words = words(modbus.map, heartbeat=1000 + n, **(ROGUE | {"fault_reset": n % 2}))
        answers.append(await rogue.write_registers(block.start, rogue_words))
        answers.append(await rogue.write_register(block.start + 2, 2000 + n))  # the heartbeat
        sim.step(0.005)
        if n % 4 == 3:
            assert not (await owner.beat())[0] & 0x80
    codes = {answer.exception_code for answer in answers if answer.isError()}
    refused = sum(answer.isError() for answer in answers)
    moved = abs(position(sim) - start)
    print(f"rogue: {refused} of {len(answers)} writes refused ({codes}), trolley moved {moved} m")
    assert refused == len(answers) and codes == {6}  # server device busy
    assert moved == 0.0 and sim.plant.speed_mps == 0.0
    assert not sim.image.outputs.axes["trolley"].run and not sim.plc.watchdog_tripped
    assert sim.image.access.refused_writes == len(answers)
    assert (await modbus.outputs(rogue))["heartbeat"] == owner.heartbeat
    rows.append(
        Row("5: rogue writer while the gateway beats", "modbus", "refused (exception 6)",
            f"{refused}/{len(answers)} refused, moved {moved:.3f} m", None, None, True, True)
    )  # fmt: skip
    rogue.close()
    await owner.client.close()


async def test_a_silent_modbus_owner_loses_the_outputs_after_the_watchdog_time(
    modbus: ModbusRig, rows: list[Row]
) -> None:
    """The owner's connection stays open but it stops beating (a stopped process): the
    registers read safe 200 ms after its last beat, and a new owner takes over."""
    sim = modbus.sim
    owner, rogue = await modbus.owner(), await modbus.rogue()
    await start_moving(owner, sim)
    last_beat = sim.time_s - BEAT_S  # written, then the plant stepped
    safe_after: float | None = None
    while safe_after is None and sim.time_s - last_beat < 2 * WATCHDOG_S:
        sim.step(0.001)
        read = await modbus.outputs(rogue)
        if not read["run"] and read["frequency_setpoint_hz"] == 0.0:
            safe_after = sim.time_s - last_beat
        else:  # still owned: a rogue's beat is refused
            answer = await rogue.write_register(modbus.map.outputs.start + 2, 7)
            assert answer.isError() and answer.exception_code == 6
    print(f"registers safe {safe_after and safe_after * 1e3:.0f} ms after the owner's last beat")
    assert safe_after is not None and WATCHDOG_S < safe_after <= WATCHDOG_S + TICK_S
    assert sim.image.access.owner is None and sim.plc.watchdog_tripped

    newcomer = await modbus.owner()
    newcomer.heartbeat = owner.heartbeat + 100
    await drive(newcomer, sim, 0.1, fault_reset=True)  # the handshake and a reset edge
    assert not sim.plc.watchdog_tripped
    assert exception_of(await owner.beat()) == 6  # the old owner's beat, refused now
    await drive(newcomer, sim, 0.1)
    moving_from = position(sim)
    await drive(newcomer, sim, 0.5, run=True, frequency_setpoint_hz=20.0)
    recovered = position(sim) > moving_from
    assert recovered
    rows.append(
        Row("5: owner silent (connection open)", "modbus", "safe outputs",
            "run 0, 0 Hz in the registers", safe_after * 1e3, (WATCHDOG_S + TICK_S) * 1e3, True,
            recovered)
    )  # fmt: skip
    rogue.close()
    for client in (owner, newcomer):
        await client.client.close()


async def test_a_reset_modbus_owner_connection_makes_the_outputs_safe_at_once(
    modbus: ModbusRig, rows: list[Row]
) -> None:
    """What a kill -9 of the gateway's cycle does to its connection (the kernel resets it):
    the registers read run 0 and 0 Hz before the next scan, and the next scan trips the
    watchdog, without waiting out its 200 ms."""
    sim = modbus.sim
    owner, reader = await modbus.owner(), await modbus.rogue()
    await start_moving(owner, sim)
    assert (await modbus.outputs(reader))["run"]
    drive_hz = sim.drive.output_hz
    reset = time.monotonic()
    owner.client.writer.transport.abort()
    while (await modbus.outputs(reader))["run"]:
        assert time.monotonic() - reset < 1.0, "the registers still read run a second on"
    safe_ms = (time.monotonic() - reset) * 1e3
    read = await modbus.outputs(reader)
    print(f"registers safe {safe_ms:.1f} ms (wall) after the owner's connection was reset")
    assert read["frequency_setpoint_hz"] == 0.0 and not read["fault_reset"]
    assert read["heartbeat"] == owner.heartbeat  # kept: a new owner must change it
    sim.step(0.001)
    assert sim.plc.watchdog_tripped and sim.image.access.owner is None
    sim.step(0.05)
    assert sim.drive.output_hz < drive_hz  # the drive ramps down (its normal ramp)
    rows.append(
        Row("5: owner's connection reset (kill -9)", "modbus", "safe outputs",
            "run 0, 0 Hz in the registers", safe_ms, WATCHDOG_S * 1e3, True, True)
    )  # fmt: skip
    reader.close()


async def test_safe_outputs_change_only_the_signals_bits(modbus: ModbusRig) -> None:
    """Register 11 carries run, reverse, fault reset, hoist inhibit and anti-sway in bits
    0-4; a bit the map does not describe (9) stays as the owner wrote it."""
    sim, block = modbus.sim, modbus.map.outputs
    owner, reader = await modbus.owner(), await modbus.rogue()
    written = words(modbus.map, heartbeat=1, run=True, fault_reset=True, hoist_inhibit=True,
                    frequency_setpoint_hz=29.33, state=2, fault_code=0)  # fmt: skip
    written[1] |= 1 << 9
    assert not (await owner.client.ask(write_pdu(block.start, written)))[0] & 0x80
    owner.client.writer.transport.abort()
    await until(lambda: sim.image.access.owner is None)
    answer = await reader.read_holding_registers(block.start, count=block.count)
    expected = words(modbus.map, heartbeat=1, hoist_inhibit=True, state=2)
    expected[1] |= 1 << 9
    assert list(answer.registers) == expected
    assert sim.image.output_words[block.start + 1] == expected[1]  # what a drive model reads
    reader.close()


# --- OPC UA -------------------------------------------------------------------------------


@dataclass
class OpcUaRig:
    sim: SoftPlc
    endpoint: str
    ns: int = 0

    async def write(self, client: Client, **values: ua.Variant) -> list[ua.StatusCode]:
        """One Write of ``values`` (by node name under Gateway.), its status per node."""
        params = ua.WriteParameters()
        params.NodesToWrite = [
            ua.WriteValue(
                NodeId=ua.NodeId(f"Gateway.{name}", self.ns),
                AttributeId=ua.AttributeIds.Value,
                Value=ua.DataValue(variant),
            )
            for name, variant in values.items()
        ]
        return await client.uaclient.write(params)

    async def read(self, client: Client, *names: str) -> list[object]:
        nodes = [client.get_node(ua.NodeId(f"Gateway.{name}", self.ns)) for name in names]
        return list(await client.read_values(nodes))


def u16(value: int) -> ua.Variant:
    return ua.Variant(value & 0xFFFF, ua.VariantType.UInt16)


def flag(value: bool) -> ua.Variant:
    return ua.Variant(value, ua.VariantType.Boolean)


def hz(value: float) -> ua.Variant:
    return ua.Variant(value, ua.VariantType.Double)


@dataclass
class OpcUaOwner:
    client: Client
    rig: OpcUaRig
    heartbeat: int = 0

    async def beat(self, **values: ua.Variant) -> list[ua.StatusCode]:
        self.heartbeat += 1
        return await self.rig.write(self.client, Heartbeat=u16(self.heartbeat), **values)

    async def drive(self, seconds: float, **values: ua.Variant) -> None:
        for _ in range(round(seconds / BEAT_S)):
            statuses = await self.beat(**values)
            assert all(s.is_good() for s in statuses), statuses
            self.rig.sim.step(BEAT_S)


@pytest_asyncio.fixture(scope="module", loop_scope="module")
async def opcua_served() -> AsyncIterator[tuple[ProcessImage, ServedOpcUa]]:
    """One server for the module (building asyncua's address space costs a second of CPU)."""
    image = ProcessImage()
    async with opcua_server(image, opcua_map()) as served:
        print(f"soft-PLC OPC UA server at {served.map.endpoint}")
        yield image, served


@pytest_asyncio.fixture(loop_scope="module")
async def opcua(opcua_served: tuple[ProcessImage, ServedOpcUa]) -> OpcUaRig:
    """A fresh soft-PLC on the module's server; the outputs as the last test's owner left
    them (safe: its session closed)."""
    image, served = opcua_served
    assert image.ownership.owner is None
    rig = OpcUaRig(
        SoftPlc.from_profile(load_profile(LAB_RIG_OPCUA), image=image), served.map.endpoint
    )
    async with Client(rig.endpoint) as probe:
        rig.ns = await probe.get_namespace_index(served.map.namespace)
    return rig


async def test_an_anonymous_second_session_never_writes_while_the_owner_beats(
    opcua: OpcUaRig, rows: list[Row]
) -> None:
    sim = opcua.sim
    refused_before = sim.image.access.refused_writes
    async with Client(opcua.endpoint) as gateway, Client(opcua.endpoint) as rogue:
        owner = OpcUaOwner(gateway, opcua, heartbeat=sim.image.outputs.heartbeat)
        await owner.drive(0.1)
        start = position(sim)
        statuses: list[ua.StatusCode] = []
        for n in range(ROGUE_WRITES // 4):  # the rogue: a reset pulse, run, 20 Hz, beats
            statuses += await opcua.write(rogue, FaultReset=flag(True))
            statuses += await opcua.write(rogue, FaultReset=flag(False))
            statuses += await opcua.write(
                rogue, Run=flag(True), FrequencySetpoint=hz(20.0), Heartbeat=u16(3000 + n)
            )
            sim.step(0.010)
            await owner.drive(BEAT_S)
        refused = sum(s.value == ua.StatusCodes.BadUserAccessDenied for s in statuses)
        moved = abs(position(sim) - start)
        print(f"anonymous rogue: {refused} of {len(statuses)} node writes refused, "
              f"trolley moved {moved} m")  # fmt: skip
        assert refused == len(statuses)
        assert moved == 0.0 and sim.plant.speed_mps == 0.0
        assert await opcua.read(rogue, "Run", "FrequencySetpoint") == [False, 0.0]
        assert sim.image.access.refused_writes - refused_before == 3 * (ROGUE_WRITES // 4)
        assert not sim.plc.watchdog_tripped
    rows.append(
        Row("5: rogue writer while the gateway beats", "opcua", "BadUserAccessDenied",
            f"{refused}/{len(statuses)} refused, moved {moved:.3f} m", None, None, True, True)
    )  # fmt: skip


async def test_a_silent_or_closed_opcua_owner_loses_the_outputs(
    opcua: OpcUaRig, rows: list[Row]
) -> None:
    sim = opcua.sim
    async with Client(opcua.endpoint) as gateway, Client(opcua.endpoint) as other:
        owner = OpcUaOwner(gateway, opcua, heartbeat=sim.image.outputs.heartbeat)
        await owner.drive(0.1)
        await owner.drive(1.0, Run=flag(True), FrequencySetpoint=hz(29.33))
        assert sim.plant.speed_mps > 0.1
        last_beat = sim.time_s - BEAT_S  # written, then the plant stepped
        safe_after: float | None = None
        while safe_after is None and sim.time_s - last_beat < 2 * WATCHDOG_S:
            sim.step(0.001)
            if await opcua.read(other, "Run", "FrequencySetpoint") == [False, 0.0]:
                safe_after = sim.time_s - last_beat
        print(f"nodes safe {safe_after and safe_after * 1e3:.0f} ms after the owner's last beat")
        assert safe_after is not None and WATCHDOG_S < safe_after <= WATCHDOG_S + TICK_S
        assert sim.plc.watchdog_tripped and sim.image.access.owner is None

        newcomer = OpcUaOwner(other, opcua, heartbeat=owner.heartbeat + 100)
        await newcomer.drive(0.1, FaultReset=flag(True))
        assert not sim.plc.watchdog_tripped
        refused = await owner.beat()
        assert {s.value for s in refused} == {ua.StatusCodes.BadUserAccessDenied}
        await newcomer.drive(0.1)
        await newcomer.drive(0.5, Run=flag(True), FrequencySetpoint=hz(20.0))
        assert sim.plant.speed_mps > 0.1
    # the newcomer's session closed with the block: its outputs went safe at once
    sim.step(0.001)
    assert sim.image.access.owner is None and sim.plc.watchdog_tripped
    assert not sim.image.outputs.axes["trolley"].run
    rows.append(
        Row("5: owner silent (session open)", "opcua", "safe outputs",
            "Run false, 0 Hz in the nodes", safe_after * 1e3, (WATCHDOG_S + TICK_S) * 1e3,
            True, True)
    )  # fmt: skip


@pytest.fixture(scope="module")
def certs(tmp_path_factory: pytest.TempPathFactory) -> CertificateSet:
    return generate_certificates(tmp_path_factory.mktemp("pki"))


async def test_under_a_security_policy_only_the_gateway_s_user_may_own_the_outputs(
    certs: CertificateSet,
) -> None:
    sim = soft_plc(LAB_RIG_OPCUA)
    security = ServerSecurity(
        certificate=certs.server_certificate,
        private_key=certs.server_private_key,
        users={"gateway": "gateway's password", "hmi": "hmi's password"},
        output_users=("gateway",),
    )
    with pytest.raises(ValueError, match="output_users: plc not among the users"):
        ServerSecurity(
            certificate=certs.server_certificate,
            private_key=certs.server_private_key,
            users=security.users,
            output_users=("plc",),
        )
    async with opcua_server(sim.image, opcua_map(), security) as served:
        rig = OpcUaRig(sim, served.map.endpoint)

        async def session(user: str) -> Client:
            return await secure_client(
                rig.endpoint,
                certs.client_certificate,
                certs.client_private_key,
                certs.server_certificate,
                user,
                security.users[user],
            )

        async with await session("hmi") as hmi, await session("gateway") as gateway:
            rig.ns = await hmi.get_namespace_index(served.map.namespace)
            # nobody owns the outputs, and the HMI's user beats: still refused
            statuses = await rig.write(hmi, Heartbeat=u16(1), Run=flag(True))
            assert {s.value for s in statuses} == {ua.StatusCodes.BadUserAccessDenied}
            assert sim.image.access.owner is None
            assert sim.image.access.last_refused_writer is not None
            assert sim.image.access.last_refused_writer.endswith("(user hmi)")
            await OpcUaOwner(gateway, rig).drive(0.1)
            assert sim.image.access.owner is not None
            assert sim.image.access.owner.endswith("(user gateway)")
