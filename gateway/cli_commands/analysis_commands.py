"""`plan`, `compare` (and `compare --mismatch`) and `erl solve`: the offline commands."""

from __future__ import annotations

import argparse
import json
import sys
from typing import Any

import numpy as np
from pydantic import ValidationError

from gateway.physics.pso import PsoSettings
from gateway.planning.freshness import check_tables_current
from gateway.planning.plan_press import PlanError, PlanRequest, payload_of, plan_press
from gateway.planning.residual_check import TARGET_RATIO
from gateway.planning.solve_tables import SolveError, SolveRequest, solve_tables
from gateway.plc.signal_names import TROLLEY, check_axis_name
from gateway.profiles import (
    Profile,
    format_validation_error,
    load_profile,
    update_profile_file,
)
from gateway.shaping.registry import METHOD_NAMES

PLAN_FLAGS = {
    "l1": "--l1",
    "v_max": "--v-max",
    "hold_s": "--hold",
    "method": "--method",
    "dt": "--dt",
    "payload_id": "--payload",
    "axis": "--axis",
}
AXIS_HELP = "the travel axis whose plane to use (default trolley)"


def register(commands: argparse._SubParsersAction) -> None:
    plan = commands.add_parser("plan", help="print the velocity profile of one button press")
    plan.add_argument("--profile", required=True, help="profile TOML file")
    plan.add_argument("--l1", type=float, required=True, help="hoist rope length, m")
    plan.add_argument("--v-max", type=float, default=None, help="cruise speed, m/s")
    plan.add_argument("--hold", type=float, default=6.0, help="button held for S seconds")
    plan.add_argument("--method", choices=METHOD_NAMES, default=None, help="default: the profile's")
    plan.add_argument("--dt", type=float, default=0.01, help="sample step, s")
    plan.add_argument("--format", choices=("csv", "json"), default="csv")
    plan.add_argument("--payload", type=int, default=0, help="payload id (default 0)")
    plan.add_argument("--axis", type=check_axis_name, default=TROLLEY, help=AXIS_HELP)
    plan.set_defaults(handler=run_plan)

    comp = commands.add_parser("compare", help="the paper's method comparison in simulation")
    comp.add_argument("--profile", required=True)
    comp.add_argument("--l1", type=float, required=True, help="hoist rope length, m")
    comp.add_argument("--plot", default=None, help="write Figure 7 as PNG to this file")
    comp.add_argument("--format", choices=("text", "json"), default="text")
    comp.add_argument("--payload", type=int, default=0, help="payload id (default 0)")
    comp.add_argument("--axis", type=check_axis_name, default=TROLLEY, help=AXIS_HELP)
    comp.add_argument(
        "--mismatch",
        action="store_true",
        help="instead: every method's v_max step planned for the profile's crane, swung on "
        "plants with other rope lengths, payload masses, lengths and riggings",
    )
    comp.set_defaults(handler=run_compare)

    erl = commands.add_parser("erl", help="equivalent rope length table")
    erl_commands = erl.add_subparsers(dest="erl_command", required=True, metavar="ACTION")
    solve = erl_commands.add_parser("solve", help="solve the ERL table by PSO, into the profile")
    solve.add_argument("--profile", required=True)
    solve.add_argument("--fitness", choices=("itae", "iae", "ise", "itse"), default="itae")
    solve.add_argument(
        "--grid",
        default=None,
        help="rope lengths: 'start:stop:count' or a comma list (default: 10 over the "
        "crane's own l1_min..l1_max; the check adds points where the table falls short)",
    )
    solve.add_argument(
        "--payload", type=int, default=None, help="payload id (default: every payload)"
    )
    solve.add_argument(
        "--axis", type=check_axis_name, default=None, help="the axis to solve (default: every axis)"
    )
    solve.add_argument(
        "--robust",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="solve the robust method's tables too (default: when the profile's method is "
        "robust or it already has robust tables)",
    )
    solve.add_argument(
        "--optimal",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="solve the optimal method's tables too (default: when the profile's method is "
        "optimal or it already has optimal tables)",
    )
    solve.add_argument(
        "--target-ratio",
        type=float,
        default=TARGET_RATIO,
        help="largest residual a table may leave anywhere in the range, as a fraction of "
        "the unshaped step's (default 3e-4: 0.001 deg on the lab rig)",
    )
    solve.add_argument(
        "--relation",
        choices=("exact", "paper", "both"),
        default="both",
        help="exact = table for `erl`, paper = table for `erl-paper`",
    )
    solve.add_argument("--seed", type=int, default=PsoSettings().seed)
    solve.set_defaults(handler=run_erl_solve)


def parse_grid(text: str | None) -> tuple[float, ...] | None:
    """'2:8:10' or '0.31,0.5,1.0' -> rope lengths; None = the crane's own range."""
    if text is None:
        return None
    try:
        if ":" in text:
            start, stop, count = text.split(":")
            values = np.linspace(float(start), float(stop), int(count))
        else:
            values = np.array([float(part) for part in text.split(",")])
    except ValueError:
        raise ValueError(f"--grid '{text}': expected 'start:stop:count' or a comma list") from None
    if len(values) < 2 or np.any(np.diff(values) <= 0):
        raise ValueError(f"--grid '{text}': needs at least two increasing rope lengths")
    return tuple(round(float(v), 6) for v in values)


def _current_profile(path: str) -> Profile:
    """A profile to plan with: valid, and every table still fits its crane and payload."""
    profile = load_profile(path)
    check_tables_current(profile)
    return profile


def run_plan(args: argparse.Namespace) -> int:
    profile = _current_profile(args.profile)
    try:
        request = PlanRequest(
            l1=args.l1,
            v_max=args.v_max,
            hold_s=args.hold,
            method=args.method,
            dt=args.dt,
            payload_id=args.payload,
            axis=args.axis,
        )
    except ValidationError as error:
        raise ValueError(format_validation_error(error)) from None
    try:
        press = plan_press(profile, request)
    except PlanError as error:
        raise ValueError(f"{PLAN_FLAGS.get(error.field, error.field)}: {error}") from None
    plan = press.plan
    if args.format == "json":
        print(
            json.dumps(
                {
                    "method": press.method,
                    "axis": args.axis,
                    "payload_id": args.payload,
                    "l1": args.l1,
                    "v_max": press.v_max,
                    "hold_s": args.hold,
                    "dt": args.dt,
                    "t": [round(float(t), 9) for t in plan.t],
                    "v": [float(v) for v in plan.v],
                }
            )
        )
    else:
        lines = ["t,v"] + [f"{t:.4f},{v:.6f}" for t, v in zip(plan.t, plan.v, strict=True)]
        sys.stdout.write("\n".join(lines) + "\n")
    return 0


def run_compare(args: argparse.Namespace) -> int:
    from gateway.analysis.compare import compare, format_table

    profile = _current_profile(args.profile)
    if args.mismatch:
        return _run_mismatch(profile, args)
    try:
        profile.axis(args.axis)
    except ValueError as error:
        raise ValueError(f"--axis: {error}") from None
    comparison = compare(profile, args.l1, payload_id=args.payload, axis=args.axis)
    if args.format == "json":
        print(
            json.dumps(
                {
                    "axis": comparison.axis,
                    "limit_s": comparison.limit_s,
                    "rows": [row.model_dump() for row in comparison.rows],
                    "notes": comparison.notes,
                },
                indent=2,
            )
        )
    else:
        print(format_table(comparison))
    if args.plot:
        from gateway.analysis.figure import plot_comparison

        plot_comparison(comparison, args.plot)
        print(f"figure written to {args.plot}", file=sys.stderr)
    return 0


def _run_mismatch(profile: Profile, args: argparse.Namespace) -> int:
    from gateway.analysis.mismatch_report import format_mismatch
    from gateway.planning.mismatch import PlantSet, mismatch_table

    if args.plot:
        raise ValueError("--plot draws the nominal comparison; leave it out with --mismatch")
    try:
        payload = payload_of(profile, args.payload, args.axis)
    except PlanError as error:
        raise ValueError(f"{PLAN_FLAGS[error.field]}: {error}") from None
    spec = profile.axis(args.axis).shaping.robust
    table = mismatch_table(payload, args.l1, PlantSet.of_spec(spec))
    if args.format == "json":
        print(json.dumps(table.model_dump(mode="json"), indent=2))
    else:
        print(format_mismatch(table))
    return 0


def run_erl_solve(args: argparse.Namespace) -> int:
    profile = load_profile(args.profile)  # stale tables are what a solve replaces
    try:
        request = SolveRequest(
            fitness=args.fitness,
            grid=parse_grid(args.grid),
            relation=args.relation,
            seed=args.seed,
            payload_id=args.payload,
            target_ratio=args.target_ratio,
            robust=args.robust,
            optimal=args.optimal,
            axis=args.axis,
        )
    except ValidationError as error:
        raise ValueError(format_validation_error(error)) from None
    try:
        solved = solve_tables(profile, request, say=lambda text: print(text, file=sys.stderr))
    except SolveError as error:
        flag = {"grid": "--grid", "payload_id": "--payload", "axis": "--axis"}.get(
            error.field, error.field
        )
        raise ValueError(f"{flag}: {error}") from None
    update_profile_file(args.profile, solved.tables)
    for note in solved.notes:
        print(f"note: {note}")
    for location, table in solved.tables.items():
        if table is not None:
            print_table(location, table)
    return 0


def print_table(location: str, table: dict[str, Any]) -> None:
    """What a solved table holds and what its check found, one line per grid point."""
    check = table["provenance"]["check"]
    found = (
        f"checked at {check['points']}: worst residual {check['worst_residual_deg']:.5f} deg "
        f"= {check['worst_ratio']:.2e} of the unshaped swing at {check['worst_at_m']:.3f} m"
    )
    if location.endswith("robust"):
        print(f"[{location}] {len(table['l1'])} rope lengths; {found} (nominal plant)")
        for l1, duration in zip(table["l1"], table["duration_s"], strict=True):
            print(f"  l1 {l1:.3f} m  transition {duration:.2f} s")
        return
    if location.endswith("optimal"):
        print(f"[{location}] {len(table['l1'])} rope lengths; {found}")
        for l1, duration, limit in zip(
            table["l1"], table["duration_s"], table["limit_s"], strict=True
        ):
            print(
                f"  l1 {l1:.3f} m  transition {duration:.2f} s  limit {limit:.2f} s "
                f"({duration / limit:.3f}x)"
            )
        return
    role = "" if location.endswith("erl") else " (comparison only, not held to a target)"
    print(
        f"[{location}] fitness {table['fitness']}, second mode by {table['second_mode']}, "
        f"{len(table['l1'])} rope lengths; {found}{role}"
    )
    for l1, l_v, t_alpha in zip(table["l1"], table["l_v"], table["t_alpha"], strict=True):
        print(f"  l1 {l1:.3f} m  l_v {l_v:.4f} m  t_alpha {t_alpha:.4f} s")
