"""The real-drive templates: the gateway's outputs in the drive's own conventions, the drive's
status words read back, and the SINAMICS start sequence against the soft-PLC's drive state
machine in lockstep (the gateway's real supervisor, the soft-PLC's real Modbus server)."""

from __future__ import annotations

from pathlib import Path

import pytest
from pymodbus.client import AsyncModbusTcpClient

from gateway.codes import FaultCode, GatewayState
from gateway.control.from_profile import rope_full_scale
from gateway.control.scaling import drive_command
from gateway.control.supervisor import Supervisor
from gateway.plc.register_codec import decode_block, encode_block
from gateway.plc.signal_names import inputs_from_signals, outputs_from_signals, signals_of_outputs
from gateway.plc.signals import PlcOutputs
from gateway.profiles import load_profile
from sim_plant.commands import parse_command
from sim_plant.config import sim_config_from_profile
from sim_plant.modbus_server import serve_modbus
from sim_plant.softplc import SoftPlc
from tests.drive_support import DELTA, SINAMICS, template_copy
from tests.sim_support import CYCLE_S

PROFILES = Path(__file__).resolve().parents[1] / "plc_profiles"


def words_for(profile_name: str, speed: float, direction: int, **fields: object) -> list[int]:
    profile = load_profile(PROFILES / profile_name)
    command = drive_command(speed, direction, profile.inverter)
    outputs = outputs_from_signals(
        {"frequency_setpoint_hz": command.frequency_hz, "reverse": command.reverse, **fields}
    )
    return encode_block(profile.plc.modbus.outputs, signals_of_outputs(outputs))


def test_sinamics_stw1_and_hsw() -> None:
    words = words_for("sinamics-stw1-template.toml", 0.30, -1, run=True)
    stw1, hsw = words[0], words[1]
    # ON + no OFF2/OFF3 + enable operation/ramp/setpoint + control by PLC + inversion
    assert stw1 == 0b0000_1100_0111_1111
    assert hsw == 16384  # 50 Hz = 100 % of p2000
    stopped = words_for("sinamics-stw1-template.toml", 0.0, 1, fault_reset=True)
    assert stopped[0] == 0b0000_0100_1111_1110  # OFF1, acknowledge pulse, forward
    assert stopped[1] == 0


def test_delta_command_frequency_and_reset() -> None:
    words = words_for("delta-vfd-template.toml", 0.15, 1, run=True, heartbeat=7)
    assert words[0] == 0b01_0010  # run (bits 1-0 = 10), forward (bits 5-4 = 01)
    assert words[1] == 2500  # 25.00 Hz in 0.01 Hz
    assert words[3] == 7
    stop_reverse = words_for("delta-vfd-template.toml", 0.0, -1, fault_reset=True)
    assert stop_reverse[0] == 0b10_0001  # stop (01), reverse (10)
    assert stop_reverse[2] == 0b10  # reset bit of 2002H


def inputs_from(profile_name: str, zsw1: int) -> dict:
    modbus = load_profile(PROFILES / profile_name).plc.modbus
    words = [0] * modbus.inputs.count
    words[8 - modbus.inputs.start] = zsw1
    return decode_block(modbus.inputs, words)


@pytest.mark.parametrize(
    ("zsw1", "ready", "enabled", "fault"),
    [
        (0x0270, False, False, False),  # S1 switching on inhibited (bit 6)
        (0x0231, True, False, False),  # S2 ready to switch on: at rest, OFF1 (0x047E)
        (0x0233, True, False, False),  # S3 ready to operate: ON, magnetising
        (0x0237, True, True, False),  # S4 operation enabled
        (0x0238, False, False, True),  # fault present
    ],
)
def test_sinamics_zsw1_ready_is_bit_0_and_operation_enabled_bit_2(
    zsw1: int, ready: bool, enabled: bool, fault: bool
) -> None:
    signals = inputs_from("sinamics-stw1-template.toml", zsw1)
    assert (signals["drive_ready"], signals["drive_enabled"], signals["drive_fault"]) == (
        ready,
        enabled,
        fault,
    )


class Lockstep:
    """The real supervisor against the soft-PLC's drive over a real Modbus connection, one
    20 ms cycle at a time (the plant stepping 1 ms ticks in between): deterministic."""

    def __init__(self, profile_path: Path, enable_delay_s: float | None = None) -> None:
        self.profile = load_profile(profile_path)
        self.map = self.profile.plc.modbus
        config = sim_config_from_profile(self.profile)
        if enable_delay_s is not None:
            drive = config.sinamics.model_copy(update={"enable_delay_s": enable_delay_s})
            config = config.model_copy(update={"sinamics": drive})
        self.sim = SoftPlc.from_profile(self.profile, config)
        self.supervisor = Supervisor(self.profile, rope_full_scale(self.profile))
        self.t = 0.0
        self.writing = True  # False: the gateway's writes stop (its reads go on)
        self.trace: list[tuple[float, PlcOutputs, dict]] = []

    async def __aenter__(self) -> Lockstep:
        self.handle = await serve_modbus(self.sim.image, self.map, "127.0.0.1", 0)
        self.client = AsyncModbusTcpClient("127.0.0.1", port=self.handle.port)
        await self.client.connect()
        return self

    async def __aexit__(self, *_exc: object) -> None:
        self.client.close()
        await self.handle.stop()

    async def cycles(self, seconds: float) -> None:
        inputs, outputs = self.map.inputs, self.map.outputs
        for _ in range(round(seconds / CYCLE_S)):
            reply = await self.client.read_holding_registers(
                address=inputs.start, count=inputs.count, device_id=self.map.unit_id
            )
            signals = decode_block(inputs, reply.registers)
            written = self.supervisor.step(self.t, inputs_from_signals(signals))
            words = encode_block(outputs, signals_of_outputs(written))
            if self.writing:
                await self.client.write_registers(
                    address=outputs.start, values=words, device_id=self.map.unit_id
                )
            self.trace.append((self.t, written, signals))
            self.sim.step(CYCLE_S)
            self.t += CYCLE_S

    def operate(self, do: str) -> None:
        self.sim.apply(parse_command({"do": do}))


async def test_old_ready_bit_refuses_every_start_against_a_sinamics(tmp_path: Path) -> None:
    """ZSW1 bit 2 as drive_ready (the template before issue 10): never set at rest."""
    async with Lockstep(
        template_copy(SINAMICS, tmp_path, 502, ("drive_enabled",), drive_ready=2)
    ) as rig:
        await rig.cycles(0.5)
        rig.operate("press_forward")
        await rig.cycles(1.0)
        assert rig.supervisor.trolley.refusal is FaultCode.DRIVE_NOT_READY_AT_START
        assert rig.sim.plant.speed_mps == 0.0 and not rig.trace[-1][1].axes["trolley"].run


async def test_sinamics_start_holds_the_profile_until_operation_enabled(tmp_path: Path) -> None:
    async with Lockstep(template_copy(SINAMICS, tmp_path, 502)) as rig:
        delay = rig.sim.config.sinamics.enable_delay_s
        await rig.cycles(0.5)
        assert rig.sim.unit.state_text == "S2 ready to switch on"
        assert rig.sim.image.output_words[100] == 0x047E  # OFF1 at rest
        rig.operate("press_forward")
        await rig.cycles(1.5)
        run_from = next(t for t, out, _ in rig.trace if out.axes["trolley"].run)
        enabled_at = next(t for t, _, signals in rig.trace if signals["drive_enabled"])
        moving_from = next(
            t for t, out, _ in rig.trace if out.axes["trolley"].frequency_setpoint_hz > 0
        )
        held = [out for t, out, _ in rig.trace if run_from <= t < moving_from]
        assert all(o.axes["trolley"].state == GatewayState.ACCELERATING for o in held)
        assert rig.sim.image.output_words[100] == 0x047F  # ON
        # The drive enables after its delay; the gateway reads it a cycle later and the
        # profile's time zero is that cycle: its first setpoint (the shape's value at t=0)
        # may be 0, so the first non-zero one is at most one more cycle on.
        assert delay <= enabled_at - run_from <= delay + 2 * CYCLE_S + 1e-9
        assert enabled_at <= moving_from <= enabled_at + 2 * CYCLE_S + 1e-9
        rig.operate("release_forward")
        await rig.cycles(4.0)
        assert rig.supervisor.status.state is GatewayState.IDLE
        assert rig.sim.unit.state_text == "S2 ready to switch on"


async def test_sinamics_enable_timeout_latches_fault_7(tmp_path: Path) -> None:
    """A drive that magnetises longer than the profile allows (3 s against 2 s)."""
    async with Lockstep(template_copy(SINAMICS, tmp_path, 502), enable_delay_s=3.0) as rig:
        await rig.cycles(0.2)
        rig.operate("press_forward")
        timeout = rig.profile.control.drive_enable_timeout_s
        await rig.cycles(timeout - 0.1)
        assert rig.supervisor.fault is FaultCode.NONE
        await rig.cycles(0.2)
        assert rig.supervisor.fault is FaultCode.DRIVE_ENABLE_TIMEOUT
        assert not rig.trace[-1][1].axes["trolley"].run and rig.sim.plant.speed_mps == 0.0


async def test_sinamics_telegram_loss_faults_the_drive_and_the_reset_brings_it_back(
    tmp_path: Path,
) -> None:
    """No gateway write for longer than p2040 (0.1 s): F01910, which the gateway reads as a
    drive fault (ZSW1 bit 3); its reset pulse (STW1 bit 7) acknowledges it."""
    async with Lockstep(template_copy(SINAMICS, tmp_path, 502)) as rig:
        await rig.cycles(0.2)
        rig.operate("press_forward")
        await rig.cycles(1.0)
        assert rig.sim.unit.state_text == "S4 operation enabled"
        rig.writing = False
        await rig.cycles(0.16)
        assert rig.sim.unit.fault_code == 1910
        rig.writing = True
        await rig.cycles(0.04)
        assert rig.supervisor.fault is FaultCode.DRIVE_FAULT
        rig.operate("release_forward")
        await rig.cycles(1.0)
        rig.supervisor.request_reset()
        await rig.cycles(0.3)
        assert rig.supervisor.fault is FaultCode.NONE
        assert rig.sim.unit.state_text == "S2 ready to switch on"
        rig.operate("press_forward")
        await rig.cycles(1.0)
        assert rig.sim.plant.speed_mps > 0.0


async def test_delta_status_words_and_a_fault_through_the_template(tmp_path: Path) -> None:
    async with Lockstep(template_copy(DELTA, tmp_path, 502)) as rig:
        await rig.cycles(0.2)
        assert rig.sim.image.output_words[0x2000] & 0b11 == 0b01  # stop
        rig.operate("press_forward")
        await rig.cycles(0.5)
        assert rig.sim.image.output_words[0x2000] == 0b01_0010  # run, forward
        status = await rig.client.read_holding_registers(address=8, count=2, device_id=1)
        assert status.registers[0] == 0 and status.registers[1] & 0b11 == 0b11  # running
        rig.operate("drive_fault")
        await rig.cycles(0.06)
        assert rig.supervisor.fault is FaultCode.DRIVE_FAULT
        status = await rig.client.read_holding_registers(address=8, count=2, device_id=1)
        assert status.registers[0] == rig.sim.config.delta.fault_code
        rig.operate("drive_fault_clear")
        rig.operate("release_forward")
        await rig.cycles(1.0)
        assert rig.sim.unit.fault  # waits for the reset bit
        rig.supervisor.request_reset()
        await rig.cycles(0.3)
        assert not rig.sim.unit.fault and rig.supervisor.fault is FaultCode.NONE
