"""The soft-PLC: plant, inverter, PLC program, operator and recorder around one process image.

Each tick (``config.step_s``, 1 ms) runs, in this order: the scenario's due actions, one PLC
scan over the gateway's latest outputs (limited as the PLC and drive would, and reported:
``sim_plant.output_limits``), one drive step, the hoist drive's rope speed for the
step, one plant step (trolley and rope together, so the swing sees the rope's motion), a
waiting payload change (every 10 ms, once the crane is at rest: `sim_plant.rigging`), and
the publication of the new inputs and sensors into the image (where the protocol servers
read them). Simulated time is the tick count times the step, never a sum of floats.

Two ways to run it:

- ``step(dt)`` advances synchronously by ``dt`` (stepping mode: tests drive it tick-exact
  and play the gateway by writing ``image.accept_outputs`` between calls);
- ``await run(clock)`` paces the ticks with a `sim_plant.clock` clock (real time for
  `crane-sim`, virtual for async tests) and yields to the event loop between batches so
  the protocol servers stay responsive.

A two-axis profile (``[bridge]``) adds the bridge (``SoftPlc.bridge``): a second drive,
stepped after the trolley's from the bridge's outputs (``PlcLogic.scan_bridge``), and a
second plant for the other vertical plane, stepped with the bridge drive's speed and the
same rope speed as the trolley's plant. The two planes are simulated as decoupled: for
small angles the coupling terms between them are of second order in the angles (products
such as theta_trolley * theta_bridge and the angular speeds squared), so each plane obeys
its own double pendulum (eqs. (3)-(4)) exactly as the trolley's does. The bridge plane's
crane is the payload seen across the trolley (``gateway.payloads.plane_crane``: the same
hook, l_h, m1 and m2, the payload's extent there as l_p). The rope is one rope: both
plants start at the same length and get the same rope speed every step, so their l1 and
l1' are the same numbers (the plants compute them identically). A one-axis profile has no
bridge and runs exactly the ticks it always ran.
"""

from __future__ import annotations

import asyncio
import logging
from collections import deque
from collections.abc import Awaitable, Callable, Mapping, Sequence
from typing import Any

from gateway.axes import AXIS_INPUT_SIGNALS, AxisOutputs, axis_outputs
from pydantic import BaseModel, ConfigDict

from gateway.physics.params import CraneParams
from gateway.plc.signals import PlantSensors, PlcInputs, PlcOutputs
from gateway.profiles import Profile
from sim_plant.clock import Clock
from sim_plant.commands import (
    BridgeSpeedReferenceCommand,
    BridgeTargetCommand,
    Command,
    HoistCommand,
    PayloadCommand,
    SpeedReferenceCommand,
    TargetCommand,
    axis_problem,
)
from sim_plant.config import BridgeSimConfig, SimConfig
from sim_plant.drive_models import DriveModel, make_drive
from sim_plant.hoist import HoistDrive
from sim_plant.log_limit import RateLimitedLog
from sim_plant.output_limits import OutputLimitReport, OutputLimits
from sim_plant.plant import Plant, RopeEncoder
from sim_plant.plc_logic import Direction, DriveCommand, OperatorPanel, PlcLogic
from sim_plant.process_image import OutputAccess, ProcessImage
from sim_plant.recorder import BridgeRecordRow, Recorder, RecordRow, Row
from sim_plant.rigging import Rigging
from sim_plant.scenario import Scenario

# Ticks run back to back before the loop yields when it is behind (about 0.2 ms of work).
_MAX_BATCH = 20
# Falling this far behind the wall clock counts as a stall: the ticks it then catches up
# run with whatever setpoint the gateway last wrote, as if the gateway had been silent.
STALL_S = 0.005
_STALLS_KEPT = 50
_FLUSH_ROWS = 200
# A waiting payload change looks at the crane this often: judging the swing costs 0.1 ms.
_PAYLOAD_CHECK_S = 0.010

_logger = logging.getLogger(__name__)


class BridgeDrive(BaseModel):
    """The bridge drive of a two-axis crane, as ``SimState`` shows the trolley's."""

    model_config = ConfigDict(extra="forbid")

    drive_fault: bool
    drive_fault_cause: bool
    drive_model: str
    drive_state: str
    drive_fault_code: int


class BridgeAxis:
    """The bridge of a two-axis crane: its plane's plant and its drive."""

    def __init__(self, plant: Plant, unit: DriveModel) -> None:
        self.plant = plant
        self.unit = unit
        self.outputs = AxisOutputs()  # the gateway's bridge outputs as the PLC acts on them
        self.command = DriveCommand(0.0, False, False)

    def state(self) -> BridgeDrive:
        unit = self.unit
        return BridgeDrive(
            drive_fault=unit.fault,
            drive_fault_cause=unit.fault_cause,
            drive_model=unit.model,
            drive_state=unit.state_text,
            drive_fault_code=unit.fault_code,
        )


class SimState(BaseModel):
    """A snapshot of everything the operator and a test may want to see."""

    model_config = ConfigDict(extra="forbid")

    time_s: float
    finished: bool
    estop_pressed: bool
    estop_ok: bool
    remote_enable: bool
    gateway_live: bool
    watchdog_tripped: bool
    drive_fault: bool
    drive_fault_cause: bool
    drive_model: str  # [simulator.drive] model
    drive_state: str  # the drive's own state (a SINAMICS "S4 operation enabled")
    drive_fault_code: int  # the drive's fault number (SINAMICS F number, Delta error code)
    hoist_target_m: float | None
    payload_id: int  # the payload on the hook, the one the PLC reports
    payload_pending: int | None  # a change waiting for the crane to come to rest
    payload_waiting_for: str | None  # what that change waits for
    stalls: list[tuple[float, float]]  # (simulated time s, how far behind ms), latest last
    inputs: PlcInputs
    outputs: PlcOutputs  # as the gateway wrote them
    output_access: OutputAccess  # who owns the outputs, writes refused from others
    output_limits: OutputLimitReport  # writes the PLC had to limit, the latest one's values
    sensors: PlantSensors
    bridge: BridgeDrive | None  # the bridge's drive on a two-axis crane


Publisher = Callable[[], Awaitable[None]]


class SoftPlc:
    """The simulated PLC, drive and crane; see the module docstring for the tick.

    ``crane`` is the crane with payload 0 on its hook; ``other_payloads`` the same crane
    with each other payload it can carry, by id (``from_profile`` takes them from a
    profile's recipes). ``config.payload_id`` is the one hanging at the start.
    ``bridge_payloads`` (every payload id, 0 included, to its crane in the bridge plane)
    makes it a two-axis crane, its bridge configured by ``config.bridge``.
    """

    def __init__(
        self,
        crane: CraneParams,
        config: SimConfig | None = None,
        image: ProcessImage | None = None,
        scenario: Scenario | None = None,
        recorder: Recorder | None = None,
        *,
        other_payloads: Mapping[int, CraneParams] | None = None,
        bridge_payloads: Mapping[int, CraneParams] | None = None,
        direction: Direction = "reverse_bit",
        bridge_direction: Direction = "reverse_bit",
    ) -> None:
        self.config = config or SimConfig()
        self.image = image or ProcessImage()
        cranes = {0: crane, **(other_payloads or {})}
        self.rigging = Rigging(
            cranes,
            self.config.payload_id,
            self.config.payload_change_max_swing_deg,
            bridge_payloads,
        )
        self.plant = Plant(self.rigging.crane, self.config.initial_rope_length_m)
        self.unit = make_drive(self.config)  # the drive model the PLC talks to
        self.drive = self.unit.inverter  # its ramp and motor
        self.bridge: BridgeAxis | None = None
        bridge_crane = self.rigging.bridge_crane
        if bridge_crane is not None:
            position = (self.config.bridge or BridgeSimConfig()).initial_position_m
            self.bridge = BridgeAxis(
                Plant(bridge_crane, self.config.initial_rope_length_m, position),
                make_drive(self.config, "bridge"),
            )
        if recorder is not None and recorder.bridge != (self.bridge is not None):
            raise ValueError(
                "recorder: a two-axis crane is recorded with the bridge's columns "
                "(Recorder(path, bridge=True)), a one-axis crane without"
            )
        self.hoist = HoistDrive(
            self.config.hoist_speed_mps, self.config.hoist_accel_mps2, self.config.step_s
        )
        self.plc = PlcLogic(self.config.plc, self.config.step_s, direction, bridge_direction)
        self.limits = OutputLimits(
            self.config.drive.max_frequency_hz,
            self.config.bridge_drive.max_frequency_hz if self.bridge is not None else None,
        )
        self.limit_report = OutputLimitReport()
        self._log = RateLimitedLog(_logger)  # a gateway may write nonsense every cycle
        self._written: PlcOutputs | None = None  # the written outputs last limited
        self._applied = self.image.outputs
        self.panel = OperatorPanel(remote_enable=self.config.remote_enable)
        self.encoder = RopeEncoder(self.config.encoder)
        self.recorder = recorder
        self.ticks = 0
        self.finished = False
        self.hoist_moving = False
        self._actions = scenario.action if scenario else ()
        self._next_action = 0
        self._record_steps = self.config.steps(self.config.record_period_s)
        self._payload_check_steps = max(1, self.config.steps(_PAYLOAD_CHECK_S))
        self._flush: asyncio.Task[None] | None = None
        self.stalls: deque[tuple[float, float]] = deque(maxlen=_STALLS_KEPT)
        self._stall_peak = 0.0
        self._publish()
        if recorder is not None:
            recorder.add(self._row())

    @classmethod
    def from_profile(
        cls,
        profile: Profile,
        config: SimConfig | None = None,
        image: ProcessImage | None = None,
        scenario: Scenario | None = None,
        recorder: Recorder | None = None,
    ) -> SoftPlc:
        """The soft-PLC of a profile's crane, able to carry every payload the profile lists,
        with the bridge's plane and drive if the profile has a ``[bridge]`` axis."""
        others = {p.id: p.crane for p in profile.all_payloads() if p.id != 0}
        bridge = (
            {p.id: p.crane for p in profile.all_payloads("bridge")}
            if profile.bridge is not None
            else None
        )
        return cls(
            profile.crane,
            config,
            image,
            scenario,
            recorder,
            other_payloads=others,
            bridge_payloads=bridge,
            direction=profile.inverter.direction,
            bridge_direction=(
                profile.bridge.inverter.direction if profile.bridge is not None else "reverse_bit"
            ),
        )

    @property
    def time_s(self) -> float:
        return self.ticks * self.config.step_s

    @property
    def crane(self) -> CraneParams:
        """The crane with the payload now on its hook."""
        return self.rigging.crane

    def apply(self, command: Command) -> None:
        """Carry out one operator command now (scenario, operator API or test).

        ValueError if it cannot be carried out at all (a rope length outside the crane's
        range, a payload the crane does not have, a bridge command on a crane without a
        bridge); a payload change while the crane is not at rest is taken and waits
        (``rigging.pending``).
        """
        problem = axis_problem(command, self.bridge is not None)
        if problem is not None:
            raise ValueError(problem)
        if isinstance(command, HoistCommand):
            self.crane.check_rope_length(command.length_m)
            self.plc.hoist_target_m = command.length_m
            return
        if isinstance(command, PayloadCommand):
            self.rigging.request(command.id)
            self.rigging.change_if_at_rest(self.plant, self.hoist_moving, self._bridge_plant())
            return
        panel = self.panel
        if isinstance(command, SpeedReferenceCommand):
            panel.speed_reference = command.fraction
            return
        if isinstance(command, TargetCommand):
            panel.target_position_m = command.position_m
            return
        if isinstance(command, BridgeSpeedReferenceCommand):
            panel.bridge_speed_reference = command.fraction
            return
        if isinstance(command, BridgeTargetCommand):
            panel.bridge_target_position_m = command.position_m
            return
        match command.do:
            case "press_forward" | "release_forward":
                panel.forward = command.do == "press_forward"
            case "press_reverse" | "release_reverse":
                panel.reverse = command.do == "press_reverse"
            case "estop" | "estop_release":
                panel.estop_pressed = command.do == "estop"
            case "reset":
                panel.reset_pressed = True  # momentary: released after the next scan
            case "remote_enable" | "remote_disable":
                panel.remote_enable = command.do == "remote_enable"
            case "drive_fault" | "drive_fault_clear":
                self.unit.inject_fault(command.do == "drive_fault")
            case "press_fault_reset" | "release_fault_reset":
                panel.fault_reset_request = command.do == "press_fault_reset"
            case "bypass_on" | "bypass_off":
                panel.anti_sway_bypass = command.do == "bypass_on"
            case "press_go_to_target" | "release_go_to_target":
                panel.go_to_target = command.do == "press_go_to_target"
            case "press_bridge_forward" | "release_bridge_forward":
                panel.bridge_forward = command.do == "press_bridge_forward"
            case "press_bridge_reverse" | "release_bridge_reverse":
                panel.bridge_reverse = command.do == "press_bridge_reverse"
            case "press_bridge_go_to_target" | "release_bridge_go_to_target":
                panel.bridge_go_to_target = command.do == "press_bridge_go_to_target"
            case "bridge_drive_fault" | "bridge_drive_fault_clear":
                assert self.bridge is not None  # axis_problem refused it otherwise
                self.bridge.unit.inject_fault(command.do == "bridge_drive_fault")
            case "end":
                self.finished = True

    def _run_due_actions(self) -> None:
        now = self.time_s + 1e-9
        while self._next_action < len(self._actions) and self._actions[self._next_action].t <= now:
            self.apply(self._actions[self._next_action])
            self._next_action += 1

    def _tick(self) -> None:
        self._run_due_actions()
        if self.finished:
            return
        h = self.config.step_s
        outputs = self._limited_outputs()
        command = self.plc.scan(outputs, self.panel, self.unit)
        bridge = self.bridge
        if bridge is not None:
            bridge.command = self.plc.scan_bridge(bridge.outputs, bridge.unit)
        self.panel.reset_pressed = False
        self.unit.step(command, self.time_s, self.image)
        if bridge is not None:
            bridge.unit.step(bridge.command, self.time_s, self.image)
        plant = self.plant
        # Without permission the hoist brakes on its ramp and waits (the target is kept).
        target = self.plc.hoist_target_m if self.plc.hoist_permitted(outputs) else None
        rope_speed = self.hoist.next_speed(plant.rope_length_m, plant.rope_speed_mps, target)
        plant.step(self.drive.speed_mps, h, rope_speed)
        if bridge is not None:
            bridge.plant.step(bridge.unit.inverter.speed_mps, h, rope_speed)
        self.hoist_moving = plant.rope_speed_mps != 0.0
        if target is not None and self.hoist.arrived(
            plant.rope_length_m, plant.rope_speed_mps, target
        ):
            self.plc.hoist_target_m = None
        if self.rigging.pending is not None and self.ticks % self._payload_check_steps == 0:
            self.rigging.change_if_at_rest(self.plant, self.hoist_moving, self._bridge_plant())
        self.ticks += 1
        self._publish()
        if self.recorder is not None and self.ticks % self._record_steps == 0:
            self.recorder.add(self._row())

    def _limited_outputs(self) -> PlcOutputs:
        """The gateway's outputs as the PLC acts on them, limited once per new write."""
        written = self.image.outputs
        if written is not self._written:
            self._written = written
            self._applied, limited = self.limits.apply(written)
            if self.bridge is not None:
                self.bridge.outputs = axis_outputs(self._applied, "bridge")
            if limited:
                self.limit_report.limited_writes += 1
                self.limit_report.last = limited
                self._log.warning(
                    "limited the gateway's outputs as the drive and PLC would: %s",
                    ", ".join(f"{v.signal} {v.written} -> {v.applied}" for v in limited),
                )
        return self._applied

    def _bridge_plant(self) -> Plant | None:
        return self.bridge.plant if self.bridge is not None else None

    def _publish(self) -> None:
        plant, unit, plc, panel = self.plant, self.unit, self.plc, self.panel
        words: dict[int, int] = {}  # drives' whole status words, served over the map's
        drive_status = {
            "drive_ready": plc.drive_ready(unit),
            "drive_fault": plc.collective_fault(unit),
        } | unit.publish(words)  # a drive with a status word of its own reports it
        bridge = self.bridge
        bridge_inputs = self._bridge_inputs(bridge, words) if bridge is not None else {}
        self.image.input_words = words
        self.image.inputs = PlcInputs(
            forward=panel.forward,
            reverse=panel.reverse,
            estop_ok=plc.estop_ok,
            **drive_status,
            hoist_moving=self.hoist_moving,
            remote_enable=panel.remote_enable,
            rope_length_m=self.encoder.read(plant.rope_length_m),
            trolley_speed_mps=plant.speed_mps,
            trolley_position_m=plant.position_m,
            plc_heartbeat=plc.heartbeat,
            drive_frequency_hz=unit.inverter.output_hz,
            payload_id=self.rigging.carried,
            fault_reset_request=panel.fault_reset_request,
            anti_sway_bypass=panel.anti_sway_bypass,
            go_to_target=panel.go_to_target,
            speed_reference=panel.speed_reference,
            target_position_m=panel.target_position_m,
            **bridge_inputs,
        )
        self.image.sensors = PlantSensors(
            theta1_rad=plant.theta1,
            theta2_rad=plant.theta2,
            hook_x_m=plant.hook_x_m,
            dmp_x_m=plant.dmp_x_m,
            sim_time_s=self.time_s,
            **(self._bridge_sensors(bridge.plant) if bridge is not None else {}),
        )

    def _bridge_inputs(self, bridge: BridgeAxis, words: dict[int, int]) -> dict[str, Any]:
        """The bridge's ``PlcInputs`` fields: its buttons, its drive's status, its motion."""
        plc, panel, unit, plant = self.plc, self.panel, bridge.unit, bridge.plant
        status = {
            "drive_ready": plc.drive_ready(unit),
            "drive_fault": plc.collective_fault(unit),
        } | unit.publish(words)
        generic = status | {
            "forward": panel.bridge_forward,
            "reverse": panel.bridge_reverse,
            "speed_mps": plant.speed_mps,
            "position_m": plant.position_m,
            "drive_frequency_hz": unit.inverter.output_hz,
            "go_to_target": panel.bridge_go_to_target,
            "speed_reference": panel.bridge_speed_reference,
            "target_position_m": panel.bridge_target_position_m,
        }
        names = AXIS_INPUT_SIGNALS["bridge"]
        return {names[name]: value for name, value in generic.items()}

    @staticmethod
    def _bridge_sensors(plant: Plant) -> dict[str, float]:
        return {
            "bridge_theta1_rad": plant.theta1,
            "bridge_theta2_rad": plant.theta2,
            "bridge_hook_x_m": plant.hook_x_m,
            "bridge_dmp_x_m": plant.dmp_x_m,
        }

    def _row(self) -> Row:
        plant, out, inputs = self.plant, self.image.outputs, self.image.inputs
        setpoint_hz, bridge_setpoint_hz = self.plc.signed_setpoints_hz(out)
        row = RecordRow(
            t_s=self.time_s,
            setpoint_hz=setpoint_hz,
            drive_output_hz=self.drive.output_hz,
            trolley_speed_mps=plant.speed_mps,
            trolley_position_m=plant.position_m,
            theta1_rad=plant.theta1,
            theta2_rad=plant.theta2,
            rope_length_m=plant.rope_length_m,
            hook_x_m=plant.hook_x_m,
            dmp_x_m=plant.dmp_x_m,
            gateway_run=out.run,
            gateway_state=out.state,
            forward=inputs.forward,
            reverse=inputs.reverse,
            estop_ok=inputs.estop_ok,
            remote_enable=inputs.remote_enable,
            drive_ready=inputs.drive_ready,
            drive_fault=inputs.drive_fault,
            watchdog_tripped=self.plc.watchdog_tripped,
            hoist_moving=inputs.hoist_moving,
        )
        bridge = self.bridge
        if bridge is None:
            return row
        plane = bridge.plant
        return row + BridgeRecordRow(
            bridge_setpoint_hz=bridge_setpoint_hz,
            bridge_drive_output_hz=bridge.unit.inverter.output_hz,
            bridge_speed_mps=plane.speed_mps,
            bridge_position_m=plane.position_m,
            bridge_theta1_rad=plane.theta1,
            bridge_theta2_rad=plane.theta2,
            bridge_hook_x_m=plane.hook_x_m,
            bridge_dmp_x_m=plane.dmp_x_m,
            bridge_gateway_run=out.bridge_run,
            bridge_gateway_state=out.bridge_state,
            bridge_forward=inputs.bridge_forward,
            bridge_reverse=inputs.bridge_reverse,
            bridge_drive_ready=inputs.bridge_drive_ready,
            bridge_drive_fault=inputs.bridge_drive_fault,
        )

    def step(self, dt: float) -> None:
        """Stepping mode: advance by ``dt`` (a whole number of steps), or until ``end``."""
        steps = dt / self.config.step_s
        if abs(steps - round(steps)) > 1e-6 or steps < 0:
            raise ValueError(f"dt = {dt} s is not a whole number of {self.config.step_s} s steps")
        for _ in range(round(steps)):
            if self.finished:
                break
            self._tick()
        if self.recorder is not None and self.recorder.pending >= _FLUSH_ROWS:
            self.recorder.flush()

    async def run(
        self,
        clock: Clock,
        duration_s: float | None = None,
        publishers: Sequence[Publisher] = (),
        publish_every_s: float = 0.0,
    ) -> None:
        """Run paced by ``clock`` until ``end``, ``duration_s`` or cancellation.

        ``publishers`` (servers that copy the image into their own data model, such as OPC
        UA nodes) are awaited after a batch of ticks once ``publish_every_s`` simulated
        seconds have passed since their last call (0: after every batch).
        """
        step = self.config.step_s
        first = self.ticks
        last = None if duration_s is None else first + self.config.steps(duration_s)
        publish_ticks = max(1, self.config.steps(publish_every_s))
        next_publish = first
        clock.start()
        try:
            while True:
                due = first + int(clock.elapsed() / step + 1e-9)
                if last is not None:
                    due = min(due, last)
                self._track_stall((due - self.ticks) * step)
                for _ in range(min(due - self.ticks, _MAX_BATCH)):
                    self._tick()
                    if self.finished:
                        break
                if publishers and self.ticks >= next_publish:
                    next_publish = self.ticks + publish_ticks
                    for publish in publishers:
                        await publish()
                self._flush_in_background()
                if self.finished or self.ticks == last:
                    break
                if self.ticks < due:
                    await asyncio.sleep(0)
                else:
                    await clock.wait_until((self.ticks + 1 - first) * step)
        finally:
            self._log.flush()
            if self._flush is not None:
                await self._flush
            if self.recorder is not None:
                await self.recorder.flush_async()

    def _track_stall(self, behind_s: float) -> None:
        """Record each episode of running behind by more than STALL_S, at its peak."""
        if behind_s > STALL_S:
            self._stall_peak = max(self._stall_peak, behind_s)
        elif self._stall_peak:
            self.stalls.append((self.time_s, self._stall_peak * 1e3))
            self._stall_peak = 0.0

    def _flush_in_background(self) -> None:
        recorder = self.recorder
        if recorder is None or recorder.pending < _FLUSH_ROWS:
            return
        if self._flush is None or self._flush.done():
            self._flush = asyncio.create_task(recorder.flush_async())

    def snapshot(self) -> SimState:
        return SimState(
            time_s=self.time_s,
            finished=self.finished,
            estop_pressed=self.panel.estop_pressed,
            estop_ok=self.plc.estop_ok,
            remote_enable=self.panel.remote_enable,
            gateway_live=self.plc.gateway_live,
            watchdog_tripped=self.plc.watchdog_tripped,
            drive_fault=self.unit.fault,
            drive_fault_cause=self.unit.fault_cause,
            drive_model=self.unit.model,
            drive_state=self.unit.state_text,
            drive_fault_code=self.unit.fault_code,
            hoist_target_m=self.plc.hoist_target_m,
            payload_id=self.rigging.carried,
            payload_pending=self.rigging.pending,
            payload_waiting_for=self.rigging.waiting_for,
            stalls=list(self.stalls),
            inputs=self.image.inputs,
            outputs=self.image.outputs,
            output_access=self.image.access.model_copy(),
            output_limits=self.limit_report.model_copy(deep=True),
            sensors=self.image.sensors,
            bridge=self.bridge.state() if self.bridge is not None else None,
        )
