"""The paper's comparison (Tables 2 and 4, Figure 7) on the nonlinear model, every method.

Each method runs the same press-hold-release cycle as the paper's experiments: accelerate
to v_max, cruise 6 s, decelerate to rest, at one rope length. Each transition is set
against the two-mode limit there (both modes nulled on the linear model, |a| <= a_max,
braking allowed: what no method can beat; ``transition_lp``, 10 ms steps).
"""

from __future__ import annotations

from dataclasses import dataclass

from gateway.analysis.metrics import MoveMetrics, SimulatedMove, measure, plan_cycle, simulate_moves
from gateway.payloads import Payload
from gateway.physics.erl_table import PAPER_RANGE, paper_table
from gateway.physics.optimal_table import limit_s
from gateway.plc.signal_names import AxisName
from gateway.profiles import Profile
from gateway.shaping.methods import ErlShaper, Shaper
from gateway.shaping.registry import METHODS, TABLE_OF_METHOD, make_shaper

PAPER_CRUISE_S = 6.0


@dataclass(frozen=True)
class Comparison:
    l1: float
    rows: list[MoveMetrics]
    moves: list[SimulatedMove]
    labels: list[str]
    notes: list[str]
    limit_s: float  # the two-mode minimum-time limit of a v_max step at l1
    axis: AxisName = "trolley"


CLOSED_FORM = tuple(method.name for method in METHODS.values() if method.table is None)


def comparison_shapers(payload: Payload, l1: float) -> tuple[list[tuple[str, Shaper]], list[str]]:
    """Every method that applies to ``payload`` at ``l1``, and a note for each one left out.

    A table-driven method without its table, or whose table does not reach l1, is left
    out; so is the paper's eq. (13) fit outside the lab rig's 0.31-1.30 m it was fitted on.
    """
    crane = payload.crane
    shapers: list[tuple[str, Shaper]] = []
    notes: list[str] = []
    for method, key in TABLE_OF_METHOD.items():
        table = payload.table(key)
        if table is None:
            notes.append(f"{method}: left out, the profile has no {key} table for this payload")
        elif not table.range[0] <= l1 <= table.range[1]:
            notes.append(f"{method}: left out, its table covers {table.range} m only")
        else:
            shapers.append((method, make_shaper(method, crane, **payload.tables)))
    low, high = PAPER_RANGE
    if low <= l1 <= high:
        shapers.append(("erl-paper eq.13", ErlShaper(crane, paper_table(), "paper")))
    else:
        notes.append(f"erl-paper eq.13: left out, the paper fitted it on {low}-{high} m only")
    shapers.extend((name, make_shaper(name, crane)) for name in CLOSED_FORM)
    return shapers, notes


def compare(
    profile: Profile,
    l1: float,
    cruise_s: float = PAPER_CRUISE_S,
    payload_id: int = 0,
    axis: AxisName = "trolley",
) -> Comparison:
    """Simulate every method at rope length ``l1`` on ``axis``'s plane and measure it.

    A method that fails raises ValueError naming it; so does an axis the crane lacks.
    """
    payload = profile.payload(payload_id, axis)
    if payload is None:
        raise ValueError(f"no payload {payload_id} in profile '{profile.name}'")
    crane = payload.crane
    crane.check_rope_length(l1)
    named, notes = comparison_shapers(payload, l1)
    plans = []
    for label, shaper in named:
        try:
            plans.append(plan_cycle(shaper, crane, l1, cruise_s))
        except ValueError as error:
            raise ValueError(f"method {label}: {error}") from None
    moves = simulate_moves(crane, plans, [l1] * len(plans))
    rows = [
        measure(shaper, crane, l1, move).model_copy(update={"method": label})
        for (label, shaper), move in zip(named, moves, strict=True)
    ]
    labels = [label for label, _ in named]
    return Comparison(
        l1=l1,
        rows=rows,
        moves=moves,
        labels=labels,
        notes=notes,
        limit_s=limit_s(crane, l1),
        axis=axis,
    )


def format_table(comparison: Comparison) -> str:
    """Fixed-width text table, one row per method."""
    header = (
        f"{'method':<16} {'t_trans s':>9} {'/limit':>6} {'t_op s':>7} {'a_max':>7} {'dist m':>7} "
        f"{'max DMP°':>9} {'max hook°':>9} {'res DMP°':>9} {'res hook°':>9}"
    )
    lines = [
        f"{comparison.axis}, rope length l1 = {comparison.l1:.3f} m, cruise {PAPER_CRUISE_S:g} s, "
        f"two-mode limit {comparison.limit_s:.3f} s (braking allowed)",
        header,
    ]
    for row in comparison.rows:
        accel = "step" if row.max_accel == float("inf") else f"{row.max_accel:.3f}"
        lines.append(
            f"{row.method:<16} {row.transition_s:>9.3f} "
            f"{row.transition_s / comparison.limit_s:>6.3f} {row.operation_s:>7.2f} {accel:>7} "
            f"{row.displacement_m:>7.3f} {row.max_dmp_deg:>9.3f} {row.max_hook_deg:>9.3f} "
            f"{row.residual_dmp_deg:>9.4f} {row.residual_hook_deg:>9.4f}"
        )
    lines.extend(f"note: {note}" for note in comparison.notes)
    return "\n".join(lines)
