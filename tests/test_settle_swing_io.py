"""The settle button, the swing estimate and the swing sensor on the wire, both transports,
against the soft-PLC's real servers on 127.0.0.1 (ports chosen by the OS).

The lab-rig maps carry the settle request (register 0 bit 10, ``Crane.Buttons.Settle``) and
the gateway's swing estimate (register 16, two-axis bridge 56, in 0.01 deg;
``Gateway.SwingEstimate``, ``Gateway.Bridge.SwingEstimate``, deg); the estimate is a report,
written at its register's full scale where it does not fit (655.35 deg), never refused.
``present_causes`` sits at register 17. The swing sensor is mapped by
``tests.swing_sensor_maps`` (the shipped maps have none, and then read None).
"""

from __future__ import annotations

import math
from collections.abc import AsyncIterator
from pathlib import Path

import pytest

from gateway.plc.link import LinkState
from gateway.plc.maps import ModbusMap, OpcUaMap
from gateway.plc.modbus_link import ModbusLink
from gateway.plc.opcua_link import OpcUaLink
from gateway.profiles import Profile, load_profile
from sim_plant.modbus_server import serve_modbus
from sim_plant.process_image import ProcessImage
from tests.image_support import inputs, outputs
from tests.sim_support import LOOPBACK_CONTROL, opcua_server, until
from tests.swing_sensor_maps import with_swing_sensor

pytestmark = [pytest.mark.protocol]

PROFILES = Path(__file__).resolve().parents[1] / "plc_profiles"
TWO_AXES = ("trolley", "bridge")


def profile(name: str) -> Profile:
    return load_profile(PROFILES / f"{name}.toml")


def modbus_of(found: Profile) -> ModbusMap:
    assert found.plc is not None and found.plc.modbus is not None
    return found.plc.modbus


def opcua_of(found: Profile) -> OpcUaMap:
    assert found.plc is not None and found.plc.opcua is not None
    return found.plc.opcua


async def modbus_link(image: ProcessImage, modbus: ModbusMap) -> AsyncIterator[ModbusLink]:
    server = await serve_modbus(image, modbus, port=0)
    link = ModbusLink(modbus.model_copy(update={"port": server.port}), LOOPBACK_CONTROL)
    await link.start()
    try:
        await until(lambda: link.state is LinkState.CONNECTED)
        yield link
    finally:
        await link.close()
        await server.stop()


@pytest.mark.parametrize(
    "name", ["lab-rig-modbus", "lab-rig-2axis-modbus", "industrial-example-modbus"]
)
async def test_modbus_settle_bit_estimate_registers_and_causes(name: str) -> None:
    found = profile(name)
    axes = found.axis_names
    image = ProcessImage()
    async for link in modbus_link(image, modbus_of(found)):
        for pressed in (True, False):
            image.inputs = inputs(axes, settle_request=pressed, forward=True)
            read = await link.read_inputs()
            assert read.settle_request is pressed
            assert read.axes["trolley"].forward, "bit 10 leaves its neighbours alone"
            assert all(own.swing_angle_rad is None for own in read.axes.values()), "no sensor"
        bridge = {"bridge_swing_estimate_deg": 2.5} if "bridge" in axes else {}
        sent = outputs(axes, swing_estimate_deg=1.23, present_causes=0b101, heartbeat=1, **bridge)
        await link.write_outputs(sent)
        words = image.output_words
        assert words[16] == 123
        if "present_causes" in modbus_of(found).signals():
            assert words[17] == 0b101
        assert image.outputs.axes["trolley"].swing_estimate_deg == pytest.approx(1.23)
        if "bridge" in axes:
            assert words[56] == 250
            assert image.outputs.axes["bridge"].swing_estimate_deg == pytest.approx(2.5)
        for estimate, raw in ((700.0, 65535), (math.nan, 65535), (math.inf, 65535), (-1.0, 0)):
            await link.write_outputs(outputs(axes, swing_estimate_deg=estimate, heartbeat=2))
            assert image.output_words[16] == raw, f"{estimate} deg saturates at {raw}"


@pytest.mark.parametrize("name", ["lab-rig-opcua", "lab-rig-2axis-opcua"])
async def test_opcua_settle_node_and_estimate_nodes(name: str) -> None:
    found = profile(name)
    axes = found.axis_names
    opcua = opcua_of(found)
    nodes = {entry.signal: entry.node for entry in (*opcua.inputs, *opcua.outputs)}
    assert nodes["settle_request"] == "Crane.Buttons.Settle"
    assert nodes["swing_estimate_deg"] == "Gateway.SwingEstimate"
    if "bridge" in axes:
        assert nodes["bridge_swing_estimate_deg"] == "Gateway.Bridge.SwingEstimate"
    image = ProcessImage()
    async with opcua_server(image, opcua) as served:
        link = OpcUaLink(served.map, LOOPBACK_CONTROL)
        await link.start()
        try:
            await until(lambda: link.connected)
            for pressed in (True, False):
                image.inputs = inputs(axes, settle_request=pressed)
                await served.server.publish()
                read = await link.read_inputs()
                assert read.settle_request is pressed
                assert all(own.swing_angle_rad is None for own in read.axes.values())
            bridge = {"bridge_swing_estimate_deg": 700.0} if "bridge" in axes else {}
            await link.write_outputs(outputs(axes, swing_estimate_deg=1.234, heartbeat=1, **bridge))
            await until(lambda: image.outputs.heartbeat == 1)
            assert image.outputs.axes["trolley"].swing_estimate_deg == pytest.approx(1.234)
            if "bridge" in axes:  # a Double holds it: nothing to saturate
                assert image.outputs.axes["bridge"].swing_estimate_deg == pytest.approx(700.0)
        finally:
            await link.close()


@pytest.mark.parametrize("name", ["lab-rig-modbus", "lab-rig-2axis-modbus"])
async def test_modbus_swing_sensor_reads_to_its_resolution_and_sign(name: str) -> None:
    found = with_swing_sensor(profile(name))
    axes = found.axis_names
    image = ProcessImage()
    async for link in modbus_link(image, modbus_of(found)):
        bridge = {"bridge_swing_angle_rad": -0.0123} if "bridge" in axes else {}
        image.inputs = inputs(axes, swing_angle_rad=math.radians(1.2345), **bridge)
        read = await link.read_inputs()
        half_step = math.radians(0.001) / 2
        assert read.axes["trolley"].swing_angle_rad == pytest.approx(
            math.radians(1.2345), abs=half_step
        )
        if "bridge" in axes:
            assert read.axes["bridge"].swing_angle_rad == pytest.approx(-0.0123, abs=half_step)


async def test_opcua_swing_sensor_reads_in_degrees_on_the_wire() -> None:
    found = with_swing_sensor(profile("lab-rig-2axis-opcua"))
    image = ProcessImage()
    async with opcua_server(image, opcua_of(found)) as served:
        link = OpcUaLink(served.map, LOOPBACK_CONTROL)
        await link.start()
        try:
            await until(lambda: link.connected)
            image.inputs = inputs(
                TWO_AXES, swing_angle_rad=math.radians(-2.5), bridge_swing_angle_rad=0.01
            )
            await served.server.publish()
            read = await link.read_inputs()
        finally:
            await link.close()
    assert read.axes["trolley"].swing_angle_rad == pytest.approx(math.radians(-2.5))
    assert read.axes["bridge"].swing_angle_rad == pytest.approx(0.01)
