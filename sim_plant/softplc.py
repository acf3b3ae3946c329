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
"""

from __future__ import annotations

import asyncio
import logging
from collections import deque
from collections.abc import Awaitable, Callable, Mapping, Sequence
from typing import Literal

from pydantic import BaseModel, ConfigDict

from gateway.physics.params import CraneParams
from gateway.plc.signals import PlantSensors, PlcInputs, PlcOutputs
from gateway.profiles import Profile
from sim_plant.clock import Clock
from sim_plant.commands import (
    Command,
    HoistCommand,
    PayloadCommand,
    SpeedReferenceCommand,
    TargetCommand,
)
from sim_plant.config import SimConfig
from sim_plant.drive_models import make_drive
from sim_plant.hoist import HoistDrive
from sim_plant.log_limit import RateLimitedLog
from sim_plant.output_limits import OutputLimitReport, OutputLimits
from sim_plant.plant import Plant, RopeEncoder
from sim_plant.plc_logic import OperatorPanel, PlcLogic
from sim_plant.process_image import OutputAccess, ProcessImage
from sim_plant.recorder import Recorder, RecordRow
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


Publisher = Callable[[], Awaitable[None]]


class SoftPlc:
    """The simulated PLC, drive and crane; see the module docstring for the tick.

    ``crane`` is the crane with payload 0 on its hook; ``other_payloads`` the same crane
    with each other payload it can carry, by id (``from_profile`` takes them from a
    profile's recipes). ``config.payload_id`` is the one hanging at the start.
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
        direction: Literal["reverse_bit", "signed"] = "reverse_bit",
    ) -> None:
        self.config = config or SimConfig()
        self.image = image or ProcessImage()
        cranes = {0: crane, **(other_payloads or {})}
        self.rigging = Rigging(
            cranes, self.config.payload_id, self.config.payload_change_max_swing_deg
        )
        self.plant = Plant(self.rigging.crane, self.config.initial_rope_length_m)
        self.unit = make_drive(self.config)  # the drive model the PLC talks to
        self.drive = self.unit.inverter  # its ramp and motor
        self.hoist = HoistDrive(
            self.config.hoist_speed_mps, self.config.hoist_accel_mps2, self.config.step_s
        )
        self.plc = PlcLogic(self.config.plc, self.config.step_s, direction)
        self.limits = OutputLimits(self.config.drive.max_frequency_hz)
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
        """The soft-PLC of a profile's crane, able to carry every payload the profile lists."""
        others = {p.id: p.crane for p in profile.all_payloads() if p.id != 0}
        return cls(
            profile.crane,
            config,
            image,
            scenario,
            recorder,
            other_payloads=others,
            direction=profile.inverter.direction,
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
        range, a payload the crane does not have); a payload change while the crane is not
        at rest is taken and waits (``rigging.pending``).
        """
        if isinstance(command, HoistCommand):
            self.crane.check_rope_length(command.length_m)
            self.plc.hoist_target_m = command.length_m
            return
        if isinstance(command, PayloadCommand):
            self.rigging.request(command.id)
            self.rigging.change_if_at_rest(self.plant, self.hoist_moving)
            return
        panel = self.panel
        if isinstance(command, SpeedReferenceCommand):
            panel.speed_reference = command.fraction
            return
        if isinstance(command, TargetCommand):
            panel.target_position_m = command.position_m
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
        self.panel.reset_pressed = False
        self.unit.step(command, self.time_s, self.image)
        plant = self.plant
        # Without permission the hoist brakes on its ramp and waits (the target is kept).
        target = self.plc.hoist_target_m if self.plc.hoist_permitted(outputs) else None
        rope_speed = self.hoist.next_speed(plant.rope_length_m, plant.rope_speed_mps, target)
        plant.step(self.drive.speed_mps, h, rope_speed)
        self.hoist_moving = plant.rope_speed_mps != 0.0
        if target is not None and self.hoist.arrived(
            plant.rope_length_m, plant.rope_speed_mps, target
        ):
            self.plc.hoist_target_m = None
        if self.rigging.pending is not None and self.ticks % self._payload_check_steps == 0:
            self.rigging.change_if_at_rest(self.plant, self.hoist_moving)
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
            if limited:
                self.limit_report.limited_writes += 1
                self.limit_report.last = limited
                self._log.warning(
                    "limited the gateway's outputs as the drive and PLC would: %s",
                    ", ".join(f"{v.signal} {v.written} -> {v.applied}" for v in limited),
                )
        return self._applied

    def _publish(self) -> None:
        plant, unit, plc, panel = self.plant, self.unit, self.plc, self.panel
        drive_status = {
            "drive_ready": plc.drive_ready(unit),
            "drive_fault": plc.collective_fault(unit),
        } | unit.publish(self.image)  # a drive with a status word of its own reports it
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
        )
        self.image.sensors = PlantSensors(
            theta1_rad=plant.theta1,
            theta2_rad=plant.theta2,
            hook_x_m=plant.hook_x_m,
            dmp_x_m=plant.dmp_x_m,
            sim_time_s=self.time_s,
        )

    def _row(self) -> RecordRow:
        plant, out, inputs = self.plant, self.image.outputs, self.image.inputs
        return RecordRow(
            t_s=self.time_s,
            setpoint_hz=self.plc.signed_setpoint_hz(out),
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
        )
