"""The soft-PLC publishes its inputs and sensors when the image is read, not after every
tick (``ProcessImage.defer``): a reader sees, at any tick and however rarely it reads,
what publishing after every tick showed, and an operator's command only after the tick
that acts on it, as before."""

from __future__ import annotations

import pytest
from pymodbus.client import AsyncModbusTcpClient

from gateway.plc.register_codec import decode_block
from gateway.plc.signal_names import TROLLEY
from gateway.profiles import load_profile
from sim_plant.commands import AxisCommand, HoistCommand, SwingCommand
from sim_plant.config import EncoderConfig, SwingSensorConfig, sim_config_from_profile
from sim_plant.modbus_server import serve_modbus
from sim_plant.softplc import SoftPlc
from tests.sim_support import LAB_RIG_MODBUS, REPO

SINAMICS = REPO / "plc_profiles" / "sinamics-stw1-template.toml"


def _noisy_moving_plc() -> SoftPlc:
    """A crane whose every published value moves: a swinging load on a rope being hoisted,
    measured by a noisy encoder and a noisy swing sensor that samples every tick, with a
    SINAMICS drive that serves its own status words."""
    profile = load_profile(SINAMICS)
    config = sim_config_from_profile(profile, str(SINAMICS)).model_copy(
        update={
            "encoder": EncoderConfig(noise_m=0.002, seed=5),
            "swing_sensor": SwingSensorConfig(noise_deg=0.1, period_s=0.001, seed=9),
        }
    )
    plc = SoftPlc.from_profile(profile, config)
    plc.apply(SwingCommand(do="swing", deg=2.0, axis=TROLLEY))
    plc.apply(HoistCommand(do="hoist", length_m=plc.crane.l1_min))
    return plc


def _published(plc: SoftPlc) -> tuple[object, ...]:
    image = plc.image
    return image.inputs.model_dump(), image.sensors.model_dump(), dict(image.input_words)


def test_a_reader_sees_every_tick_as_published_after_it_however_rarely_it_reads() -> None:
    every_tick, now_and_then = _noisy_moving_plc(), _noisy_moving_plc()
    seen = [_published(every_tick)]
    for _ in range(300):
        every_tick.step(every_tick.config.step_s)
        seen.append(_published(every_tick))
    for tick in range(7, 301, 7):  # the noise drawn on the ticks nobody read is drawn too
        now_and_then.step(7 * now_and_then.config.step_s)
        assert _published(now_and_then) == seen[tick]
    inputs, sensors, words = seen[-1]
    assert words, "the drive's status words are served"
    assert sensors["sim_time_s"] == pytest.approx(0.3)
    assert inputs["rope_length_m"] != seen[0][0]["rope_length_m"], "the rope moved"


def test_a_command_shows_after_the_tick_that_acts_on_it_not_before() -> None:
    plc = SoftPlc.from_profile(load_profile(LAB_RIG_MODBUS))
    plc.step(0.005)  # published ticks nobody has read yet
    plc.apply(AxisCommand(do="press_forward", axis=TROLLEY))
    assert not plc.image.inputs.axes[TROLLEY].forward
    assert plc.image.sensors.sim_time_s == pytest.approx(0.005)
    plc.step(plc.config.step_s)
    assert plc.image.inputs.axes[TROLLEY].forward


async def test_a_modbus_read_serves_the_latest_tick() -> None:
    profile = load_profile(LAB_RIG_MODBUS)
    assert profile.plc is not None and profile.plc.modbus is not None
    modbus_map = profile.plc.modbus
    plc = SoftPlc.from_profile(profile)
    server = await serve_modbus(plc.image, modbus_map, "127.0.0.1", 0)
    client = AsyncModbusTcpClient("127.0.0.1", port=server.port, timeout=1, retries=0)
    try:
        assert await client.connect()
        block = modbus_map.inputs
        for _ in range(3):
            plc.step(plc.config.plc.heartbeat_period_s)  # unread ticks: the heartbeat moves
            reply = await client.read_holding_registers(
                address=block.start, count=block.count, device_id=modbus_map.unit_id
            )
            assert not reply.isError()
            assert decode_block(block, reply.registers)["plc_heartbeat"] == plc.plc.heartbeat
    finally:
        client.close()
        await server.stop()


async def test_a_drives_status_word_changed_alone_is_served_anew() -> None:
    """The registers are encoded again when only the drive's own words changed (the same
    inputs model, a new status word): a read never serves the word it encoded last."""
    profile = load_profile(SINAMICS)
    assert profile.plc is not None and profile.plc.modbus is not None
    modbus_map = profile.plc.modbus
    plc = SoftPlc.from_profile(profile, sim_config_from_profile(profile, str(SINAMICS)))
    image = plc.image
    zsw1 = plc.config.sinamics.zsw1_register
    server = await serve_modbus(image, modbus_map, "127.0.0.1", 0)
    client = AsyncModbusTcpClient("127.0.0.1", port=server.port, timeout=1, retries=0)
    try:
        assert await client.connect()
        inputs, sensors = image.inputs, image.sensors
        for word in (0x0231, 0x0237, 0x0231):
            image.publish_plant(inputs, sensors, {**image.input_words, zsw1: word})
            reply = await client.read_holding_registers(
                address=zsw1, count=1, device_id=modbus_map.unit_id
            )
            assert not reply.isError() and reply.registers == [word]
    finally:
        client.close()
        await server.stop()
