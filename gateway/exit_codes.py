"""Exit statuses of `crane-gateway` and `crane-sim`: one table, so a supervisor can tell why.

systemd, Docker and a commissioning script see only a number. Each cause an operator acts
on differently gets its own (README, "Operations"):

- ``OK`` 0: done, or ``--version``/``--help``.
- ``INTERNAL`` 1: a bug (Python's own status for an uncaught exception, with its traceback).
- ``CONFIG`` 2: the command line, a profile, a scenario or an environment variable is
  wrong (argparse uses 2 for usage errors too); fix the configuration, a restart repeats it.
  A profile whose table was solved for another crane or payload is one: `run` refuses it
  when it loads the profile, before any process starts, as `plan` does.
- ``ADDRESS_IN_USE`` 3: a port to listen on (the REST API, the soft-PLC's Modbus, OPC UA or
  operator API) is held by another process: the old instance still runs, or two share a
  port; it may go away by itself, so a restart can help.
- ``RUNTIME`` 4: the configuration was fine but the gateway could not run: its control
  cycle did not start (the PLC link could not be built, the cycle process died starting).
- ``128 + N`` for signal N, as shells report it: 130 after SIGINT, 143 after SIGTERM; the
  shutdown was orderly (safe outputs written, link closed, recording flushed).

Errors are raised as ``ExitError`` (or one of the standard exceptions ``exit_status``
knows) and turned into one line on stderr and the status by each command's ``main``.
"""

from __future__ import annotations

import errno
import signal
from enum import IntEnum


class ExitCode(IntEnum):
    OK = 0
    INTERNAL = 1
    CONFIG = 2
    ADDRESS_IN_USE = 3
    RUNTIME = 4


def for_signal(signum: int) -> int:
    """The conventional status after an orderly shutdown on signal ``signum`` (128 + N)."""
    return 128 + int(signum)


SIGINT_STATUS = for_signal(signal.SIGINT)  # 130
SIGTERM_STATUS = for_signal(signal.SIGTERM)  # 143


class ExitError(Exception):
    """A failure with its exit status; the message is one line for stderr."""

    def __init__(self, message: str, code: ExitCode) -> None:
        super().__init__(message)
        self.code = code


class AddressInUse(ExitError):
    def __init__(self, message: str) -> None:
        super().__init__(message, ExitCode.ADDRESS_IN_USE)


class RuntimeFailure(ExitError):
    def __init__(self, message: str) -> None:
        super().__init__(message, ExitCode.RUNTIME)


def is_address_in_use(error: BaseException) -> bool:
    return isinstance(error, OSError) and error.errno == errno.EADDRINUSE


def exit_status(error: BaseException) -> ExitCode:
    """The status for an error a command caught: its own, 3 for EADDRINUSE, else 2.

    Anything else a user can cause (ValueError from a profile, OSError from a missing
    file) is a configuration error.
    """
    if isinstance(error, ExitError):
        return error.code
    if is_address_in_use(error):
        return ExitCode.ADDRESS_IN_USE
    return ExitCode.CONFIG


def one_line(error: BaseException) -> str:
    text = str(error)
    return text.splitlines()[0] if text else type(error).__name__
