"""The gateway's whole cycle against the soft-PLC in one process, in virtual time.

What the cycle process builds from a profile (``MemoryLink`` in place of the transport's
link, a ``Supervisor``, a ``ControlLoop``) runs against ``SoftPlc.from_profile`` of the same
profile, both on the soft-PLC's clock (``PlantClock``): a move of 10 s takes what 500
cycles and 10 000 plant ticks cost to compute, and every run gives the same result. The
driver of the rig acts between two cycles, at a known simulated time: it plays the operator
on the soft-PLC (``operate``, ``press``), the gateway's own REST actions on the supervisor
(``request_reset``, ``reconfigure``), and the faults a wire has (``link.unplug``) or a
cycle process has (``freeze_gateway``: no further cycle, nothing more written;
``thaw_gateway``: the cycle goes on from where it stood, as after SIGSTOP and SIGCONT) or
the API process has (``lose_api``: what the cycle does when its command pipe closes).

Timing over sockets and the protocols themselves are not what this rig is for: it has no
wire, no second process and no host to stall it. The HIL tests keep those.

The per-axis accessors (``inputs``, ``outputs``, ``swing_deg`` ...) are the one place that
knows how an axis's signals and plant are laid out.
"""

from __future__ import annotations

import asyncio
import math
import threading
from collections.abc import Callable
from pathlib import Path
from types import TracebackType

from pydantic import TypeAdapter

from gateway.control.cycle import ControlLoop
from gateway.control.from_profile import payload_from_plc, rope_full_scale
from gateway.control.metrics import CycleMetrics
from gateway.control.supervisor import Supervisor, SupervisorStatus
from gateway.control.telemetry import TelemetryBuffer
from gateway.plc.signal_names import TROLLEY, AxisName
from gateway.plc.signals import AxisInputs, AxisOutputs, AxisSensors
from gateway.profiles import Profile
from sim_plant.commands import Command, OperatorCommand, PayloadCommand
from sim_plant.config import SimConfig, sim_config_from_profile
from sim_plant.memory_link import MemoryLink
from sim_plant.plant import Plant
from sim_plant.plant_clock import PlantClock
from sim_plant.recorder import Recorder
from sim_plant.softplc import SimState, SoftPlc

_COMMAND: TypeAdapter[Command] = TypeAdapter(OperatorCommand)


class VirtualRig:
    """``async with VirtualRig(profile) as rig:`` the cycle connected, its heartbeat seen
    by the soft-PLC (which passes run on only after that, with run seen low)."""

    def __init__(
        self,
        profile: Profile,
        record: Path | None = None,
        sim_config: SimConfig | None = None,
    ) -> None:
        """``record``: the soft-PLC's recording (its CSV, as ``crane-sim --record`` writes);
        ``sim_config``: in place of the profile's ``[simulator]`` table."""
        if profile.plc is None:
            raise ValueError(f"profile '{profile.name}' has no [plc] table: no map to link by")
        self.profile = profile
        axes = profile.axis_names
        self.recorder = Recorder(record, axes=axes) if record is not None else None
        config = sim_config or sim_config_from_profile(profile)
        self.plc = SoftPlc.from_profile(profile, config, recorder=self.recorder)
        self.clock = PlantClock(self.plc)
        self.link = MemoryLink(self.plc.image, profile.plc.link_map, profile.control, self.clock)
        self.supervisor = Supervisor(profile, rope_full_scale(profile), payload_from_plc(profile))
        self.lock = threading.Lock()
        self.telemetry = TelemetryBuffer()
        self.cycle_s = profile.control.cycle_s
        self.loop = ControlLoop(
            self.link,
            self.supervisor,
            self.lock,
            self.cycle_s,
            self.telemetry,
            CycleMetrics(axes=profile.axis_names),
            self.clock,
        )
        self._stop = threading.Event()
        self._task: asyncio.Task[None] | None = None
        self._frozen = False

    async def __aenter__(self) -> VirtualRig:
        await self.link.start()
        self._task = asyncio.create_task(self.loop.run(self._stop), name="virtual cycle")
        await self.run_until(lambda: self.plc.plc.gateway_live, 1.0, "the gateway live")
        await self.run_for(self.cycle_s)
        return self

    async def __aexit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        traceback: TracebackType | None,
    ) -> None:
        self._stop.set()
        if self._task is not None:
            self._task.cancel()
            await asyncio.gather(self._task, return_exceptions=True)
        await self.link.close()
        if self.recorder is not None:
            self.recorder.close()

    # -- time -----------------------------------------------------------------------------

    @property
    def time_s(self) -> float:
        """Simulated seconds since the soft-PLC started."""
        return self.plc.time_s

    async def run_for(self, seconds: float) -> None:
        """Run the cycle's deadlines (and the plant between them) for ``seconds``; with the
        gateway frozen, the plant alone."""
        await self._run_to(self.clock.now() + seconds)

    async def run_until(self, condition: Callable[[], bool], within_s: float, what: str) -> float:
        """Cycle by cycle until ``condition`` holds; the simulated seconds that took.
        AssertionError (saying what the rig saw) if not within ``within_s``."""
        start = self.clock.now()
        while not condition():
            if self.clock.now() - start >= within_s - 1e-9:
                raise AssertionError(f"not within {within_s} s (simulated): {what}; {self}")
            await self._run_to(self.clock.now() + self.cycle_s)
        return self.clock.now() - start

    async def _run_to(self, t: float) -> None:
        task = self._task
        assert task is not None, "use the rig inside 'async with'"
        if self._frozen or self.cycle_ended:
            self.clock.step_to(t)
            return
        parked = asyncio.ensure_future(self.clock.run_to(t))
        await asyncio.wait({parked, task}, return_when=asyncio.FIRST_COMPLETED)
        if not parked.done():
            parked.cancel()
            task.result()  # the cycle's own exception, if it raised one
            if not self.supervisor.ended:
                raise RuntimeError("the cycle ended")
            self.clock.step_to(t)  # the cycle ended as it should: the plant runs on alone

    @property
    def cycle_ended(self) -> bool:
        """The cycle ended of its own accord (``lose_api``: every axis at rest)."""
        task = self._task
        return task is not None and task.done() and self.supervisor.ended

    def freeze_gateway(self) -> None:
        """The cycle process killed: no further cycle runs and nothing more is written;
        ``run_for`` then steps the plant alone."""
        self._frozen = True

    def thaw_gateway(self) -> None:
        """The frozen cycle runs again, from the wait it was in: late, by the time frozen."""
        self._frozen = False

    def lose_api(self) -> None:
        """The API process died, as the cycle process's command thread reports it."""
        with self.lock:
            self.supervisor.lose_api()

    # -- the gateway's side -----------------------------------------------------------------

    @property
    def status(self) -> SupervisorStatus:
        with self.lock:
            return self.supervisor.status

    def request_reset(self) -> None:
        """The REST reset, as the cycle process applies it: at the next cycle."""
        with self.lock:
            self.supervisor.request_reset()

    def request_settle(self) -> None:
        """The REST settle, as the cycle process applies it: at the next cycle, asked at
        the cycle clock's now."""
        with self.lock:
            self.supervisor.request_settle(self.clock.now() - self.loop.started_at)

    def reconfigure(self, profile: Profile) -> None:
        """A profile change, as the cycle process takes it: refused (ValueError) mid-move."""
        with self.lock:
            if self.supervisor.moving:
                raise ValueError("a move started")
            self.supervisor.reconfigure(profile, rope_full_scale(profile))

    # -- the soft-PLC's side ----------------------------------------------------------------

    def operate(self, do: str, **fields: float) -> None:
        """One operator command, as ``POST /api/v1/operator {"do": ...}`` on crane-sim."""
        self.plc.apply(_COMMAND.validate_python({"do": do, **fields}))

    def press(self, button: str, axis: AxisName = TROLLEY) -> None:
        """Press ``axis``'s ``button`` ("forward", "reverse", "go_to_target")."""
        self.axis_command(f"press_{button}", axis)

    def release(self, button: str, axis: AxisName = TROLLEY) -> None:
        self.axis_command(f"release_{button}", axis)

    def axis_command(self, name: str, axis: AxisName = TROLLEY, **fields: float) -> None:
        """An axis's command with values ("target", "speed_reference", "drive_fault" ...)."""
        self.plc.apply(_COMMAND.validate_python({"do": name, "axis": axis, **fields}))

    def change_payload(self, payload_id: int) -> None:
        """Hang payload ``payload_id`` on the hook (it waits for the crane to be at rest)."""
        self.plc.apply(PayloadCommand(do="change_payload", id=payload_id))

    def state(self) -> SimState:
        return self.plc.snapshot()

    def inputs(self, axis: AxisName = TROLLEY) -> AxisInputs:
        """``axis``'s inputs as the soft-PLC publishes them (unquantised)."""
        return self.plc.image.inputs.axes[axis]

    def outputs(self, axis: AxisName = TROLLEY) -> AxisOutputs:
        """``axis``'s outputs as the gateway last wrote them to the soft-PLC (its defaults
        before the first write)."""
        return self.plc.image.outputs.axes.get(axis, AxisOutputs())

    def sensors(self, axis: AxisName = TROLLEY) -> AxisSensors:
        return self.plc.image.sensors.axes[axis]

    def plant(self, axis: AxisName = TROLLEY) -> Plant:
        """The plane ``axis`` swings the payload in."""
        travel = self.plc.axes.get(axis)
        if travel is None:
            raise ValueError(f"this crane has no {axis} axis")
        return travel.plant

    def swing_deg(self, axis: AxisName = TROLLEY) -> float:
        """|theta1 + theta2| of the payload in ``axis``'s plane now, in degrees."""
        plant = self.plant(axis)
        return abs(math.degrees(plant.theta1 + plant.theta2))

    def __str__(self) -> str:
        status, sim = self.status, self.plc.snapshot()
        return (
            f"at {self.time_s:.3f} s: gateway {status.state.name}, fault {status.fault_text}, "
            f"refusal {status.refusal_text}, link {self.link.state}; soft-PLC watchdog "
            f"tripped {sim.watchdog_tripped}, drive {sim.drive_state}, inputs {sim.inputs}"
        )
