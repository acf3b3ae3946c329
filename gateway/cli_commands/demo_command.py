"""`crane-gateway demo`: the whole product on loopback, no hardware.

Starts the soft-PLC (`crane-sim`, its own process), the gateway and its REST API and
dashboard, plays the scenario (default: press, cruise 6 s, release with anti-sway; then
the same without), prints the swing the simulator measured per transition, and keeps
serving until Ctrl-C (or exits at once with --once).

The working copy of the profile, the recording and the soft-PLC's log go to a temporary
folder that is removed when the demo ends, however it ends (done, failed, Ctrl-C,
SIGTERM), unless ``--keep`` is given; a folder named with ``--workdir`` is the user's
and always stays.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import errno
import secrets
import shutil
import signal
import socket
import tempfile
import threading
from collections.abc import Iterator
from pathlib import Path
from types import FrameType
from typing import TYPE_CHECKING

from gateway import logs
from gateway.cli_commands.run_command import DEFAULT_API, parse_listen
from gateway.exit_codes import for_signal

if TYPE_CHECKING:  # imported when the demo runs: --help needs no web server
    from gateway.api.server import ApiServer
    from gateway.demo.runner import DemoPlan


def register(commands: argparse._SubParsersAction) -> None:
    demo = commands.add_parser("demo", help="simulator + gateway + API on loopback, a scenario")
    demo.add_argument("--protocol", choices=("modbus", "opcua"), default="modbus")
    demo.add_argument("--scenario", type=Path, default=None, help="operator scenario (TOML)")
    demo.add_argument("--once", action="store_true", help="exit after the scenario")
    demo.add_argument("--api", default=DEFAULT_API, metavar="HOST:PORT", help="gateway API")
    demo.add_argument(
        "--sim-port",
        type=int,
        default=0,
        metavar="PORT",
        help="the soft-PLC's Modbus or OPC UA port on 127.0.0.1 (default 0: a free one)",
    )
    demo.add_argument(
        "--workdir",
        type=Path,
        default=None,
        help="folder for the profile copy, recording and soft-PLC log (kept; default: a "
        "temporary folder, removed on exit)",
    )
    demo.add_argument("--keep", action="store_true", help="keep the temporary folder on exit")
    demo.add_argument("--cruise", type=float, default=6.0, help="cruise time per move, s")
    demo.add_argument("--settle", type=float, default=10.0, help="residual window, s")
    logs.add_arguments(demo)
    demo.set_defaults(handler=run_demo)


def check_sim_port(port: int) -> None:
    """A taken ``--sim-port`` fails here, before anything starts, naming the option."""
    if not 0 <= port <= 65535:
        raise ValueError(f"--sim-port {port}: a port is 0-65535 (0 = a free one)")
    if port == 0:
        return
    try:
        socket.create_server(("127.0.0.1", port)).close()
    except OSError as error:
        raise OSError(
            error.errno or errno.EADDRINUSE,
            f"--sim-port {port}: cannot listen on 127.0.0.1:{port}: {error.strerror or error}",
        ) from None


def check_api_port(host: str, port: int) -> None:
    """A taken ``--api`` port fails here, before the soft-PLC and the gateway start (their
    start takes seconds; the API is bound once the soft-PLC said which port it serves)."""
    if port == 0:
        return
    try:
        socket.create_server((host, port)).close()
    except OSError as error:
        raise OSError(
            error.errno or errno.EADDRINUSE,
            f"--api {host}:{port}: cannot listen: {error.strerror or error}",
        ) from None


class _Signals:
    """SIGINT/SIGTERM stop the demo in order, whenever they come.

    While the API serves they ask it to exit (and uvicorn, once shut down, re-raises the
    signal it caught to this handler: a second request is harmless). Before that, while the
    soft-PLC and the cycle start, they raise KeyboardInterrupt, so that every ``finally``
    runs: the processes are stopped and the temporary folder removed. Without this a
    SIGTERM would kill the demo on the spot and leave crane-sim and the folder behind.
    """

    def __init__(self) -> None:
        self.server: ApiServer | None = None  # set once it serves
        self.signum: int | None = None  # the first signal received: it sets the exit status

    def __call__(self, signum: int, _frame: FrameType | None) -> None:
        first = self.signum is None
        if first:
            self.signum = signum
        if self.server is not None:
            self.server.request_exit()
        elif first:  # a second signal must not interrupt the clean-up the first began
            raise KeyboardInterrupt

    @contextlib.contextmanager
    def installed(self) -> Iterator[_Signals]:
        previous = {sig: signal.signal(sig, self) for sig in (signal.SIGINT, signal.SIGTERM)}
        try:
            yield self
        finally:
            for sig, handler in previous.items():
                signal.signal(sig, handler)


@contextlib.contextmanager
def work_folder(workdir: Path | None, keep: bool) -> Iterator[Path]:
    """``workdir`` (created if missing, always kept), else a temporary folder that is
    removed on the way out unless ``keep``."""
    if workdir is not None:
        workdir.mkdir(parents=True, exist_ok=True)
        yield workdir.resolve()
        return
    folder = Path(tempfile.mkdtemp(prefix="crane-demo-"))
    try:
        yield folder
    finally:
        if keep:
            print(f"crane-demo: kept {folder}", flush=True)
        else:
            shutil.rmtree(folder, ignore_errors=True)


def note(text: str) -> None:
    print(f"crane-demo: {text}", flush=True)


def run_demo(args: argparse.Namespace) -> int:
    logs.configure(args.log_level, args.log_format)
    host, port = parse_listen(args.api)
    if host not in ("127.0.0.1", "localhost", "::1"):
        raise ValueError("the demo serves on loopback only (--api 127.0.0.1:PORT)")
    if args.scenario is not None and not args.scenario.is_file():
        raise ValueError(f"--scenario {args.scenario}: no such file")
    if args.cruise < 0 or args.settle <= 0:
        raise ValueError("--cruise must not be negative and --settle must be positive")
    if args.workdir is not None and args.workdir.exists() and not args.workdir.is_dir():
        raise ValueError(f"--workdir {args.workdir}: not a folder")
    check_sim_port(args.sim_port)
    check_api_port(host, port)
    from gateway.demo.runner import DemoPlan

    plan = DemoPlan(
        protocol=args.protocol,
        cruise_s=args.cruise,
        settle_s=args.settle,
        scenario=args.scenario.resolve() if args.scenario else None,
    )
    signals = _Signals()
    try:
        return _serve_demo(args, plan, signals, host, port)
    except KeyboardInterrupt:
        if signals.signum is None:
            raise
    note("stopped")
    return for_signal(signals.signum)


def _serve_demo(
    args: argparse.Namespace, plan: DemoPlan, signals: _Signals, host: str, port: int
) -> int:
    """Start, play and serve; a signal while serving ends it in order (128 + N)."""
    from gateway.api.app import create_app
    from gateway.api.server import ApiServer
    from gateway.demo.runner import DemoRig, measure, play, stalls_during
    from gateway.demo.swing_report import format_swings

    token = secrets.token_urlsafe(24)
    outcome: dict[str, object] = {}
    with signals.installed(), work_folder(args.workdir, args.keep) as workdir:
        rig = DemoRig(args.protocol, workdir, plan.scenario, port=args.sim_port)
        # The soft-PLC first: the gateway's profile points at the port it bound.
        with rig:
            server = ApiServer(create_app(rig.service, token, workdir), host, port)
            try:

                def scenario() -> None:
                    try:
                        seq = rig.service.telemetry.next_seq()
                        labels = play(plan, rig.sim, rig.service, note)
                        rows = measure(rig.record, labels, plan.settle_s)
                        stalls = stalls_during(rig.service, rig.sim, seq, rows)
                        outcome["report"] = f"{format_swings(rows)}\n{stalls.describe()}"
                    except Exception as error:  # reported below, and the demo ends
                        outcome["error"] = error
                    if args.once or "error" in outcome:
                        server.request_exit()
                    else:
                        print(outcome["report"], flush=True)
                        note("still serving; Ctrl-C to stop")

                kept = "kept" if args.workdir is not None or args.keep else "removed on exit"
                note(
                    f"{args.protocol} soft-PLC on 127.0.0.1:{rig.port}, "
                    f"gateway dashboard {server.url}/ and API {server.url}/docs"
                )
                note(f"API token for stop/reset: {token}")
                note(f"working copy of the profile and the recording in {workdir} ({kept})")
                signals.server = server
                threading.Thread(target=scenario, name="demo-scenario", daemon=True).start()
                asyncio.run(server.serve())
            finally:
                server.close()
    if signals.signum is not None:
        note("stopped")
        return for_signal(signals.signum)
    if "error" in outcome:
        hint = "" if args.workdir or args.keep else " (--keep keeps the soft-PLC's log)"
        raise RuntimeError(f"demo failed: {outcome['error']}{hint}")
    if args.once and "report" in outcome:
        print(outcome["report"])
    return 0
