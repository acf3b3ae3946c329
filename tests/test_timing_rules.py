"""The timing rules of gateway.plc.timing: summaries, proposals and verdicts on given samples."""

from __future__ import annotations

import pytest

from gateway.plc.timing import HOST_STALL_S, LatencySummary, judge, propose


def test_the_summary_takes_the_nearest_rank_p99() -> None:
    samples = [0.001] * 98 + [0.004, 0.009]
    summary = LatencySummary.of(samples)
    assert (summary.count, summary.median_s, summary.p99_s, summary.max_s) == (
        100,
        0.001,
        0.004,
        0.009,
    )


@pytest.mark.parametrize(
    ("p99_ms", "requests", "timeout", "cycle", "loss"),
    [
        (1.0, 2, 0.01, 0.02, HOST_STALL_S),  # a fast PLC: the floors and the profile's cycle
        (12.0, 2, 0.025, 0.03, HOST_STALL_S),  # answers at the end of a 10 ms scan
        (55.0, 2, 0.11, 0.115, 0.44),  # a 50 ms scan: four timeouts bound the loss
        (22.0, 13, 0.045, 0.295, 0.88),  # single writes: 13 requests a cycle
    ],
)
def test_proposals_follow_the_stated_rules(
    p99_ms: float, requests: int, timeout: float, cycle: float, loss: float
) -> None:
    latency = LatencySummary(count=40, median_s=p99_ms / 2000, p99_s=p99_ms / 1000, max_s=1.0)
    proposal = propose(latency, requests, cycle_s=0.020)
    assert (proposal.request_timeout_s, proposal.cycle_s, proposal.link_loss_s) == (
        timeout,
        cycle,
        loss,
    )
    assert proposal.request_timeout_s >= 2 * latency.p99_s
    assert proposal.cycle_s > proposal.request_timeout_s
    assert proposal.cycle_s >= requests * latency.p99_s
    assert proposal.plc_watchdog_s > proposal.link_loss_s


def test_a_timeout_not_above_the_median_is_refused_naming_field_and_figure() -> None:
    latency = LatencySummary(count=40, median_s=0.016, p99_s=0.018, max_s=0.02)
    verdict = judge(latency, 2, cycle_s=0.02, request_timeout_s=0.015, link_loss_s=0.1)
    assert verdict.refusals == (
        "control.request_timeout_s = 0.015 s is not above the PLC's measured median answer "
        "of 16.00 ms: most requests would time out (proposed 0.04 s)",
    )
    assert verdict.misfits == ()
    assert any("control.cycle_s = 0.02 s cannot carry 2 requests" in w for w in verdict.warnings)


def test_a_timeout_not_above_the_p99_does_not_fit() -> None:
    latency = LatencySummary(count=40, median_s=0.008, p99_s=0.018, max_s=0.02)
    verdict = judge(latency, 2, cycle_s=0.05, request_timeout_s=0.015, link_loss_s=0.1)
    assert verdict.refusals == ()
    assert verdict.misfits == (
        "control.request_timeout_s = 0.015 s is not above the PLC's measured p99 of 18.00 ms: "
        "more than one request in a hundred would time out (proposed 0.04 s)",
    )


def test_defaults_fit_a_fast_plc_and_are_warned_at_half_the_margin() -> None:
    fast = LatencySummary(count=40, median_s=0.0005, p99_s=0.002, max_s=0.003)
    assert judge(fast, 2, 0.02, 0.015, 0.1).model_dump() == {
        "refusals": (),
        "misfits": (),
        "warnings": (),
    }
    slower = LatencySummary(count=40, median_s=0.004, p99_s=0.010, max_s=0.012)
    verdict = judge(slower, 2, 0.02, 0.015, 0.1)
    assert verdict.refusals == verdict.misfits == ()
    assert verdict.warnings == (
        "control.request_timeout_s = 0.015 s is below 2 x the measured p99 of 10.00 ms "
        "(proposed 0.02 s)",
    )


def test_a_proposal_beyond_the_cycle_cap_says_so() -> None:
    slow = LatencySummary(count=40, median_s=0.1, p99_s=0.12, max_s=0.13)  # a 100 ms scan
    proposal = propose(slow, 2, cycle_s=0.02)
    assert (proposal.cycle_s, proposal.above_cap) == (0.245, True)
    assert not propose(LatencySummary(count=40, median_s=0.01, p99_s=0.02, max_s=0.02), 2).above_cap
