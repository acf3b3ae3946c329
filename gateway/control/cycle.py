"""The fixed-rate control cycle: read inputs -> supervisor -> scaling -> write outputs.

Whether the link is lost is the link's verdict (``PlcLink.lost``, by time, see
``gateway.plc.link_health``), taken once per cycle after the read. Until then a failed read
reuses the inputs of the last one that succeeded, so the cycle keeps running on schedule
and the setpoint stays a function of time; once the link is lost the supervisor gets "no
inputs" and latches LINK_LOST. The outputs are written every cycle whatever happened, so
the safe outputs of a fault (run off, setpoint 0, state FAULT, the code) reach the PLC in
the cycle that latched it and every cycle after, for as long as writes get through. Outputs
that do not fit the PLC's registers latch INTERNAL and the safe outputs go instead.

Each change of the code written to the PLC is logged once; problems that recur every cycle
(outputs that do not encode, a bug in a link) are logged through ``RateLimitedLog``.

Deadlines are computed from the start time (start + k * cycle), never by sleeping a fixed
period, so the cycle does not drift; ``gateway.clock`` says how a deadline is waited for
(a timer fd the event loop waits on with the PLC link's sockets). Lateness against the
schedule and overruns are measured every cycle, never assumed. Time is read from the
``clock`` given (the real one unless a test passes a virtual one), so the same loop runs
against a simulated plant in virtual time.

A cycle that was not scheduled (a host stall, SIGSTOP) for longer than the PLC's watchdog
time (``plc_watchdog_s``) has let the gateway's heartbeat stand still long enough for the
PLC to trip, and the PLC reports that trip as a drive fault. So the gap since the last
write is checked after every read and before every write, and one longer than the
watchdog latches CYCLE_STALLED before the reading that shows the trip is decided on: the
first cause of the cascade is the one latched. The gap is measured from the last write,
and only when that one got through: behind a write that failed the PLC was not fed by the
gateway anyway, and the link's verdict (``link_loss_s``) is the cause there, so it is the
cycle's scheduling alone that is judged here. The loop ends when the supervisor has
``ended`` (the API process died and every axis is at rest).
"""

from __future__ import annotations

import logging
import math
import threading

from gateway.clock import MONOTONIC, Clock
from gateway.codes import FAULT_TEXT, FaultCode, GatewayState
from gateway.control.metrics import CycleMetrics
from gateway.control.rate_log import RateLimitedLog
from gateway.control.supervisor import AxisStatus, Supervisor
from gateway.control.telemetry import AxisSample, TelemetryBuffer, make_sample
from gateway.plc.link import LinkError, PlcLink
from gateway.plc.signals import (
    AxisInputs,
    AxisOutputs,
    AxisSensors,
    PlantSensors,
    PlcInputs,
    PlcOutputs,
)

SENSOR_PERIOD_CYCLES = 5  # evaluation sensors are read every 5th cycle, after the write


log = logging.getLogger(__name__)


def phase_aligned(now: float, cycle_s: float, phase: float) -> float:
    """The first instant at or after ``now`` that lies ``phase`` of a period into one on
    the clock's own grid: every process on the host reads one monotonic clock, so cycles
    given phases 0, 1/N, 2/N, ... of the same period never run at the same instant."""
    offset = phase * cycle_s
    aligned = math.floor((now - offset) / cycle_s) * cycle_s + offset
    return aligned if aligned >= now else aligned + cycle_s


class ControlLoop:
    """Runs the supervisor against a PLC link at a fixed rate until ``stop`` is set."""

    def __init__(
        self,
        link: PlcLink,
        supervisor: Supervisor,
        lock: threading.Lock,
        cycle_s: float,
        telemetry: TelemetryBuffer,
        metrics: CycleMetrics,
        clock: Clock = MONOTONIC,
        phase: float | None = None,
    ) -> None:
        self.link = link
        self.clock = clock
        self.phase = phase
        self._supervisor = supervisor
        self._lock = lock
        self.cycle_s = cycle_s
        self.telemetry = telemetry
        self.metrics = metrics
        link.on_answer = metrics.request_latency.observe
        self.cycles = 0
        self.late_cycles = 0
        self.missed_slots = 0
        self.started_at = 0.0
        self._sensors: PlantSensors | None = None
        self._last_inputs: PlcInputs | None = None
        self._codes: dict[str, FaultCode] = {}  # per axis, the code last written (log once)
        self._reconnects = 0  # the link's count at the last cycle (metrics count on from it)
        self._written_at: float | None = None  # the last write, if it got through
        self._warnings = RateLimitedLog(log)

    async def run(self, stop: threading.Event) -> None:
        """Cycle until ``stop``; then write safe outputs once (run off, setpoint 0)."""
        try:
            await self._run(stop)
        finally:
            with self._lock:
                final = self._supervisor.safe_outputs()
            try:
                await self.link.write_outputs(final)
            except Exception:  # best effort: the PLC's watchdog is the real guard
                log.info("final safe write not delivered")

    async def _run(self, stop: threading.Event) -> None:
        clock = self.clock
        start = clock.now()
        if self.phase is not None:
            start = phase_aligned(start, self.cycle_s, self.phase)
        self.started_at = start
        slot = 0
        while not (stop.is_set() or self._supervisor.ended):
            deadline = start + slot * self.cycle_s
            await clock.sleep_until(deadline)
            woke = clock.now()
            await self._cycle(start, deadline, (woke - deadline) * 1e3, slot)
            finished = clock.now()
            self.metrics.work.observe(finished - woke)
            slot += 1
            if finished > start + slot * self.cycle_s:
                # Overran into a later slot: run the slot we are in at once (late, and
                # measured as such) and skip only those wholly past; never burst to catch up.
                self.late_cycles += 1
                self.metrics.late.inc()
                current = math.floor((finished - start) / self.cycle_s)
                self.missed_slots += current - slot
                slot = current

    def _link_failed(self, what: str, error: Exception) -> None:
        """Count a failed request; one that is no LinkError is a bug in the link."""
        self.metrics.link_errors.inc()
        if not isinstance(error, LinkError):
            self._warnings.warning(what, "PLC link failed unexpectedly: %s", what, exc_info=error)

    async def _read(self) -> PlcInputs | None:
        """This cycle's inputs: fresh, the last good ones while the link is not lost, or None."""
        try:
            self._last_inputs = await self.link.read_inputs()
        except Exception as error:  # LinkError, or a link bug: either way no fresh inputs
            self._link_failed("read inputs", error)
        if self.link.lost:
            self._last_inputs = None
        return self._last_inputs

    async def _send(self, outputs: PlcOutputs) -> None:
        """Write ``outputs``; ValueError (nothing sent) if they do not fit the PLC's map."""
        try:
            await self.link.write_outputs(outputs)
        except ValueError:
            raise
        except Exception as error:  # its effect on the link is the link's health to judge
            self._written_at = None
            self._link_failed("write outputs", error)
        else:
            self._written_at = self.clock.now()

    async def _write(self, outputs: PlcOutputs) -> PlcOutputs:
        """Write this cycle's outputs; returns what was sent (or tried to be)."""
        try:
            await self._send(outputs)
            return outputs
        except ValueError as error:  # a setpoint too large for its register, say
            detail = f"outputs do not fit the PLC map: {error}"
            self._warnings.warning("encode", "INTERNAL fault, %s", detail)
            with self._lock:
                self._supervisor.fail_internal(detail)
                outputs = self._supervisor.safe_outputs()
        try:
            await self._send(outputs)
        except ValueError as error:
            self._warnings.warning("encode safe", "safe outputs do not fit the PLC map: %s", error)
        return outputs

    def _report(self, axis: str, value: int, latched: bool) -> None:
        """Log each change of the code written to the PLC for ``axis``, once; ``latched``:
        a fault. On a crane of several axes the line names the axis."""
        code = FaultCode(value)
        if code == self._codes.get(axis, FaultCode.NONE):
            return
        self._codes[axis] = code
        where = f" ({axis})" if len(self._supervisor.axes) > 1 else ""
        if code is FaultCode.NONE:
            log.info("fault code cleared%s", where)
        elif latched:
            log.warning("fault %d latched%s: %s", code, where, FAULT_TEXT[code])
        else:
            level = logging.WARNING if code.severe else logging.INFO
            log.log(level, "code %d%s: %s", code, where, FAULT_TEXT[code])

    def _stalled(self) -> bool:
        """Latch CYCLE_STALLED if the PLC, fed by the gateway until then, got no write for
        longer than its watchdog time; True if it latched now."""
        written = self._written_at
        if written is None:
            return False
        gap = self.clock.now() - written
        limit = self._supervisor.profile.control.plc_watchdog_s
        if gap <= limit:
            return False
        self._written_at = None  # one stall, one latch
        detail = f"no output for {gap * 1e3:.0f} ms, the PLC's watchdog is {limit * 1e3:.0f} ms"
        log.warning("control cycle stalled: %s", detail)
        with self._lock:
            self._supervisor.latch(FaultCode.CYCLE_STALLED, detail)
        return True

    async def _cycle(self, start: float, deadline: float, lateness_ms: float, slot: int) -> None:
        link = self.link
        inputs = await self._read()
        self._stalled()
        # The supervisor plans for the moment the drive will get the setpoint (now), not for
        # the slot: a cycle the OS started late then still samples the profile correctly.
        now = self.clock.now() - start
        with self._lock:
            supervisor = self._supervisor
            supervisor.link_pending = link.first_attempt_pending
            try:
                outputs = supervisor.step(now, inputs)
            except Exception as error:  # never let a bug kill the cycle: fault, run off
                self._warnings.warning("supervisor", "supervisor failed", exc_info=error)
                supervisor.fail_internal(f"{type(error).__name__}: {error}")
                outputs = supervisor.safe_outputs()
        if self._stalled():
            with self._lock:
                outputs = supervisor.safe_outputs()
        outputs = await self._write(outputs)
        written = self.clock.now()
        if inputs is not None:
            if slot % SENSOR_PERIOD_CYCLES == 0:
                try:
                    self._sensors = await link.read_sensors()
                except Exception as error:
                    self._link_failed("read sensors", error)
        else:
            self._sensors = None
        self.cycles += 1
        m = self.metrics
        m.cycles.inc()
        m.jitter.observe(lateness_ms / 1e3)
        m.link_up.set(1 if link.connected else 0)
        reconnects = link.counters.reconnects  # this process's link: counted from 0
        m.reconnects.inc(reconnects - self._reconnects)
        self._reconnects = reconnects
        sensors = self._sensors
        status = supervisor.status
        axes: dict[str, AxisSample] = {}
        for name, sent in outputs.axes.items():
            m.axis_state.set(name, sent.state)
            m.axis_fault.set(name, sent.fault_code)
            m.axis_setpoint.set(name, sent.planned_speed_mps)
            m.axis_swing_estimate.set(name, sent.swing_estimate_deg)
            m.axis_swing_uncertainty.set(name, status.axes[name].sway.uncertainty_deg)
            axes[name] = _axis_sample(
                sent,
                inputs.axes[name] if inputs else None,
                sensors.axes.get(name) if sensors else None,
                status.axes[name],
            )
            self._report(name, sent.fault_code, sent.state == GatewayState.FAULT)
        self.telemetry.append(
            make_sample(
                self.telemetry.next_seq(),
                now,
                inputs.rope_length_m if inputs else None,
                lateness_ms,
                (written - deadline) * 1e3,
                axes,
            )
        )


def _axis_sample(
    outputs: AxisOutputs,
    inputs: AxisInputs | None,
    sensors: AxisSensors | None,
    status: AxisStatus,
) -> AxisSample:
    """One axis's part of a sample: what was written, its speed and its plane's swing.
    Built without validation: every value comes from a model validated already (the
    outputs, the inputs, the status) or is a float computed from one, of its field's type."""
    return AxisSample.model_construct(
        state=outputs.state,
        fault_code=outputs.fault_code,
        setpoint_mps=outputs.planned_speed_mps,
        speed_mps=inputs.speed_mps if inputs else None,
        frequency_setpoint_hz=outputs.frequency_setpoint_hz,
        theta1_deg=math.degrees(sensors.theta1_rad) if sensors else None,
        theta2_deg=math.degrees(sensors.theta2_rad) if sensors else None,
        dmp_deg=math.degrees(sensors.theta1_rad + sensors.theta2_rad) if sensors else None,
        bypass=status.bypass,
        speed_reference=status.speed_reference,
        positioning=status.positioning,
        target_position_m=status.target_position_m,
        swing_estimate_deg=status.sway.amplitude_deg,
        swing_trusted=status.sway.trusted,
    )
