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
- **Drive fault.** The drive stops with its emergency ramp and latches the fault; a reset
  edge clears it once its cause is gone.
- **Collective status.** ``drive_fault`` (status bit 4) is the PLC's collective trolley fault:
  a drive fault or a watchdog trip, both acknowledged by the gateway's fault reset.
  ``drive_ready`` means the drive would run if commanded: no fault, no trip, e-stop healthy.
- **Remote enable.** With the selector on local (``remote_enable`` off) the PLC ignores the
  gateway's run bit; the drive ramps down normally.
- **Run interlock.** The gateway's run bit reaches the drive only while the PLC permits it
  (e-stop healthy, no fault or trip, remote enabled, gateway live), and after every loss of
  permission only once run has been seen low: resetting a fault never restarts a trolley.
- **Hoist.** A hoist move runs while the e-stop is healthy and the gateway's hoist-inhibit
  bit is off; while inhibited it brakes on the hoist's ramp and waits.
- **PLC heartbeat** increments (mod 2^16) every ``heartbeat_period_s``.

A two-axis crane (a ``[bridge]`` profile) has a second drive, the bridge's. The e-stop, the
remote selector, the watchdog, the operator's reset and the hoist are the crane's and stay
shared: an e-stop or a watchdog trip stops both drives. Each drive has its own run
interlock and fault, and takes its own run, setpoint and reverse from its axis's outputs
(``gateway.axes``: ``bridge_run`` ...); a drive fault stops and reports its own axis only
(its collective fault is its drive's fault or the shared watchdog trip). Either axis's
fault-reset edge acknowledges the watchdog and that axis's drive; the operator's reset
acknowledges both. ``scan`` runs the shared part and the trolley, ``scan_bridge`` (after
it, in the same tick) the bridge.

**Direction** is applied in one place for every axis (``signed_setpoint``), read the one
way the axis's inverter table says the gateway sends it: ``direction = "reverse_bit"``, a
magnitude beside the reverse bit; ``"signed"``, the setpoint's own sign (the bit ignored).
A PLC program is written for one of the two; reading both would reverse twice a gateway
that sent both, and drive the trolley the wrong way.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal, NamedTuple, Protocol

from gateway.axes import AxisOutputs

from gateway.plc.signals import PlcOutputs
from sim_plant.config import PlcLogicConfig


@dataclass
class OperatorPanel:
    """The pendant and control-desk inputs as the PLC reads them (level signals)."""

    forward: bool = False
    reverse: bool = False
    estop_pressed: bool = False
    remote_enable: bool = True
    reset_pressed: bool = False
    # the pendant's gateway controls, passed through to the gateway as they are
    fault_reset_request: bool = False
    anti_sway_bypass: bool = False
    go_to_target: bool = False
    speed_reference: float = 0.0  # fraction of v_max, 0 = full
    target_position_m: float = 0.0
    # the bridge's buttons on a two-axis crane (the trolley's above, prefixed)
    bridge_forward: bool = False
    bridge_reverse: bool = False
    bridge_go_to_target: bool = False
    bridge_speed_reference: float = 0.0
    bridge_target_position_m: float = 0.0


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
    """One PLC program instance; ``scan`` (and ``scan_bridge``) run once per plant step."""

    def __init__(
        self,
        config: PlcLogicConfig,
        step_s: float,
        direction: Direction = "reverse_bit",
        bridge_direction: Direction = "reverse_bit",
    ) -> None:
        """``direction``, ``bridge_direction``: how each axis's setpoint carries its
        direction (the profile's ``[inverter]`` / ``[bridge.inverter]`` ``direction``)."""
        self.config = config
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
        self._trolley = AxisInterlock(direction)
        self._bridge = AxisInterlock(bridge_direction)
        self._previous_operator_reset = False
        self._operator_reset = False  # this scan's rising edge of the operator's reset
        self._remote_enable = False  # the selector as this scan read it

    @property
    def estop_ok(self) -> bool:
        return not self.estop_latched

    @property
    def gateway_live(self) -> bool:
        return self._armed and self._stale_steps < self._watchdog_steps

    def drive_ready(self, drive: DriveStatus) -> bool:
        """Status bit 3: the drive would run if commanded."""
        return drive.ready and self.estop_ok and not self.watchdog_tripped

    def collective_fault(self, drive: DriveStatus) -> bool:
        """Status bit 4: a drive fault or a watchdog trip, either awaiting a reset."""
        return drive.fault or self.watchdog_tripped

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

    def signed_setpoints_hz(self, outputs: PlcOutputs) -> tuple[float, float]:
        """The trolley's and the bridge's setpoints with their direction, as the drives get
        them while run (the recorder's view of what the gateway asked)."""
        return (
            signed_setpoint(
                outputs.frequency_setpoint_hz, outputs.reverse, self._trolley.direction
            ),
            signed_setpoint(
                outputs.bridge_frequency_setpoint_hz, outputs.bridge_reverse, self._bridge.direction
            ),
        )

    def _acknowledge(self, drive: DriveStatus) -> None:
        self.watchdog_tripped = False
        drive.reset_fault()

    def scan(self, outputs: PlcOutputs, panel: OperatorPanel, drive: DriveStatus) -> DriveCommand:
        """One PLC scan: supervision, resets and the drive command."""
        self._scans += 1
        if self._scans % self._heartbeat_steps == 0:
            self.heartbeat = (self.heartbeat + 1) & 0xFFFF
        self._watch(outputs.heartbeat)

        if panel.estop_pressed and not self.estop_latched:
            self.estop_latched = True
            self.hoist_target_m = None
        operator_reset = panel.reset_pressed and not self._previous_operator_reset
        self._operator_reset = operator_reset
        self._previous_operator_reset = panel.reset_pressed
        gateway_reset = self._trolley.reset_edge(outputs.fault_reset)
        if operator_reset and not panel.estop_pressed:
            self.estop_latched = False
        if operator_reset or gateway_reset:
            self._acknowledge(drive)
        self._remote_enable = panel.remote_enable
        return self._trolley.command(
            self._permitted(drive),
            outputs.run,
            outputs.frequency_setpoint_hz,
            outputs.reverse,
            self.estop_latched,
        )

    def scan_bridge(self, outputs: AxisOutputs, drive: DriveStatus) -> DriveCommand:
        """The bridge drive's command in the same scan, after ``scan`` (which ran the shared
        supervision): its reset edge, its interlock, its run, setpoint and reverse."""
        if self._bridge.reset_edge(outputs.fault_reset) or self._operator_reset:
            self._acknowledge(drive)
        return self._bridge.command(
            self._permitted(drive),
            outputs.run,
            outputs.frequency_setpoint_hz,
            outputs.reverse,
            self.estop_latched,
        )

    def _permitted(self, drive: DriveStatus) -> bool:
        """Whether the gateway may run ``drive`` this scan."""
        return (
            self.estop_ok
            and not self.watchdog_tripped
            and not drive.fault
            and self._remote_enable
            and self.gateway_live
        )

    def hoist_permitted(self, outputs: PlcOutputs) -> bool:
        return self.estop_ok and not outputs.hoist_inhibit
