"""A hardware-in-the-loop test run again when a measured host stall explains its fault.

This machine's vCPUs are preempted by its host: now and then either process stalls for 100
ms and more, even at a load of 1 (the soft-PLC records how far behind the wall clock it ran,
the gateway how late each cycle's outputs were written). A stall longer than the protocol's
limits rightly latches a fault: the link lost (nothing answered for link_loss_s), the PLC
heartbeat stale, the cycle itself not scheduled for longer than the PLC's watchdog
(CYCLE_STALLED, which it latches before the watchdog trip's drive fault), or the PLC's
watchdog tripped by a stall of the soft-PLC's side (seen by the gateway as a drive fault),
or a simulated SINAMICS drive's own telegram monitoring (F01910 after p2040 without a new
telegram: the soft-PLC's catch-up after a stall is such a gap). Such a fault says nothing
about the code under test, so the test runs again, at most ``ATTEMPTS`` times in all, but
only when a stall was *measured* that is long enough to cause the fault latched: at least
its limit less two cycles. The gateway exchanges with the PLC only at its cycle slots, so
the last good exchange before a stall can be up to a cycle before it began and the first
good one after it up to a cycle after it ended: a stall of s leaves no good exchange for up
to s + 2 cycles (seen here: a 79 ms soft-PLC stall, then the lab rig's 100 ms link loss).
Any other failure, or such a fault without such a stall, fails the test at once.
pytest-rerunfailures does the running again, with fresh function-scoped fixtures.
"""

from __future__ import annotations

import functools
import sys
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, TypeVar

import httpx
import pytest

from gateway.codes import FaultCode, GatewayState
from gateway.control.telemetry import Sample
from gateway.demo.runner import DemoRig
from gateway.profiles import load_profile
from sim_plant.config import sim_config_from_profile

ATTEMPTS = 3
SINAMICS_TELEGRAM_LOSS = 1910  # F01910, the fieldbus setpoint timeout (sim_plant.sinamics)
Test = TypeVar("Test", bound=Callable[..., None])


@dataclass(frozen=True)
class Mark:
    """Where the attempt began: the gateway's next telemetry sample, the soft-PLC's time."""

    seq: int
    sim_time_s: float

    @classmethod
    def of(cls, rig: DemoRig) -> Mark:
        return cls(rig.service.telemetry.next_seq(), float(rig.sim.state()["time_s"]))


def stall_explaining_fault(rig: DemoRig, mark: Mark) -> str | None:
    """Why the latched fault is the host's (a sentence), or None if nothing measured says so."""
    supervisor = rig.service.snapshot().supervisor
    try:
        sim = rig.sim.state()
    except httpx.HTTPError:
        return None  # a soft-PLC that does not answer at all is no stall
    control = rig.service.running.control
    limits = {
        FaultCode.LINK_LOST: control.link_loss_s,
        FaultCode.PLC_HEARTBEAT: control.plc_heartbeat_timeout_s,
        FaultCode.CYCLE_STALLED: control.plc_watchdog_s,
    }
    tripped = (FaultCode.DRIVE_FAULT, FaultCode.PLC_WATCHDOG_TRIPPED)  # with or without its bit
    telegram_limit = _telegram_monitoring_s(rig)
    if supervisor.fault in tripped and sim["watchdog_tripped"]:
        limit = control.plc_watchdog_s
    elif (
        supervisor.fault is FaultCode.DRIVE_FAULT
        and sim["drive_fault_code"] == SINAMICS_TELEGRAM_LOSS
        and telegram_limit
    ):
        limit = telegram_limit  # the drive's own fieldbus monitoring (p2040) saw the stall
    elif supervisor.fault in limits:
        limit = limits[supervisor.fault]
    else:
        return None
    sim_stall_s = max(
        (lag_ms / 1e3 for t, lag_ms in sim["stalls"] if t >= mark.sim_time_s), default=0.0
    )
    gateway_stall_s = max((s.output_delay_ms / 1e3 for s in _until_faulted(rig, mark)), default=0.0)
    stall_s = max(sim_stall_s, gateway_stall_s)
    if stall_s < limit - 2 * control.cycle_s:
        return None
    return (
        f"{supervisor.fault_text} after a host stall of {stall_s * 1e3:.0f} ms "
        f"(soft-PLC {sim_stall_s * 1e3:.0f} ms, gateway {gateway_stall_s * 1e3:.0f} ms; "
        f"limit {limit * 1e3:.0f} ms)"
    )


def _telegram_monitoring_s(rig: DemoRig) -> float | None:
    """The simulated SINAMICS drive's p2040 (F01910 after that long without a telegram), or
    None where the rig's drive is another model."""
    config = sim_config_from_profile(load_profile(rig.profile))
    if config.drive.model != "sinamics_telegram1":
        return None
    return config.sinamics.telegram_monitoring_s


def _until_faulted(rig: DemoRig, mark: Mark) -> list[Sample]:
    """The attempt's cycles up to the first faulted one: what came after the fault (a
    reconnect, say) is its consequence, not its cause."""
    samples = rig.service.telemetry.since(mark.seq, limit=1_000_000)
    first = next((i for i, s in enumerate(samples) if s.state == GatewayState.FAULT), None)
    return samples if first is None else samples[: first + 1]


class HostStall(AssertionError):
    """A failure that a measured host stall explains (pytest-rerunfailures reruns these)."""


def rerun_after_host_stalls(test: Test) -> Test:
    """Mark ``test(rig, ...)`` to be run again, with fresh fixtures, after a fault that a
    measured host stall explains; every other failure fails at once.

    A fresh run rather than another go on the same rig: the soft-PLC's plant is undamped,
    so the swing a faulted move left would stay and blur what the next attempt measures.
    """

    @functools.wraps(test)
    def run(rig: DemoRig | tuple[Any, ...], *args: Any, **kwargs: Any) -> None:
        # a fixture may hand the rig over with what it serves beside it: (rig, url)
        demo = rig if isinstance(rig, DemoRig) else next(r for r in rig if isinstance(r, DemoRig))
        mark = Mark.of(demo)
        try:
            test(rig, *args, **kwargs)
        # RuntimeError: the demo runner's "the gateway faulted during ..."
        except (AssertionError, RuntimeError) as error:
            why = stall_explaining_fault(demo, mark)
            if why is None:
                raise
            print(f"\n{test.__name__}: {why}", file=sys.stderr)
            raise HostStall(why) from error

    marked = pytest.mark.flaky(reruns=ATTEMPTS - 1, only_rerun=[HostStall.__name__])(run)
    return marked  # type: ignore[no-any-return]
