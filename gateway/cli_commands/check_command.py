"""`crane-gateway check --profile P`: every problem of a profile at once, before a start.

`run` stops at the first thing that keeps it from starting; commissioning wants the whole
list in one pass. `check` reads the file as `run` would and reports, one line each: every
validation problem (unknown keys first, with the closest field name), every table solved
for another crane or payload, every table that cannot plan its rope range. Exit status 2
(``gateway.exit_codes.CONFIG``) when there is any, 0 otherwise.

What is not a problem of the file but keeps `run` from starting yet (payload 0 without the
table its method needs, as after `crane-gateway init`) is listed as a step still to do,
with exit status 0: the profile is right, the crane is not solved yet.
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass, field

from gateway.control.payload_plans import plan_payload
from gateway.exit_codes import ExitCode, ExitError
from gateway.planning.freshness import SOLVE_HINT, table_problem
from gateway.profiles import Profile, ProfileError, load_profile
from gateway.validation_report import problems


def register(commands: argparse._SubParsersAction) -> None:
    check = commands.add_parser(
        "check",
        help="report every problem of a profile at once (exit 2 if any)",
        description="Validate a profile as `run` loads it and list every problem, one per "
        "line; exit status 2 if there is any, 0 if the profile is valid.",
    )
    check.add_argument("--profile", required=True, help="profile TOML file")
    check.set_defaults(handler=run_check)


@dataclass
class CheckReport:
    """What `check` found: problems of the file, and steps still to do before `run`."""

    problems: list[str] = field(default_factory=list)
    to_do: list[str] = field(default_factory=list)


def check_profile(path: str) -> tuple[Profile | None, CheckReport]:
    """The profile (None if it does not validate) and everything found wrong with it."""
    report = CheckReport()
    try:
        profile = load_profile(path)
    except ProfileError as error:
        report.problems = problems(error.errors, Profile) if error.errors else [str(error)]
        return None, report
    for axis in profile.axis_names:
        settings = profile.axis(axis)
        for payload in profile.all_payloads(axis):
            stale = [
                f"{payload.location}{key}: {problem}; {SOLVE_HINT}"
                for key in payload.tables
                if (problem := table_problem(payload, key, settings.shaping.robust)) is not None
            ]
            report.problems += stale
            if stale:
                continue
            try:
                plan = plan_payload(payload, settings.shaping.method)
            except ProfileError as error:
                report.problems.append(str(error))
                continue
            if plan.problem:
                whose = f"axis {axis}, " if axis != "trolley" else ""
                report.to_do.append(f"{whose}payload {payload.id}: {plan.problem}")
    return profile, report


def run_check(args: argparse.Namespace) -> int:
    profile, report = check_profile(args.profile)
    for line in report.problems:
        print(f"problem: {line}")
    if report.problems:
        count = len(report.problems)
        raise ExitError(
            f"{args.profile}: {count} problem{'s' if count > 1 else ''}", ExitCode.CONFIG
        )
    assert profile is not None
    print(f"{args.profile}: valid ({profile.name}, axes {', '.join(profile.axis_names)})")
    for line in report.to_do:
        print(f"to do before run: {line}")
    if not report.to_do:
        print("ready to run: every axis and payload has what its method needs")
    return 0
