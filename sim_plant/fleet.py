"""Several soft-PLCs in one process, paced by one clock: the multi-crane form of `crane-sim`.

Each crane is what ``crane-sim --profile`` runs (its own `SoftPlc`, process image and Modbus
TCP server), but one driver paces them all: every wake-up runs each crane's due ticks, then
sleeps until the earliest crane's next tick. Each crane's own ``SoftPlc.run`` would wake the
event loop once a millisecond per crane, and a bare wake-up (about 33 µs: 3.3 % of a core
at 1 kHz) costs as much as several idle cranes' ticks (3.6-5.2 µs each in process, the inputs
and sensors built only when read: ``ProcessImage.defer``; `bench/sim_many.py` measures
the whole). The ticks themselves, their order within a crane and their simulated times are
those of ``SoftPlc.run``: ``SoftPlc.catch_up`` is its step.

Isolation: an exception from one crane's tick (its plant, drive or PLC program) is logged
under the crane's name, its Modbus server is stopped (its clients see that PLC go away,
as when a real one faults) and it ticks no more; the other cranes run on. When every crane
has failed the run ends with ``RuntimeFailure`` (exit status 4).
"""

from __future__ import annotations

import asyncio
import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass

from gateway.exit_codes import RuntimeFailure
from gateway.plc.maps import ModbusMap
from gateway.profiles import load_profile
from sim_plant.clock import Clock
from sim_plant.config import ModbusServerConfig, sim_config_from_profile
from sim_plant.crane_spec import CraneSpec
from sim_plant.drive_models import register_problem
from sim_plant.modbus_server import ModbusServerHandle, serve_modbus
from sim_plant.softplc import SoftPlc

_logger = logging.getLogger(__name__)


class CraneSetupError(ValueError):
    """A crane that cannot be simulated as given; the message names it, in one line."""


@dataclass(frozen=True)
class PreparedCrane:
    """A crane built before the event loop starts (profile files are read blocking)."""

    spec: CraneSpec
    plc: SoftPlc
    modbus_map: ModbusMap
    server_config: ModbusServerConfig


def prepare(spec: CraneSpec) -> PreparedCrane:
    """The soft-PLC of ``spec``'s profile, to be served over the profile's Modbus map.

    ProfileError / SimConfigError for a profile that does not load, CraneSetupError for
    one that has no Modbus map or whose drives that map cannot serve.
    """
    profile = load_profile(spec.profile)
    modbus_map = profile.plc.modbus if profile.plc is not None else None
    if modbus_map is None:
        raise CraneSetupError(f"crane {spec.name}: {spec.profile} has no [plc.modbus] map")
    config = sim_config_from_profile(profile, str(spec.profile))
    problem = register_problem(config, modbus_map, profile.axis_names)
    if problem is not None:
        raise CraneSetupError(f"crane {spec.name}: {spec.profile}: {problem}")
    return PreparedCrane(spec, SoftPlc.from_profile(profile, config), modbus_map, config.modbus)


@dataclass(eq=False)
class FleetCrane:
    """One served crane of the fleet, and how its run went."""

    name: str
    plc: SoftPlc
    server: ModbusServerHandle
    failure: BaseException | None = None
    _first: int = 0  # its tick count when the clock started
    _last: int | None = None  # the tick it stops at (None: no duration)


async def serve(crane: PreparedCrane) -> FleetCrane:
    """Start ``crane``'s Modbus server (OSError if its address is taken)."""
    spec = crane.spec
    port = crane.modbus_map.port if spec.port is None else spec.port
    server = await serve_modbus(
        crane.plc.image, crane.modbus_map, spec.host, port, crane.server_config
    )
    return FleetCrane(spec.name, crane.plc, server)


class Fleet:
    """The cranes of one process and the driver that ticks them (see the module)."""

    def __init__(self, cranes: Sequence[FleetCrane]) -> None:
        self.cranes = list(cranes)
        self._stopping: set[asyncio.Task[None]] = set()  # failed cranes' servers

    async def run(self, clock: Clock, duration_s: float | None = None) -> None:
        """Tick every crane in real time until ``duration_s`` (simulated), every crane's
        scenario end, or cancellation; RuntimeFailure once every crane has failed."""
        for crane in self.cranes:
            plc = crane.plc
            crane._first = plc.ticks
            crane._last = None if duration_s is None else plc.ticks + plc.config.steps(duration_s)
        clock.start()
        try:
            while True:
                behind, wake_s = self._tick_all(clock.elapsed())
                if wake_s is None:
                    break  # no crane left running
                if behind:
                    await asyncio.sleep(0)  # the rest of the backlog after the servers ran
                else:
                    await clock.wait_until(wake_s)
        finally:
            for crane in self.cranes:
                crane.plc.flush_warnings()
            await asyncio.gather(*self._stopping)
        if all(crane.failure is not None for crane in self.cranes):
            raise RuntimeFailure(f"every crane failed ({len(self.cranes)})")

    def _tick_all(self, elapsed_s: float) -> tuple[bool, float | None]:
        """Run each running crane's due ticks; (some crane still behind, when the next
        tick of a crane still running is due: None when none is)."""
        behind, wake_s = False, math.inf
        for crane in self.cranes:
            plc, last = crane.plc, crane._last
            # still running: not failed, not ended, not at its last tick (checked inline:
            # this loop runs for every crane every millisecond)
            if crane.failure is not None or plc.finished or plc.ticks == last:
                continue
            step = plc.config.step_s
            due = crane._first + int(elapsed_s / step + 1e-9)
            if last is not None and last < due:
                due = last
            try:
                plc.catch_up(due)
            except Exception as error:  # this crane's fault is not the others'
                self._fail(crane, error)
                continue
            if plc.ticks < due:
                behind = True
            elif not plc.finished and plc.ticks != last:  # still running: its next tick
                wake_s = min(wake_s, (plc.ticks + 1 - crane._first) * step)
        return behind, wake_s if behind or wake_s < math.inf else None

    def _fail(self, crane: FleetCrane, error: Exception) -> None:
        """Log it, and stop the crane's server in a task of its own: the other cranes'
        ticks do not wait for its clients to be dropped."""
        crane.failure = error
        _logger.error(
            "crane %s failed at t = %.3f s and stops; the other cranes run on",
            crane.name,
            crane.plc.time_s,
            exc_info=error,
        )
        self._stopping.add(asyncio.create_task(crane.server.stop()))
