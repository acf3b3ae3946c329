"""The robust method against its targets, with the minimum-time limit and the smoother
measured in the same run.

Per rope length: the minimum-time limit on the nominal plant (zero residual in both linear
modes within a_max: the baseline no robust profile can beat), the lower bound for the set
(the same LP with circumscribed polygons), the robust transition (LP over a dense sample
of the set), its worst residual over the set (linear) and on the nominal plant (nonlinear),
and Huang's smoother: its duration, its worst over the set, and how fast a robust profile
is that leaves no more than the smoother does.

Targets (docs/DESIGN.md section 8): <= 0.01 deg over the set, <= 0.001 deg nominal, a <= a_max,
within 10 % of the set's own limit, and at least 1.3x faster than the smoother at equal or
smaller worst-case residual.

    python bench/robust.py [--profile plc_profiles/lab-rig-modbus.toml] [--payload 0]
                           [--l1 0.31,0.77,1.0,1.3]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from gateway.analysis.robust_report import smoother_duration_s, smoother_worst_deg
from gateway.physics.robust_lp import minimum_time, robust_lower_bound, solve_robust
from gateway.profiles import load_profile

SPEEDUP_TARGET = 1.3
LIMIT_MARGIN = 1.10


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
        f"{spec.nominal_tolerance_deg} deg nominal, a_max {crane.a_max} m/s^2\n"
    )
    header = (
        f"{'l1 m':>6} {'t_min s':>8} {'bound s':>8} {'robust s':>9} {'/bound':>7} "
        f"{'set deg':>8} {'nom deg':>8} {'a/a_max':>8} {'smooth s':>9} {'smooth deg':>10} "
        f"{'equal s':>8} {'speed-up':>8} {'solve s':>8}"
    )
    print(header)
    failures: list[str] = []
    for l1 in lengths:
        started = time.perf_counter()
        limit = minimum_time(crane, l1)
        bound = robust_lower_bound(crane, l1, spec)
        robust = solve_robust(crane, l1, spec)
        smoother_s = smoother_duration_s(crane, l1)
        smoother_deg = smoother_worst_deg(crane, l1, spec)
        equal_tolerance = max(smoother_deg, spec.tolerance_deg)
        equal = solve_robust(crane, l1, spec.model_copy(update={"tolerance_deg": equal_tolerance}))
        elapsed = time.perf_counter() - started
        peak = float(robust.accel.max()) * crane.v_max / crane.a_max
        speedup = smoother_s / equal.duration_s
        print(
            f"{l1:>6.3f} {limit.duration_s:>8.2f} {bound.duration_s:>8.2f} "
            f"{robust.duration_s:>9.2f} {robust.duration_s / bound.duration_s:>7.3f} "
            f"{robust.worst_residual_deg:>8.4f} {robust.nominal_nonlinear_deg:>8.5f} "
            f"{peak:>8.3f} {smoother_s:>9.2f} {smoother_deg:>10.4f} {equal.duration_s:>8.2f} "
            f"{speedup:>8.2f} {elapsed:>8.1f}"
        )
        checks = {
            "set residual": robust.worst_residual_deg <= spec.tolerance_deg,
            "nominal residual": robust.nominal_nonlinear_deg <= spec.nominal_tolerance_deg,
            "a <= a_max": peak <= 1 + 1e-6,
            "within 10 % of the set's limit": robust.duration_s <= LIMIT_MARGIN * bound.duration_s,
            f">= {SPEEDUP_TARGET}x the smoother at equal residual": speedup >= SPEEDUP_TARGET,
        }
        failures += [f"l1 {l1:.3f} m: {name}" for name, ok in checks.items() if not ok]
    print(
        "\nt_min: minimum-time limit, nominal plant (baseline); bound: the set's own limit; "
        "equal: robust at the smoother's worst residual"
    )
    print("targets: " + ("MET" if not failures else "NOT MET"))
    for failure in failures:
        print("  - " + failure)
    return 0 if not failures else 1


if __name__ == "__main__":
    raise SystemExit(main())
