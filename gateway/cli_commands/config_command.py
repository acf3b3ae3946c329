"""`crane-gateway config diff`: the state directory's copy of a profile against its source.

With a state directory the gateway runs its own copy of the profile (``gateway.state_dir``):
REST changes go there, and edits of the source profile after the first start do not run.
This names every key in which the two differ, with both values, so an integrator sees
what runs before deciding which to keep. The profile and the state directory are found
as `run` finds them (flag, ``CRANE_GATEWAY_*``, systemd's ``$STATE_DIRECTORY``).

Exit status 0 when they could be compared, same or not (1 is kept for a bug,
``gateway.exit_codes``); 2 when there is nothing to compare (no state directory, no copy in
it, a file that is missing or not TOML).
"""

from __future__ import annotations

import argparse
import tomllib

from gateway.exit_codes import ExitCode, ExitError
from gateway.settings import env_of, load_settings
from gateway.state_dir import WORKING_PROFILE, working_changes


def register(commands: argparse._SubParsersAction) -> None:
    config = commands.add_parser("config", help="the gateway's working profile")
    actions = config.add_subparsers(dest="config_command", required=True, metavar="ACTION")
    show = actions.add_parser(
        "diff",
        help="keys in which the state directory's copy differs from the profile",
        description="Compare the profile with the copy in the state directory that the "
        "gateway runs, key by key. Exit 0: compared; 2: nothing to compare.",
    )
    show.add_argument("--profile", default=None, help=f"source profile (${env_of('profile')})")
    show.add_argument(
        "--state-dir",
        default=None,
        help=f"the gateway's state directory (${env_of('state_dir')}, else $STATE_DIRECTORY)",
    )
    show.set_defaults(handler=run_diff)


def run_diff(args: argparse.Namespace) -> int:
    settings = load_settings({"profile": args.profile, "state_dir": args.state_dir})
    if settings.profile is None:
        raise ValueError(f"no profile: give --profile FILE or set {env_of('profile')}")
    if settings.state_dir is None:
        raise ValueError(
            "no state directory: give --state-dir DIR (or set "
            f"{env_of('state_dir')}); without one the gateway runs the profile itself"
        )
    working = settings.state_dir / WORKING_PROFILE
    if not working.exists():
        raise ExitError(
            f"{working}: no working copy yet (the first start seeds it from the profile)",
            ExitCode.CONFIG,
        )
    try:
        changes = working_changes(settings.profile, working)
    except tomllib.TOMLDecodeError as error:
        raise ValueError(f"not valid TOML: {error}") from None
    if not changes:
        print(f"{working} is the same as {settings.profile}")
        return 0
    print(f"{working} (runs) differs from {settings.profile} in {len(changes)} key(s):")
    for change in changes:
        print(f"  {change.describe('profile', 'running copy')}")
    return 0
