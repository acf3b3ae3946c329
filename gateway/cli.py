"""The `crane-gateway` command.

Every failure a user can cause (a bad profile, a rope length outside the table, an
unknown method) ends in one line on stderr and a non-zero exit status, never a traceback;
the statuses are those of ``gateway.exit_codes`` (README, "Operations").
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable, Sequence

from gateway import exit_codes
from gateway.version import gateway_version


class CliError(Exception):
    """A user-facing failure: printed as one line, exit status 2 (configuration)."""


def build_parser() -> argparse.ArgumentParser:
    # The commands are imported here, not at the top: the control cycle is a process
    # multiprocessing spawns, and a spawned process imports the main module again (this
    # one, under `crane-gateway` and `python -m gateway.cli`) before it runs. At the top,
    # the commands' imports (numba, scipy, asyncua, the API ...) came with it: 112 MB of
    # private memory per crane's cycle process, where the cycle needs 33.
    from gateway.cli_commands import (
        analysis_commands,
        check_command,
        config_command,
        demo_command,
        init_command,
        io_command,
        run_command,
        token_command,
    )

    parser = argparse.ArgumentParser(
        prog="crane-gateway",
        description="Anti-sway gateway for bridge cranes with a distributed-mass payload.",
    )
    parser.add_argument("--version", action="version", version=f"%(prog)s {gateway_version()}")
    commands = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    init_command.register(commands)
    check_command.register(commands)
    analysis_commands.register(commands)
    run_command.register(commands)
    demo_command.register(commands)
    token_command.register(commands)
    config_command.register(commands)
    io_command.register(commands)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    handler: Callable[[argparse.Namespace], int] = args.handler
    try:
        return handler(args)
    except KeyboardInterrupt:
        print("crane-gateway: interrupted", file=sys.stderr)
        return exit_codes.SIGINT_STATUS
    except (ValueError, OSError, RuntimeError, CliError, exit_codes.ExitError) as error:
        print(f"crane-gateway: error: {exit_codes.one_line(error)}", file=sys.stderr)
        return exit_codes.exit_status(error)


def dump_json(data: object) -> str:
    return json.dumps(data, indent=2, allow_nan=False)


if __name__ == "__main__":
    raise SystemExit(main())
