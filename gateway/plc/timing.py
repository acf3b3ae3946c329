"""The PLC's measured response time, whether a profile's timings fit it, and what would.

Many PLCs answer Modbus at the end of their scan, so a request waits up to one scan time
plus the network; the profile's ``request_timeout_s``, ``cycle_s`` and ``link_loss_s`` must
be sized to that, not to a loopback soft-PLC. ``io check`` measures a burst of requests
and ``run`` a short one at start; both summarise it here and judge the profile by the same
rules (docs/commissioning.md, "Timing sized to the PLC"):

- ``request_timeout_s >= 2 x p99``, rounded up to 5 ms, and at least ``TIMEOUT_FLOOR_S``:
  a request that takes the PLC's usual worst answer twice over is late, not slow; one at
  p99 must never time out. The floor is the host's: a burst of 40 requests at a quiet
  moment misses the scheduling delays of a loaded host (``bench/link_timing.py`` at load
  4.4 timed out 2 % of loopback requests at 5 ms).
- ``cycle_s >= requests per cycle x p99 + margin`` (the requests of one cycle go one after
  the other on one connection), and above ``request_timeout_s`` (a request ends within its
  cycle), rounded up to 5 ms.
- ``link_loss_s >= 4 x request_timeout_s`` and at least every request of a cycle timing out
  once plus a cycle, and never below ``HOST_STALL_S``: a loaded host stalls the gateway's
  own process for 100-125 ms now and then (measured on the 2-core build machine at load
  5-8), which must read as one late cycle, not as a lost link.

A profile is refused at start where ``request_timeout_s`` is not above the measured median
answer (most requests would time out: the link could never hold), and warned where it is
not above the p99, below the proposal, or the cycle cannot carry its requests at p99
(``judge``); ``io check`` fails on the p99 too.
"""

from __future__ import annotations

import math
import statistics
from collections.abc import Sequence

from pydantic import BaseModel, ConfigDict

STEP_S = 0.005
TIMEOUT_FLOOR_S = 0.010
CYCLE_CAP_S = 0.2  # ControlConfig's bound on cycle_s
MARGIN_S = 0.005
HOST_STALL_S = 0.3
TIMEOUT_FACTOR = 2.0
LOSS_TIMEOUTS = 4


def _up(seconds: float, step: float = STEP_S) -> float:
    """``seconds`` rounded up to a multiple of ``step`` (a millisecond's float noise kept off)."""
    return round(math.ceil(seconds / step - 1e-9) * step, 6)


class LatencySummary(BaseModel):
    """Round-trip times of ``count`` requests, in seconds."""

    model_config = ConfigDict(frozen=True)

    count: int
    median_s: float
    p99_s: float
    max_s: float

    @classmethod
    def of(cls, samples: Sequence[float]) -> LatencySummary:
        """The summary of ``samples`` (at least one); p99 is the nearest-rank percentile."""
        ordered = sorted(samples)
        rank = max(0, math.ceil(0.99 * len(ordered)) - 1)
        return cls(
            count=len(ordered),
            median_s=statistics.median(ordered),
            p99_s=ordered[rank],
            max_s=ordered[-1],
        )

    def line(self) -> str:
        return (
            f"{self.count} requests: median {self.median_s * 1000:.2f} ms, "
            f"p99 {self.p99_s * 1000:.2f} ms, max {self.max_s * 1000:.2f} ms"
        )


class TimingProposal(BaseModel):
    """Settings for a PLC measured at ``latency`` with ``requests`` requests a cycle.

    ``cycle_s`` may exceed ``CYCLE_CAP_S``, the profile's cap (``ControlConfig``: a longer
    cycle coarsens the shaped move beyond 0.02 deg, docs/commissioning.md section 6): then
    no profile can take the proposal, and ``above_cap`` says so.
    """

    model_config = ConfigDict(frozen=True)

    request_timeout_s: float
    cycle_s: float
    link_loss_s: float
    plc_watchdog_s: float

    @property
    def above_cap(self) -> bool:
        return self.cycle_s > CYCLE_CAP_S


def propose(latency: LatencySummary, requests: int, cycle_s: float = 0.0) -> TimingProposal:
    """The module docstring's rules applied to a measurement. The cycle is never proposed
    below ``cycle_s`` (the profile's): its shaped moves were planned on that cycle, and a
    faster one buys nothing a PLC that answers at this speed could use."""
    timeout = _up(max(TIMEOUT_FACTOR * latency.p99_s, TIMEOUT_FLOOR_S))
    cycle = max(cycle_s, _up(max(requests * latency.p99_s + MARGIN_S, timeout + 0.001)))
    loss = _up(max(LOSS_TIMEOUTS * timeout, requests * timeout + cycle, 2 * cycle, HOST_STALL_S))
    return TimingProposal(
        request_timeout_s=timeout,
        cycle_s=cycle,
        link_loss_s=loss,
        plc_watchdog_s=_up(loss + max(cycle, 0.05)),
    )


class TimingVerdict(BaseModel):
    """What a measurement says about a profile's timings.

    ``refusals`` keep the gateway from starting: the request timeout is not above the median
    answer, so most requests would time out and the link could never hold. ``misfits`` do
    not (a short burst at start on a busy host is no proof), but ``io check``, which takes
    its time to measure, fails on them: the timeout is not above the p99. ``warnings`` are
    advice against the proposal.
    """

    model_config = ConfigDict(frozen=True)

    refusals: tuple[str, ...] = ()
    misfits: tuple[str, ...] = ()
    warnings: tuple[str, ...] = ()


def judge(
    latency: LatencySummary,
    requests: int,
    cycle_s: float,
    request_timeout_s: float,
    link_loss_s: float,
) -> TimingVerdict:
    """Refusals, misfits and warnings for a profile's timings against the measured
    ``latency``, each naming the field, its value and the measured figure."""
    p99, median = latency.p99_s * 1000, latency.median_s * 1000
    proposal = propose(latency, requests, cycle_s)
    refusals: list[str] = []
    misfits: list[str] = []
    warnings: list[str] = []
    if request_timeout_s <= latency.median_s:
        refusals.append(
            f"control.request_timeout_s = {request_timeout_s:g} s is not above the PLC's "
            f"measured median answer of {median:.2f} ms: most requests would time out "
            f"(proposed {proposal.request_timeout_s:g} s)"
        )
    elif request_timeout_s <= latency.p99_s:
        misfits.append(
            f"control.request_timeout_s = {request_timeout_s:g} s is not above the PLC's "
            f"measured p99 of {p99:.2f} ms: more than one request in a hundred would time out "
            f"(proposed {proposal.request_timeout_s:g} s)"
        )
    elif request_timeout_s < proposal.request_timeout_s:
        warnings.append(
            f"control.request_timeout_s = {request_timeout_s:g} s is below 2 x the measured "
            f"p99 of {p99:.2f} ms (proposed {proposal.request_timeout_s:g} s)"
        )
    if cycle_s < requests * latency.p99_s:
        warnings.append(
            f"control.cycle_s = {cycle_s:g} s cannot carry {requests} requests at the measured "
            f"p99 of {p99:.2f} ms (proposed {proposal.cycle_s:g} s): cycles will overrun"
        )
    if link_loss_s < LOSS_TIMEOUTS * request_timeout_s:
        warnings.append(
            f"control.link_loss_s = {link_loss_s:g} s is below {LOSS_TIMEOUTS} request "
            f"timeouts (proposed {proposal.link_loss_s:g} s): a few late answers read as a loss"
        )
    return TimingVerdict(refusals=tuple(refusals), misfits=tuple(misfits), warnings=tuple(warnings))
