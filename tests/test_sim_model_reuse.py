"""The soft-PLC republishes the same model object while its values stay the same
(`sim_plant.model_reuse`), and a new one, with the new values, as soon as one changes."""

from __future__ import annotations

from gateway.plc.signal_names import TROLLEY
from gateway.plc.signals import AxisSensors, PlcInputs
from sim_plant.commands import SwingCommand
from sim_plant.config import SimConfig, SwingSensorConfig
from sim_plant.model_reuse import Reused
from sim_plant.softplc import SoftPlc
from tests.sim_support import lab_rig


def test_equal_values_give_the_same_model_and_a_change_a_new_one() -> None:
    reused = Reused(AxisSensors)
    first = reused.build(theta1_rad=0.0, theta2_rad=0.0, hook_x_m=1.5, dmp_x_m=1.5)
    assert reused.build(theta1_rad=0.0, theta2_rad=0.0, hook_x_m=1.5, dmp_x_m=1.5) is first
    moved = reused.build(theta1_rad=0.0, theta2_rad=0.0, hook_x_m=1.75, dmp_x_m=1.5)
    assert moved is not first and moved.hook_x_m == 1.75
    # a NaN computed anew is not equal to the last one: rebuilt
    nans = [
        reused.build(theta1_rad=float(x), theta2_rad=0, hook_x_m=0, dmp_x_m=0)
        for x in ("nan", "nan")
    ]
    assert nans[0] is not nans[1]


def test_an_idle_crane_publishes_its_inputs_again_only_when_they_change() -> None:
    quiet = SwingSensorConfig(noise_deg=0.0)  # a noisy sensor's reading changes every sample
    plc = SoftPlc(lab_rig(), SimConfig(swing_sensor=quiet))
    plc.step(0.002)
    idle = plc.image.inputs
    heartbeat = idle.plc_heartbeat
    ticks = 0
    while plc.image.inputs.plc_heartbeat == heartbeat:
        assert plc.image.inputs is idle
        plc.step(plc.config.step_s)
        ticks += 1
    assert plc.image.inputs is not idle  # the PLC heartbeat counted on, nothing else
    assert (
        plc.image.inputs.model_dump()
        == PlcInputs.model_validate(
            idle.model_dump() | {"plc_heartbeat": (heartbeat + 1) % 65536}
        ).model_dump()
    )
    assert ticks <= round(plc.config.plc.heartbeat_period_s / plc.config.step_s)
    sensors = plc.image.sensors.axes[TROLLEY]
    plc.apply(SwingCommand(do="swing", deg=1.0, axis=TROLLEY))
    plc.step(plc.config.step_s)
    swinging = plc.image.sensors.axes[TROLLEY]
    assert swinging is not sensors and swinging.theta1_rad == plc.plant.theta1 != 0.0
    assert swinging.hook_x_m == plc.plant.hook_x_m
