"""The robust method against its targets, with the limits and the smoother measured in the
same run.

Per rope length: the nominal two-mode limit (one plant, both linear modes at rest, |a| <=
a_max, braking allowed: the baseline no method can beat on the nominal plant), the box's
limit (the LP relaxed with circumscribed polygons, braking allowed: no profile on the same
step keeps the set within its tolerance and the nominal plant within its own sooner) and
the same with the nominal plant only one plant of the set (what the nominal tolerance
costs), the robust
transition the LP solves (braking where that is shorter), its worst residual over the set
(linear) and on the nominal plant (nonlinear); the profile's shipped robust table at the
same length (what the gateway runs): its duration and a full move through it (accelerate,
cruise, decelerate; the worst over cruises spread across a period, nonlinear model); and
Huang's smoother: its duration, its worst over the set, and how fast a robust profile is
that leaves no more than the smoother does.

Targets (docs/DESIGN.md section 8): <= 0.01 deg over the set, <= 0.0005 deg nominal per
transition and <= 0.001 deg for a full move, |a| <= a_max, within 3 % of the box's limit,
and at least 1.3x faster than the smoother at equal or smaller worst-case residual.

    python bench/robust.py [--profile plc_profiles/lab-rig-modbus.toml] [--payload 0]
                           [--l1 0.31,0.77,1.0,1.3]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from gateway.analysis.robust_report import (
    full_move_deg,
    smoother_duration_s,
    smoother_worst_deg,
    two_mode_limit_s,
)
from gateway.physics.robust_lp import robust_lower_bound, solve_robust
from gateway.profiles import load_profile
from gateway.shaping.robust_shaper import RobustShaper

SPEEDUP_TARGET = 1.3
LIMIT_MARGIN = 1.03
FULL_MOVE_DEG = 0.001
FULL_MOVE_STEP_S = 0.005


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--profile", default="plc_profiles/lab-rig-modbus.toml")
    parser.add_argument("--payload", type=int, default=0)
    parser.add_argument("--l1", default=None, help="rope lengths, comma list (default: 4)")
    args = parser.parse_args()
    profile = load_profile(args.profile)
    payload = profile.payload(args.payload)
    if payload is None:
        raise SystemExit(f"no payload {args.payload} in {args.profile}")
    crane, spec = payload.crane, profile.shaping.robust
    table = payload.table("robust")
    shaper = None if table is None else RobustShaper(crane, table)
    lengths = (
        [float(x) for x in args.l1.split(",")]
        if args.l1
        else np.linspace(crane.l1_min, crane.l1_max, 4).round(3).tolist()
    )
    print(
        f"profile {profile.name}, payload {payload.id} ({payload.name}); set: {spec.dimensions()}"
    )
    print(
        f"tolerance {spec.tolerance_deg} deg over the set ({spec.vary}), "
        f"{spec.nominal_tolerance_deg} deg nominal, a_max {crane.a_max} m/s^2; "
        + ("no robust table in the profile" if table is None else "the profile's robust table")
        + "\n"
    )
    header = (
        f"{'l1 m':>6} {'2-mode s':>8} {'set s':>6} {'box s':>6} {'robust s':>8} {'/box':>6} "
        f"{'table s':>7} "
        f"{'/box':>6} {'set deg':>8} {'nom deg':>8} {'move deg':>8} {'a/a_max':>7} "
        f"{'smooth s':>8} {'smooth deg':>10} {'equal s':>7} {'speed-up':>8} {'solve s':>7}"
    )
    print(header)
    failures: list[str] = []
    set_only = spec.model_copy(update={"nominal_tolerance_deg": spec.tolerance_deg})
    for l1 in lengths:
        two_mode = two_mode_limit_s(crane, l1)
        box = robust_lower_bound(crane, l1, spec).duration_s
        set_s = robust_lower_bound(crane, l1, set_only).duration_s
        started = time.perf_counter()
        robust = solve_robust(crane, l1, spec)
        solve_s = time.perf_counter() - started
        smoother_s = smoother_duration_s(crane, l1)
        smoother_deg = smoother_worst_deg(crane, l1, spec)
        equal_tolerance = max(smoother_deg, spec.tolerance_deg)
        equal = solve_robust(crane, l1, spec.model_copy(update={"tolerance_deg": equal_tolerance}))
        peak = float(np.abs(robust.accel).max()) * crane.v_max / crane.a_max
        speedup = smoother_s / equal.duration_s
        checks = {
            "set residual": robust.worst_residual_deg <= spec.tolerance_deg,
            "nominal residual": robust.nominal_nonlinear_deg <= spec.nominal_tolerance_deg,
            "|a| <= a_max": peak <= 1 + 1e-6,
            "LP within 3 % of the box's limit": robust.duration_s <= LIMIT_MARGIN * box,
            f">= {SPEEDUP_TARGET}x the smoother at equal residual": speedup >= SPEEDUP_TARGET,
        }
        table_s = move = "-"
        if shaper is not None:
            shape = shaper.transition(l1)
            moved = full_move_deg(crane, l1, shape, FULL_MOVE_STEP_S)
            table_s, move = f"{shape.duration:.2f}", f"{moved:.5f}"
            checks["table within 3 % of the box's limit"] = shape.duration <= LIMIT_MARGIN * box
            checks["full move residual"] = moved <= FULL_MOVE_DEG
        table_ratio = "-" if shaper is None else f"{float(table_s) / box:.3f}"
        print(
            f"{l1:>6.3f} {two_mode:>8.2f} {set_s:>6.2f} {box:>6.2f} {robust.duration_s:>8.2f} "
            f"{robust.duration_s / box:>6.3f} {table_s:>7} {table_ratio:>6} "
            f"{robust.worst_residual_deg:>8.4f} {robust.nominal_nonlinear_deg:>8.5f} {move:>8} "
            f"{peak:>7.3f} {smoother_s:>8.2f} {smoother_deg:>10.4f} {equal.duration_s:>7.2f} "
            f"{speedup:>8.2f} {solve_s:>7.1f}"
        )
        failures += [f"l1 {l1:.3f} m: {name}" for name, ok in checks.items() if not ok]
    print(
        "\n2-mode: nominal two-mode limit (braking allowed, 10 ms samples; baseline); set: the "
        "set's own limit, the nominal plant one of its plants; box: the limit with the nominal "
        "tolerance too (relaxation, same 20 ms step); table: the profile's table at l1; "
        "move: full move through it, nominal plant, nonlinear; equal: robust at the "
        "smoother's worst residual; solve: one LP search"
    )
    print("targets: " + ("MET" if not failures else "NOT MET"))
    for failure in failures:
        print("  - " + failure)
    return 0 if not failures else 1


if __name__ == "__main__":
    raise SystemExit(main())
