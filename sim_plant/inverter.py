"""The trolley's inverter: setpoint in Hz and a run bit in, motor speed out.

Signal path, each stage a separate effect a real drive shows:

1. dead time: the (setpoint, run) pair reaches the ramp-function generator ``dead_time_s``
   late (fieldbus and setpoint processing);
2. ramp-function generator: the output frequency moves toward the target (the setpoint when
   running, else 0) at no more than ``ramp_hz_per_s``; the quick stop (e-stop, drive fault)
   ramps to 0 at ``emergency_ramp_hz_per_s`` and bypasses the dead time (it is hardwired);
3. speed lag: the motor speed follows the output frequency with a first-order lag
   ``speed_lag_s`` (slip and inertia), discretised exactly for the ramp generator's output,
   which is linear within each step: the step response matches the analytic one.

A test injects a drive that does not do what it reports with ``speed_gain`` (1: as
commanded): the motor follows ``speed_gain`` times the output frequency. 1.2 is a drive
20 % faster than commanded (a gearbox or wheel that is not the profile's), -1 one wired
the wrong way round, 0 a trolley that does not move (a brake that did not open) while the
drive reports its frequency.

The output frequency is signed (sign = direction, as the drive reports it); the setpoint
is clamped to ``max_frequency_hz``. With the output at 0 Hz the lag's exponential tail is
cut off below ``STANDSTILL_HZ``: the holding brake closes and the trolley is at rest, so
speed and position stop changing and read exactly 0 speed, as a real drive reports. A
fault (injected, standing for any trip of the real drive) is latched: it stays until its
cause is gone and a fault-reset edge arrives.
"""

from __future__ import annotations

import math
from collections import deque

from sim_plant.config import DriveConfig

# 1e-5 Hz is 0.06 um/s: the step to rest moves the load by far less than 1e-5 deg.
STANDSTILL_HZ = 1e-5


class Inverter:
    """One drive; call ``step`` once per plant step."""

    def __init__(self, config: DriveConfig, step_s: float) -> None:
        self.config = config
        self.step_s = step_s
        delay = round(config.dead_time_s / step_s)
        self._pipeline: deque[tuple[float, bool]] = deque([(0.0, False)] * delay)
        self._ramp = config.ramp_hz_per_s * step_s
        self._emergency_ramp = config.emergency_ramp_hz_per_s * step_s
        lag = config.speed_lag_s
        self._decay = math.exp(-step_s / lag) if lag > 0 else 0.0
        self._lag_over_step = lag / step_s
        self.output_hz = 0.0
        self.motor_hz = 0.0
        self.fault = False
        self.fault_cause = False
        self.speed_gain = 1.0
        self.hold_s = 0.0  # the ramp output stays frozen this much longer (a held drive)

    @property
    def speed_mps(self) -> float:
        """Trolley speed the motor drives, signed."""
        return self.motor_hz / self.config.hz_per_mps

    @property
    def ready(self) -> bool:
        return not self.fault

    def inject_fault(self, active: bool) -> None:
        """Set or clear the fault's cause; setting it trips the drive at once."""
        self.fault_cause = active
        if active:
            self.fault = True

    def reset_fault(self) -> None:
        """Fault acknowledge: clears the latched fault only if its cause is gone."""
        if not self.fault_cause:
            self.fault = False

    def step(self, setpoint_hz: float, run: bool, quick_stop: bool, hold: bool = False) -> None:
        """Advance one step with a signed setpoint (sign = direction) and the run bit;
        ``hold`` freezes the ramp generator's output (a SINAMICS STW1 bit 5 low)."""
        limit = self.config.max_frequency_hz
        command = (max(-limit, min(limit, setpoint_hz)), run)
        if self._pipeline:
            self._pipeline.append(command)
            command = self._pipeline.popleft()
        if self.hold_s > 0.0:
            self.hold_s = max(0.0, self.hold_s - self.step_s)
            hold = True
        if quick_stop or self.fault:
            target, rate = 0.0, self._emergency_ramp
        elif hold:
            target, rate = self.output_hz, 0.0
        else:
            target, rate = (command[0] if command[1] else 0.0), self._ramp
        previous = self.output_hz
        delta = target - previous
        self.output_hz = target if abs(delta) <= rate else previous + math.copysign(rate, delta)
        # Exact solution of tau y' = u - y for u linear from `before` to `after`.
        before, after = previous * self.speed_gain, self.output_hz * self.speed_gain
        drift = (after - before) * self._lag_over_step
        self.motor_hz = after - drift + (self.motor_hz - before + drift) * self._decay
        if self.output_hz == 0.0 and abs(self.motor_hz) < STANDSTILL_HZ:
            self.motor_hz = 0.0
