"""The soft-PLC program: e-stop, remote enable, heartbeat, watchdog and the run interlock.

Rules (the gateway's supervisor relies on them; the README's simulator section repeats them):

- **E-stop.** Pressing it drops ``estop_ok`` at once, quick-stops the drive with its emergency
  ramp and cancels a hoist move. It is latched: releasing the button does not restore
  ``estop_ok``; the operator's reset pushbutton does, once the button is released. The
  gateway's fault-reset bit cannot reset an e-stop (a person who can see the crane must).
- **Watchdog.** The gateway counts as live while its heartbeat changed within ``watchdog_s``
  (200 ms). It is armed by the first change; once armed, 200 ms without a change trips it:
  the PLC withdraws run, so the drive stops with its *normal* ramp, and the trip is latched
  until a rising edge of the gateway's fault-reset bit (or the operator's reset). Before the
  first heartbeat change (no gateway yet) the drive simply does not follow the gateway.
  The same count ends the outputs' ownership (`sim_plant.output_owner`): the silent
  owner loses them and they go safe; an owner's closed connection trips the watchdog at
  once (``lose_gateway``), without waiting out the 200 ms.
- **Drive fault.** The drive stops with its emergency ramp and latches the fault; a reset
  edge clears it once its cause is gone.
- **Collective status.** ``drive_fault`` (status bit 4) is the PLC's collective trolley fault:
  a drive fault or a watchdog trip, both acknowledged by the gateway's fault reset. A map
  that carries the watchdog-trip bit (``plc_watchdog_tripped``, status bit 11 in the bundled
  Modbus maps) gets the trip there and the drive's own fault alone in ``drive_fault``, so
  the gateway can name the cause.
  ``drive_ready`` means the drive would run if commanded: no fault, no trip, e-stop healthy.
- **Remote enable.** With the selector on local (``remote_enable`` off) the PLC ignores the
  gateway's run bit; the drive ramps down normally.
- **Run interlock.** The gateway's run bit reaches the drive only while the PLC permits it
  (e-stop healthy, no fault or trip, remote enabled, gateway live), and after every loss of
  permission only once run has been seen low: resetting a fault never restarts a trolley.
- **Hoist.** A hoist move runs while the e-stop is healthy and the gateway's hoist-inhibit
  bit is off; while inhibited it brakes on the hoist's ramp and waits.
- **PLC heartbeat** increments (mod 2^16) every ``heartbeat_period_s``.

Every travel axis (the profile's ``axis_names``: the trolley, a ``[bridge]``, further
``[axes.<name>]``) has a drive of its own. The e-stop, the remote selector, the watchdog,
the operator's reset and the hoist are the crane's and stay shared: an e-stop or a
watchdog trip stops every drive. Each drive has its own run interlock and fault, and takes
its own run, setpoint and reverse from its axis's outputs (``PlcOutputs.axes``); a drive
fault stops and reports its own axis only (its collective fault is its drive's fault or
the shared watchdog trip). An axis's fault-reset edge acknowledges the watchdog and that
axis's drive; the operator's reset acknowledges every drive. ``scan`` runs the shared part
and then each axis in the profile's order, in the same scan.

**Direction** is applied in one place for every axis (``signed_setpoint``), read the one
way the axis's inverter table says the gateway sends it: ``direction = "reverse_bit"``, a
magnitude beside the reverse bit; ``"signed"``, the setpoint's own sign (the bit ignored).
A PLC program is written for one of the two; reading both would reverse twice a gateway
that sent both, and drive the trolley the wrong way.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Literal, NamedTuple, Protocol

from gateway.plc.signal_names import AxisName
from gateway.plc.signals import AxisOutputs, PlcOutputs
from sim_plant.config import PlcLogicConfig


@dataclass
class AxisPanel:
    """One travel axis's buttons and pendant values, passed to the gateway as they are."""

    forward: bool = False
    reverse: bool = False
    go_to_target: bool = False
    speed_reference: float = 0.0  # fraction of v_max, 0 = full
    target_position_m: float = 0.0


@dataclass
class OperatorPanel:
    """The pendant and control-desk inputs as the PLC reads them (level signals): the
    crane's own, and each travel axis's under ``axes``."""

    estop_pressed: bool = False
    remote_enable: bool = True
    reset_pressed: bool = False
    # the pendant's gateway controls, passed through to the gateway as they are
    fault_reset_request: bool = False
    anti_sway_bypass: bool = False
    settle_request: bool = False
    axes: dict[AxisName, AxisPanel] = field(default_factory=dict)


class DriveStatus(Protocol):
    """What the program reads from and does to the drive (`sim_plant.drive_models`)."""

    @property
    def fault(self) -> bool: ...

    @property
    def ready(self) -> bool: ...

    def reset_fault(self) -> None: ...


class DriveCommand(NamedTuple):
    """What the PLC sends the drive this scan; the setpoint is signed (sign = direction)."""

    setpoint_hz: float
    run: bool
    quick_stop: bool


Direction = Literal["reverse_bit", "signed"]


def axis_outputs(outputs: PlcOutputs, axis: AxisName) -> AxisOutputs:
    """``axis``'s outputs as written; all-zero for an axis the gateway has not written."""
    return outputs.axes.get(axis, _UNWRITTEN)


_UNWRITTEN = AxisOutputs()  # read only


def signed_setpoint(setpoint_hz: float, reverse: bool, direction: Direction) -> float:
    """The setpoint the PLC passes its drive, its sign the direction (see the module)."""
    if direction == "signed":
        return setpoint_hz
    magnitude = abs(setpoint_hz)
    return -magnitude if reverse else magnitude


class AxisInterlock:
    """One drive's part of the program: its fault-reset edge and its run interlock."""

    def __init__(self, direction: Direction) -> None:
        self.direction: Direction = direction
        self._run_released = False
        self._previous_reset = False

    def reset_edge(self, fault_reset: bool) -> bool:
        edge = fault_reset and not self._previous_reset
        self._previous_reset = fault_reset
        return edge

    def command(
        self, permitted: bool, run: bool, setpoint_hz: float, reverse: bool, quick_stop: bool
    ) -> DriveCommand:
        """The drive's command: run only if permitted and run was low since permission came."""
        if not permitted:
            self._run_released = False
        elif not run:
            self._run_released = True
        run = permitted and self._run_released and run
        setpoint = setpoint_hz if run else 0.0
        return DriveCommand(signed_setpoint(setpoint, reverse, self.direction), run, quick_stop)


class PlcLogic:
    """One PLC program instance; ``scan`` runs once per plant step."""

    def __init__(
        self,
        config: PlcLogicConfig,
        step_s: float,
        directions: Mapping[AxisName, Direction] | None = None,
        watchdog_bit: bool = False,
    ) -> None:
        """``directions``: every travel axis, in the profile's order, with how its setpoint
        carries its direction (the axis's inverter table's ``direction``; default: the
        trolley alone, by its reverse bit); ``watchdog_bit``: the map carries the trip on a
        bit of its own (``collective_fault`` then leaves it out)."""
        self.config = config
        self.watchdog_bit = watchdog_bit
        self._watchdog_steps = round(config.watchdog_s / step_s)
        self._heartbeat_steps = max(1, round(config.heartbeat_period_s / step_s))
        self._scans = 0
        self.heartbeat = 0
        self.estop_latched = False
        self.watchdog_tripped = False
        self.hoist_target_m: float | None = None
        self._last_gateway_heartbeat: int | None = None
        self._stale_steps = 0
        self._armed = False
        self._axes = {
            axis: AxisInterlock(direction)
            for axis, direction in (directions or {"trolley": "reverse_bit"}).items()
        }
        self._previous_operator_reset = False

    @property
    def estop_ok(self) -> bool:
        return not self.estop_latched

    @property
    def gateway_live(self) -> bool:
        return self._armed and self._stale_steps < self._watchdog_steps

    @property
    def heartbeat_stale(self) -> bool:
        """The gateway's heartbeat has not changed for the watchdog time (armed or not)."""
        return self._stale_steps >= self._watchdog_steps

    def lose_gateway(self) -> None:
        """The outputs' owner has gone: a live gateway's loss trips the watchdog now."""
        if self.gateway_live:
            self.watchdog_tripped = True
        self._armed = False

    def drive_ready(self, drive: DriveStatus) -> bool:
        """Status bit 3: the drive would run if commanded."""
        return drive.ready and self.estop_ok and not self.watchdog_tripped

    def collective_fault(self, drive: DriveStatus) -> bool:
        """Status bit 4: a drive fault or a watchdog trip, either awaiting a reset (the
        drive's fault alone where the trip has a bit of its own)."""
        return drive.fault or (self.watchdog_tripped and not self.watchdog_bit)

    def _watch(self, heartbeat: int) -> None:
        if heartbeat != self._last_gateway_heartbeat:
            if self._last_gateway_heartbeat is not None:
                self._armed = True
            self._last_gateway_heartbeat = heartbeat
            self._stale_steps = 0
            return
        self._stale_steps += 1
        if self._armed and self._stale_steps >= self._watchdog_steps:
            self.watchdog_tripped = True
            self._armed = False

    def signed_setpoints_hz(self, outputs: PlcOutputs) -> dict[AxisName, float]:
        """Every axis's setpoint with its direction, as its drive gets it while run (the
        recorder's view of what the gateway asked)."""
        return {
            axis: signed_setpoint(own.frequency_setpoint_hz, own.reverse, interlock.direction)
            for axis, interlock in self._axes.items()
            for own in (axis_outputs(outputs, axis),)
        }

    def _acknowledge(self, drive: DriveStatus) -> None:
        self.watchdog_tripped = False
        drive.reset_fault()

    def scan(
        self, outputs: PlcOutputs, panel: OperatorPanel, drives: Mapping[AxisName, DriveStatus]
    ) -> dict[AxisName, DriveCommand]:
        """One PLC scan: supervision, then each axis's resets and drive command."""
        self._scans += 1
        if self._scans % self._heartbeat_steps == 0:
            self.heartbeat = (self.heartbeat + 1) & 0xFFFF
        self._watch(outputs.heartbeat)

        if panel.estop_pressed and not self.estop_latched:
            self.estop_latched = True
            self.hoist_target_m = None
        operator_reset = panel.reset_pressed and not self._previous_operator_reset
        self._previous_operator_reset = panel.reset_pressed
        if operator_reset and not panel.estop_pressed:
            self.estop_latched = False
        commands = {}
        for axis, interlock in self._axes.items():
            own, drive = axis_outputs(outputs, axis), drives[axis]
            if interlock.reset_edge(own.fault_reset) or operator_reset:
                self._acknowledge(drive)
            commands[axis] = interlock.command(
                self._permitted(drive, panel.remote_enable),
                own.run,
                own.frequency_setpoint_hz,
                own.reverse,
                self.estop_latched,
            )
        return commands

    def _permitted(self, drive: DriveStatus, remote_enable: bool) -> bool:
        """Whether the gateway may run ``drive`` this scan."""
        return (
            self.estop_ok
            and not self.watchdog_tripped
            and not drive.fault
            and remote_enable
            and self.gateway_live
        )

    def hoist_permitted(self, outputs: PlcOutputs) -> bool:
        return self.estop_ok and not outputs.hoist_inhibit
