"""The soft-PLC: plant, inverter, PLC program, operator and recorder around one process image.

Each tick (``config.step_s``, 1 ms) runs, in this order: the scenario's due actions, the
watchdog tripped for an owner of the outputs lost since the last tick (its connection
closed: ``sim_plant.output_owner``), one PLC scan over the gateway's latest outputs (limited
as the PLC and drive would, and reported: ``sim_plant.output_limits``), the outputs made
safe if that scan found their owner's heartbeat stale for the watchdog time, one drive step,
the hoist drive's rope speed for the step, one plant step (trolley and rope together, so the
swing sees the rope's motion), a waiting payload change (every 10 ms, once the crane is at
rest: `sim_plant.rigging`), and the publication of the new inputs and sensors into the image
(where the protocol servers read them), each plane's swing sensor and the rope encoder
sampled first (`sim_plant.swing_sensor`). The models themselves are built when the image is
next read (``ProcessImage.defer``): a reader sees the latest tick's, as if built after every
tick, and an idle crane polled every 20 ms builds them once in 20 ticks, not every tick.
Simulated time is the tick count times the step, never a sum of floats.

Two ways to run it:

- ``step(dt)`` advances synchronously by ``dt`` (stepping mode: tests drive it tick-exact
  and play the gateway by writing ``image.accept_outputs`` between calls);
- ``await run(clock)`` paces the ticks with a `sim_plant.clock` clock (real time for
  `crane-sim`, virtual for async tests) and yields to the event loop between batches so
  the protocol servers stay responsive.

Every travel axis of the profile (``profile.axis_names``: the trolley, a ``[bridge]``,
further ``[axes.<name>]``) is a `TravelAxis` in ``SoftPlc.axes``: its buttons, its drive,
stepped from its own outputs (``PlcLogic.scan``), and a plant for its vertical plane, stepped
with its drive's speed and the one rope speed of the hoist. The planes are simulated as
decoupled: for small angles the coupling terms between them are of second order in the
angles (products such as theta_trolley * theta_bridge and the angular speeds squared), so
each plane obeys its own double pendulum (eqs. (3)-(4)) exactly as the trolley's does. An
axis's plane has the payload as seen across the other axes (``gateway.payloads.plane_crane``:
the same hook, l_h, m1 and m2, the payload's extent in that plane as l_p). The rope is one
rope: every plant starts at the same length and gets the same rope speed every step, so
their l1 and l1' are the same numbers (the plants compute them identically). A one-axis
profile has the trolley alone and runs exactly the ticks it always ran.
"""

from __future__ import annotations

import asyncio
import logging
import math
from collections import deque
from collections.abc import Awaitable, Callable, Mapping, Sequence

from pydantic import BaseModel, ConfigDict

from gateway.physics.params import CraneParams
from gateway.plc.signal_names import TROLLEY, AxisName, SignalValues, spell
from gateway.plc.signals import AxisInputs, AxisSensors, PlantSensors, PlcInputs, PlcOutputs
from gateway.profiles import Profile
from sim_plant.clock import Clock
from sim_plant.commands import (
    AXIS_BUTTONS,
    PANEL_SWITCHES,
    AxisCommand,
    Command,
    DriveGainCommand,
    DriveHoldCommand,
    HoistCommand,
    PayloadCommand,
    SimpleCommand,
    SpeedReferenceCommand,
    SwingCommand,
    TargetCommand,
    axis_problem,
)
from sim_plant.config import SimConfig
from sim_plant.drive_models import DriveModel, make_drive
from sim_plant.hoist import HoistDrive
from sim_plant.log_limit import RateLimitedLog
from sim_plant.model_reuse import Reused
from sim_plant.output_limits import OutputLimitReport, OutputLimits
from sim_plant.plant import Plant, RopeEncoder
from sim_plant.plc_logic import AxisPanel, Direction, OperatorPanel, PlcLogic, axis_outputs
from sim_plant.process_image import OutputAccess, ProcessImage, map_values
from sim_plant.recorder import Recorder, Value
from sim_plant.rigging import Rigging
from sim_plant.scenario import Scenario
from sim_plant.swing_sensor import SwingSensor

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


class AxisDrive(BaseModel):
    """One travel axis's drive, as the operator sees it."""

    model_config = ConfigDict(extra="forbid")

    drive_fault: bool
    drive_fault_cause: bool
    drive_model: str  # its table's drive.model
    drive_state: str  # the drive's own state (a SINAMICS "S4 operation enabled")
    drive_fault_code: int  # the drive's fault number (SINAMICS F number, Delta error code)


class TravelAxis:
    """One travel axis: its buttons, its drive and its plane's plant."""

    def __init__(self, name: AxisName, plant: Plant, unit: DriveModel, swing: SwingSensor) -> None:
        self.name = name
        self.plant = plant
        self.unit = unit  # the drive model the PLC talks to
        self.swing = swing  # its plane's swing sensor (served where the map carries it)
        self.panel = AxisPanel()
        self._inputs = Reused(AxisInputs)
        self._sensors = Reused(AxisSensors)

    def state(self) -> AxisDrive:
        unit = self.unit
        return AxisDrive(
            drive_fault=unit.fault,
            drive_fault_cause=unit.fault_cause,
            drive_model=unit.model,
            drive_state=unit.state_text,
            drive_fault_code=unit.fault_code,
        )

    def inputs(self, status: dict[str, bool]) -> AxisInputs:
        """The axis's inputs: its buttons, its drive's ``status``, its motion."""
        panel, plant = self.panel, self.plant
        return self._inputs.build(
            forward=panel.forward,
            reverse=panel.reverse,
            speed_mps=plant.speed_mps,
            position_m=plant.position_m,
            drive_frequency_hz=self.unit.inverter.output_hz,
            go_to_target=panel.go_to_target,
            speed_reference=panel.speed_reference,
            target_position_m=panel.target_position_m,
            swing_angle_rad=self.swing.reading_rad,
            **status,
        )

    def sensors(self) -> AxisSensors:
        plant = self.plant
        # what the hook's and the DMP's x follow from: computed again only when one moved
        state = (plant.position_m, plant.rope_length_m, plant.theta1, plant.theta2, plant.params)
        return self._sensors.keyed(
            state,
            lambda: AxisSensors(
                theta1_rad=plant.theta1,
                theta2_rad=plant.theta2,
                hook_x_m=plant.hook_x_m,
                dmp_x_m=plant.dmp_x_m,
            ),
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
    drive_fault: bool  # the trolley's drive (every axis's: drives)
    drive_fault_cause: bool
    drive_model: str  # [simulator.drive] model
    drive_state: str  # the drive's own state (a SINAMICS "S4 operation enabled")
    drive_fault_code: int  # the drive's fault number (SINAMICS F number, Delta error code)
    hoist_target_m: float | None
    payload_id: int  # the payload on the hook, the one the PLC reports
    payload_pending: int | None  # a change waiting for the crane to come to rest
    payload_waiting_for: str | None  # what that change waits for
    stalls: list[tuple[float, float]]  # (simulated time s, how far behind ms), latest last
    # The process image by its map names (``gateway.plc.signal_names``: ``forward``,
    # ``trolley_speed_mps``, ``<axis>_forward`` ...), every axis of the crane included.
    inputs: SignalValues
    outputs: SignalValues  # as the gateway wrote them
    output_access: OutputAccess  # who owns the outputs, writes refused from others
    output_limits: OutputLimitReport  # writes the PLC had to limit, the latest one's values
    sensors: SignalValues
    drives: dict[AxisName, AxisDrive]  # every travel axis's drive, the trolley's first


Publisher = Callable[[], Awaitable[None]]


class SoftPlc:
    """The simulated PLC, drives and crane; see the module docstring for the tick.

    ``crane`` is the crane with payload 0 on its hook; ``other_payloads`` the same crane
    with each other payload it can carry, by id (``from_profile`` takes them from a
    profile's recipes). ``config.payload_id`` is the one hanging at the start.
    ``planes`` (each travel axis besides the trolley, in the profile's order, to its
    plane's crane for every payload id, 0 included) adds those axes, each configured by its
    own table (``config.axis(name)``); ``directions`` says how each axis's setpoint carries
    its direction (default: by the reverse bit); ``watchdog_bit``: the map carries the
    watchdog trip on a bit of its own, beside the drive-fault bit (``PlcLogic``).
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
        planes: Mapping[AxisName, Mapping[int, CraneParams]] | None = None,
        directions: Mapping[AxisName, Direction] | None = None,
        watchdog_bit: bool = False,
    ) -> None:
        self.config = config or SimConfig()
        self.image = image or ProcessImage()
        cranes = {0: crane, **(other_payloads or {})}
        self.rigging = Rigging(
            {TROLLEY: cranes, **(planes or {})},
            self.config.payload_id,
            self.config.payload_change_max_swing_deg,
        )
        rope = self.config.initial_rope_length_m
        self.axes: dict[AxisName, TravelAxis] = {
            name: TravelAxis(
                name,
                Plant(
                    self.rigging.crane_of(name),
                    rope,
                    0.0 if name == TROLLEY else self.config.axis(name).initial_position_m,
                ),
                make_drive(self.config, name),
                SwingSensor(self.config.swing_sensor, self.config.step_s, seed),
            )
            for seed, name in enumerate((TROLLEY, *(planes or {})), self.config.swing_sensor.seed)
        }
        if recorder is not None and recorder.axes != tuple(self.axes):
            raise ValueError(
                f"recorder: this crane's axes are {', '.join(self.axes)}: record them with "
                f"Recorder(path, axes={tuple(self.axes)!r})"
            )
        trolley = self.axes[TROLLEY]
        self.plant = trolley.plant  # the trolley's plane
        self.unit = trolley.unit  # the trolley's drive model
        self.drive = self.unit.inverter  # its ramp and motor
        self._planes = {name: axis.plant for name, axis in self.axes.items()}
        self._units = {name: axis.unit for name, axis in self.axes.items()}
        self.hoist = HoistDrive(
            self.config.hoist_speed_mps, self.config.hoist_accel_mps2, self.config.step_s
        )
        self.plc = PlcLogic(
            self.config.plc,
            self.config.step_s,
            {name: (directions or {}).get(name, "reverse_bit") for name in self.axes},
            watchdog_bit,
        )
        self.limits = OutputLimits(
            {name: self.config.drive_of(name).max_frequency_hz for name in self.axes}
        )
        self.limit_report = OutputLimitReport()
        self._log = RateLimitedLog(_logger)  # a gateway may write nonsense every cycle
        self._written: PlcOutputs | None = None  # the written outputs last limited
        self._applied = self.image.outputs
        self._owner_losses = self.image.ownership.losses
        self.panel = OperatorPanel(
            remote_enable=self.config.remote_enable,
            axes={name: axis.panel for name, axis in self.axes.items()},
        )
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
        self.stall_count = 0  # every episode since the start, those no longer kept too
        self.worst_stall_ms = 0.0
        self._stall_peak = 0.0
        self._inputs = Reused(PlcInputs)
        self._deferred_publish = self._publish  # one bound method, deferred every tick
        self._rope_reading = 0.0
        self._words: dict[int, int] = {}  # the input words last published
        self._sample()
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
        with a plane and a drive for each of its travel axes."""
        others = {p.id: p.crane for p in profile.all_payloads() if p.id != 0}
        planes = {
            axis: {p.id: p.crane for p in profile.all_payloads(axis)}
            for axis in profile.axis_names[1:]
        }
        directions = {axis: profile.axis(axis).inverter.direction for axis in profile.axis_names}
        plc = profile.plc
        watchdog_bit = plc is not None and "plc_watchdog_tripped" in plc.link_map.signals()
        return cls(
            profile.crane,
            config,
            image,
            scenario,
            recorder,
            other_payloads=others,
            planes=planes,
            directions=directions,
            watchdog_bit=watchdog_bit,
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
        range, a payload the crane does not have, a command for an axis the crane does not
        have); a payload change while the crane is not at rest is taken and waits
        (``rigging.pending``).
        """
        problem = axis_problem(command, tuple(self.axes))
        if problem is not None:
            raise ValueError(problem)
        # the image shows the command's effect after the next tick, as when it published
        # after every tick: what the latest tick left is published before anything changes
        self.image.publish_deferred()
        if isinstance(command, HoistCommand):
            self.crane.check_rope_length(command.length_m)
            self.plc.hoist_target_m = command.length_m
        elif isinstance(command, PayloadCommand):
            self.rigging.request(command.id)
            self.rigging.change_if_at_rest(self._planes, self.hoist_moving)
        elif isinstance(command, SpeedReferenceCommand):
            self.axes[command.axis].panel.speed_reference = command.fraction
        elif isinstance(command, TargetCommand):
            self.axes[command.axis].panel.target_position_m = command.position_m
        elif isinstance(command, DriveGainCommand):
            self.axes[command.axis].unit.inverter.speed_gain = command.gain
        elif isinstance(command, DriveHoldCommand):
            self.axes[command.axis].unit.inverter.hold_s = command.seconds
        elif isinstance(command, SwingCommand):
            self.axes[command.axis].plant.swing_first_mode(math.radians(command.deg))
        elif isinstance(command, AxisCommand):
            axis = self.axes[command.axis]
            if command.do in AXIS_BUTTONS:
                setattr(axis.panel, *AXIS_BUTTONS[command.do])
            else:  # drive_fault, drive_fault_clear
                axis.unit.inject_fault(command.do == "drive_fault")
        elif isinstance(command, SimpleCommand):
            if command.do == "end":
                self.finished = True
            else:  # reset is momentary: released after the next scan
                setattr(self.panel, *PANEL_SWITCHES[command.do])

    def _run_due_actions(self) -> None:
        now = self.time_s + 1e-9
        while self._next_action < len(self._actions) and self._actions[self._next_action].t <= now:
            self.apply(self._actions[self._next_action])
            self._next_action += 1

    def _tick(self) -> None:
        if self._next_action < len(self._actions):  # a scenario's steps still to come
            self._run_due_actions()
        if self.finished:
            return
        h = self.config.step_s
        self._trip_for_lost_owner()
        outputs = self._limited_outputs()
        commands = self.plc.scan(outputs, self.panel, self._units)
        self.panel.reset_pressed = False
        if self.plc.heartbeat_stale and self.image.ownership.expire():
            self.image.go_safe()  # the scan that found it stale has tripped the watchdog
        axes = self.axes.values()
        now = self.time_s
        for axis in axes:
            axis.unit.step(commands[axis.name], now, self.image)
        plant = self.plant
        # Without permission the hoist brakes on its ramp and waits (the target is kept).
        target = self.plc.hoist_target_m if self.plc.hoist_permitted(outputs) else None
        rope_speed = self.hoist.next_speed(plant.rope_length_m, plant.rope_speed_mps, target)
        for axis in axes:
            axis.plant.step(axis.unit.inverter.speed_mps, h, rope_speed)
        self.hoist_moving = plant.rope_speed_mps != 0.0
        if target is not None and self.hoist.arrived(
            plant.rope_length_m, plant.rope_speed_mps, target
        ):
            self.plc.hoist_target_m = None
        if self.rigging.pending is not None and self.ticks % self._payload_check_steps == 0:
            self.rigging.change_if_at_rest(self._planes, self.hoist_moving)
        self.ticks += 1
        self._sample()
        self.image.defer(self._deferred_publish)
        if self.recorder is not None and self.ticks % self._record_steps == 0:
            self.recorder.add(self._row())

    def _trip_for_lost_owner(self) -> None:
        """Trip the watchdog for an owner lost since the last scan (its connection closed,
        or it fell silent), before this scan: the scan then withholds run from every drive."""
        losses = self.image.ownership.losses
        if losses != self._owner_losses:
            self._owner_losses = losses
            self.plc.lose_gateway()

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

    def _sample(self) -> None:
        """What the tick's inputs carry from sensors with noise of their own: sampled every
        tick, published or not, so that their generators draw what they always drew."""
        for axis in self.axes.values():
            axis.swing.sample(axis.plant.theta1)
        self._rope_reading = self.encoder.read(self.plant.rope_length_m)

    def _publish(self) -> None:
        """The inputs and sensors as the latest tick left the crane, into the image: run
        when the image is next read (``ProcessImage.defer``), not after every tick; it
        reads only what ticks and ``apply`` change, and ``apply`` publishes first."""
        plc, panel = self.plc, self.panel
        words: dict[int, int] = {}  # drives' whole status words, served over the map's
        inputs = {
            name: axis.inputs(
                {
                    "drive_ready": plc.drive_ready(axis.unit),
                    "drive_fault": plc.collective_fault(axis.unit),
                }
                | axis.unit.publish(words)  # a drive with a status word of its own reports it
            )
            for name, axis in self.axes.items()
        }
        published = self._inputs.build(
            estop_ok=plc.estop_ok,
            hoist_moving=self.hoist_moving,
            remote_enable=panel.remote_enable,
            rope_length_m=self._rope_reading,
            plc_heartbeat=plc.heartbeat,
            payload_id=self.rigging.carried,
            fault_reset_request=panel.fault_reset_request,
            anti_sway_bypass=panel.anti_sway_bypass,
            settle_request=panel.settle_request,
            plc_watchdog_tripped=plc.watchdog_tripped,
            axes=inputs,
        )
        sensors = PlantSensors(
            sim_time_s=self.time_s,
            axes={name: axis.sensors() for name, axis in self.axes.items()},
        )
        if words != self._words:  # the same object while equal: a reader compares less
            self._words = words
        self.image.publish_plant(published, sensors, self._words)

    def _row(self) -> dict[str, Value]:
        """The recorder's row: the crane's columns and each axis's (``sim_plant.recorder``)."""
        out, inputs = self.image.outputs, self.image.inputs
        row: dict[str, Value] = {
            "t_s": self.time_s,
            "rope_length_m": self.plant.rope_length_m,
            "estop_ok": inputs.estop_ok,
            "remote_enable": inputs.remote_enable,
            "watchdog_tripped": self.plc.watchdog_tripped,
            "hoist_moving": inputs.hoist_moving,
            "settle_request": inputs.settle_request,
        }
        setpoints = self.plc.signed_setpoints_hz(out)
        for name, axis in self.axes.items():
            plane, written, own = axis.plant, axis_outputs(out, name), inputs.axes[name]
            columns: dict[str, Value] = {
                "setpoint_hz": setpoints[name],
                "drive_output_hz": axis.unit.inverter.output_hz,
                "speed_mps": plane.speed_mps,
                "position_m": plane.position_m,
                "theta1_rad": plane.theta1,
                "theta2_rad": plane.theta2,
                "hook_x_m": plane.hook_x_m,
                "dmp_x_m": plane.dmp_x_m,
                "gateway_run": written.run,
                "gateway_state": written.state,
                "forward": own.forward,
                "reverse": own.reverse,
                "drive_ready": own.drive_ready,
                "drive_fault": own.drive_fault,
                "swing_sensor_rad": axis.swing.reading_rad,
                "gateway_swing_estimate_deg": written.swing_estimate_deg,
            }
            row.update((spell(name, column), value) for column, value in columns.items())
        return row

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
                self.catch_up(due)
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
            self.flush_warnings()
            if self._flush is not None:
                await self._flush
            if self.recorder is not None:
                await self.recorder.flush_async()

    def flush_warnings(self) -> None:
        """Log the count of rate-limited warnings not yet reported (at the end of a run)."""
        self._log.flush()

    def catch_up(self, due: int) -> None:
        """Run the ticks up to tick number ``due``, at most ``_MAX_BATCH`` of them (the
        caller yields to the event loop and comes back for the rest), noting a stall when
        ``due`` is more than STALL_S ahead. The pacing step of ``run``, and of a driver
        that paces several soft-PLCs on one clock (`sim_plant.fleet`)."""
        behind_s = (due - self.ticks) * self.config.step_s
        if behind_s > STALL_S or self._stall_peak:  # on time: nothing to note, no call
            self._track_stall(behind_s)
        for _ in range(min(due - self.ticks, _MAX_BATCH)):
            self._tick()
            if self.finished:
                break

    def _track_stall(self, behind_s: float) -> None:
        """Record each episode of running behind by more than STALL_S, at its peak."""
        if behind_s > STALL_S:
            self._stall_peak = max(self._stall_peak, behind_s)
        elif self._stall_peak:
            self.stalls.append((self.time_s, self._stall_peak * 1e3))
            self.stall_count += 1
            self.worst_stall_ms = max(self.worst_stall_ms, self._stall_peak * 1e3)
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
            inputs=map_values(self.image.inputs, self.axes),
            outputs=map_values(self.image.outputs, self.axes),
            output_access=self.image.access.model_copy(),
            output_limits=self.limit_report.model_copy(deep=True),
            sensors=map_values(self.image.sensors, self.axes),
            drives={name: axis.state() for name, axis in self.axes.items()},
        )
