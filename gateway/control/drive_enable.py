"""A start that waits for the drive: the profile's time zero is held until "operation enabled".

A drive with a state machine (SINAMICS: ON, then magnetisation and the holding brake's
opening time before ZSW1 bit 2) does not follow a setpoint the moment run goes out. Had the
shaped profile begun with the press, its first pulse would be cut short by the enable delay
and the swing it leaves would no longer cancel. So where the PLC map carries
``drive_enabled``, a start sets run with setpoint 0 and the profile begins at the first cycle
the drive reports "operation enabled"; no answer within ``drive_enable_timeout_s`` latches
DRIVE_ENABLE_TIMEOUT (7), and a drive that leaves "operation enabled" during a move (the PLC
withdrew ON, an OFF2/OFF3) latches DRIVE_DISABLED (8). Maps without the signal leave it
True (`gateway.plc.signals.PlcInputs`), and the gate then never holds anything.

Pure, like the supervisor that owns it: the cycle's time comes in as an argument.
"""

from __future__ import annotations

from gateway.codes import FaultCode
from gateway.plc.signal_names import TROLLEY, AxisName, spell
from gateway.profiles import Profile


def map_carries_drive_enabled(profile: Profile, axis: AxisName = TROLLEY) -> bool:
    """Whether the profile's PLC map reads ``axis``'s ``drive_enabled`` (either transport)."""
    plc = profile.plc
    signal = spell(axis, "drive_enabled")
    return plc is not None and signal in plc.link_map.signals()


class DriveEnableGate:
    """Holds one start (its target speed and rope length) until the drive is enabled."""

    def __init__(self, profile: Profile, axis: AxisName = TROLLEY) -> None:
        self.carried = map_carries_drive_enabled(profile, axis)
        self.timeout_s = profile.control.drive_enable_timeout_s
        self._since: float | None = None
        self._start: tuple[float, float] | None = None  # (target speed, rope length)
        self.waited_s = 0.0  # how long the last start waited (telemetry, tests)

    @property
    def waiting(self) -> bool:
        return self._since is not None

    def must_wait(self, enabled: bool) -> bool:
        """Whether a start due now must wait for the drive (run on, setpoint 0)."""
        return self.carried and not enabled

    def start_at_once(self) -> None:
        """A start that need not wait: it waited 0 s."""
        self.waited_s = 0.0

    def hold(self, now: float, speed: float, rope_m: float) -> None:
        """Hold a start (its target speed and rope length) until the drive is enabled."""
        self.waited_s = 0.0
        self._since, self._start = now, (speed, rope_m)

    def release(self, now: float) -> tuple[float, float]:
        """The held start's (speed, rope length): the drive reports enabled now."""
        since, start = self._since, self._start
        if since is None or start is None:
            raise RuntimeError("no start is held")
        self.waited_s = now - since
        self.cancel()
        return start

    def cancel(self) -> None:
        """Give the held start up (released button, stop, fault): nothing moved yet."""
        self._since, self._start = None, None

    def fault(self, now: float, moving: bool, enabled: bool) -> FaultCode:
        """DRIVE_ENABLE_TIMEOUT for a start waiting too long, DRIVE_DISABLED for a drive
        that left "operation enabled" during a move, else NONE."""
        if self._since is not None:
            late = now - self._since > self.timeout_s
            return FaultCode.DRIVE_ENABLE_TIMEOUT if late else FaultCode.NONE
        if self.carried and moving and not enabled:
            return FaultCode.DRIVE_DISABLED
        return FaultCode.NONE
