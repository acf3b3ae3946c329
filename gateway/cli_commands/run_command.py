"""`crane-gateway run`: the gateway service and its REST API, until SIGINT or SIGTERM.

Every option is also an environment variable (``gateway.settings``: ``--state-dir`` is
``CRANE_GATEWAY_STATE_DIR``); a flag wins. The single API token (an ``engineer`` named
"admin") comes from ``--token-file``, else ``CRANE_GATEWAY_TOKEN``, else the file named by
``CRANE_GATEWAY_TOKEN_FILE``; named tokens with roles from ``--users`` (else
``CRANE_GATEWAY_USERS_FILE``), a file that ``crane-gateway token`` writes. With neither the
API is read-only, and a listener on anything but loopback is refused outright. With a state
directory the gateway works on its copy of the profile (``gateway.state_dir``), and the
audit log is kept there.

On a signal, uvicorn shuts down gracefully first, then the control cycle is stopped and
the PLC link closed; the exit status is 128 + the signal's number. Under systemd
(``Type=notify``) the gateway says READY=1 once the cycle runs and the API listens, and
pings the watchdog while the cycle is alive (``gateway.sd_notify``). Exit statuses:
``gateway.exit_codes``.
"""

from __future__ import annotations

import argparse
import asyncio
import logging
import os
import signal
from collections.abc import Callable, Iterator, Mapping
from concurrent.futures import ThreadPoolExecutor
from contextlib import contextmanager
from pathlib import Path
from typing import TYPE_CHECKING

from gateway import logs
from gateway.exit_codes import (
    AddressInUse,
    ExitCode,
    ExitError,
    RuntimeFailure,
    for_signal,
    is_address_in_use,
)
from gateway.loopback import is_loopback
from gateway.settings import (
    DEFAULT_API,
    STOP_API_AUTO,
    STOP_API_HOST,
    STOP_API_OFF,
    env_of,
    flag_of,
    load_settings,
)
from gateway.settings import parse_listen as _parse_listen

if TYPE_CHECKING:
    from gateway.api.actions import Actions
    from gateway.api.server import ApiServer
    from gateway.cli_commands.site_cranes import SiteCranes
    from gateway.north.crane_source import NorthCrane
    from gateway.plc.timing import TimingVerdict
    from gateway.profiles import Profile
    from gateway.service import GatewayService
    from gateway.site import SiteConfig

log = logging.getLogger(__name__)

TOKEN_ENV = "CRANE_GATEWAY_TOKEN"
TOKEN_FILE_ENV = "CRANE_GATEWAY_TOKEN_FILE"
USERS_ENV = "CRANE_GATEWAY_USERS_FILE"
MIN_TOKEN_CHARS = 16
START_AT_ONCE = 4  # cranes whose cycle processes start side by side


def register(commands: argparse._SubParsersAction) -> None:
    run = commands.add_parser(
        "run",
        help="run the gateway: control cycle and REST API",
        description="Every option may be given as CRANE_GATEWAY_<OPTION> in the environment "
        "instead (CRANE_GATEWAY_STATE_DIR for --state-dir); an option given here wins.",
    )
    run.add_argument(
        "--profile",
        default=None,
        help=f"profile TOML file (${env_of('profile')}); changes are saved here unless "
        "there is a state directory",
    )
    run.add_argument(
        "--api",
        default=None,
        metavar="HOST:PORT",
        help=f"listen here (${env_of('api')}, default {DEFAULT_API})",
    )
    run.add_argument(
        "--stop-api",
        default=None,
        metavar="HOST:PORT",
        help=f"the stop door: a listener of its own serving only POST /api/v1/stop and GET "
        f"/api/v1/health, which a flood of the API's port cannot slow (${env_of('stop_api')}, "
        f"default {STOP_API_AUTO}: {STOP_API_HOST} at the API's port + 1; {STOP_API_OFF}: none)",
    )
    run.add_argument(
        "--token-file",
        default=None,
        help=f"API token file (else ${TOKEN_ENV} or ${TOKEN_FILE_ENV})",
    )
    run.add_argument(
        "--users",
        type=Path,
        default=None,
        metavar="FILE",
        help=f"named tokens with roles, re-read when it changes (${env_of('users_file')}); "
        "see 'crane-gateway token'",
    )
    run.add_argument(
        "--audit-log",
        type=Path,
        default=None,
        metavar="FILE",
        help="append-only JSON lines of every command and change "
        f"(${env_of('audit_log')}, default: crane-gateway-audit.jsonl next to the working "
        "profile, so in the state directory when there is one)",
    )
    run.add_argument(
        "--site",
        type=Path,
        default=None,
        metavar="SITE.toml",
        help=f"site file (${env_of('site')}): the OPC UA server ([north.opcua]) and the MQTT "
        "Sparkplug B session ([north.mqtt]) the host serves beside its cranes; off unless it "
        "turns them on",
    )
    run.add_argument(
        "--profiles-dir",
        default=None,
        help=f"profiles listed by the API (${env_of('profiles_dir')}, default: the profile's "
        "folder)",
    )
    run.add_argument(
        "--state-dir",
        default=None,
        help=f"writable folder for the working profile and the audit log "
        f"(${env_of('state_dir')}, else systemd's $STATE_DIRECTORY): the profile is then "
        "only read, to seed it",
    )
    logs.add_arguments(run)
    run.set_defaults(handler=run_gateway)


def parse_listen(text: str) -> tuple[str, int]:
    """'HOST:PORT' or '[v6]:PORT' -> (host, port)."""
    try:
        return _parse_listen(text)
    except ValueError as error:
        raise ValueError(f"--api {error}") from None


def _read_token_file(path: str) -> str:
    token = Path(path).read_text(encoding="utf-8").strip()
    if not token:
        raise ValueError(f"API token file {path} is empty")
    return token


def resolve_token(token_file: str | None, environ: Mapping[str, str]) -> str | None:
    if token_file:
        token = _read_token_file(token_file)
    elif environ.get(TOKEN_ENV, "").strip():
        token = environ[TOKEN_ENV].strip()
    elif environ.get(TOKEN_FILE_ENV):
        token = _read_token_file(environ[TOKEN_FILE_ENV])
    else:
        return None
    if len(token) < MIN_TOKEN_CHARS:
        raise ValueError(
            f"the API token has {len(token)} characters, use at least {MIN_TOKEN_CHARS} "
            "(for example: python -c 'import secrets; print(secrets.token_urlsafe(32))')"
        )
    return token


def resolve_users(users: Path | None) -> Path | None:
    """The token file (flag or environment); it must exist at start (later it may change,
    or even vanish)."""
    if users is not None:
        from gateway.tokens import read_token_file

        read_token_file(users)  # FileNotFoundError or ValueError: one line, exit 2
    return users


@contextmanager
def _exit_on_signals(server: ApiServer, received: list[int] | None = None) -> Iterator[None]:
    """SIGINT/SIGTERM begin a graceful shutdown, before, during and after uvicorn serves;
    ``received``, if given, collects them (the first decides the exit status).

    uvicorn installs its own handlers while it serves and, once shut down, re-raises the
    signal it caught to the handlers it found: these, so that the re-raised SIGTERM does
    not kill the process before the control cycle has been stopped in order.
    """

    def on_signal(signum: int, _frame: object) -> None:
        if received is not None:
            received.append(signum)
        server.request_exit()

    signals = (signal.SIGINT, signal.SIGTERM)
    previous = {sig: signal.signal(sig, on_signal) for sig in signals}
    try:
        yield
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)


@contextmanager
def _listening(host: str, port: int, option: str) -> Iterator[None]:
    """A socket that cannot be bound is one line: exit 3 if the port is taken, else 2."""
    try:
        yield
    except OSError as error:
        message = f"cannot listen on {host}:{port} ({option}): {error.strerror or error}"
        if is_address_in_use(error):
            raise AddressInUse(message) from None
        raise ValueError(message) from None


def _timing_refusals(
    services: Mapping[str, GatewayService],
    start_timing: Callable[[Profile], TimingVerdict | None],
) -> list[str]:
    """Each crane's timing against its PLC's measured answer; what any refuses, by crane."""
    refusals: list[str] = []
    for name, service in services.items():
        timing = start_timing(service.profile)
        if timing is not None and timing.refusals:
            who = f"crane {name}: " if len(services) > 1 else ""
            refusals.extend(f"{who}{refusal}" for refusal in timing.refusals)
    return refusals


def _start_cranes(services: Mapping[str, GatewayService], started: list[GatewayService]) -> None:
    """Start every crane's cycle, ``START_AT_ONCE`` at a time, each appended to ``started``
    once it runs; RuntimeFailure naming the first crane that did not start (the others
    started are in ``started``, for the caller to stop). One after another, 20 cranes took
    100 s here: each start is a fresh interpreter's imports and the first cycle, mostly
    waiting on the other core's work."""
    several = len(services) > 1
    with ThreadPoolExecutor(START_AT_ONCE, thread_name_prefix="crane-start") as pool:
        starting = {name: pool.submit(service.start) for name, service in services.items()}
    failures = []
    for name, future in starting.items():
        error = future.exception()
        if error is None:
            started.append(services[name])
        elif isinstance(error, RuntimeError):
            failures.append(f"crane {name}: {error}" if several else str(error))
        else:
            raise error
    if failures:
        raise RuntimeFailure("; ".join(failures))


def _stop_cranes(started: list[GatewayService]) -> None:
    """Stop every started crane's cycle in order (safe outputs, link closed), side by side:
    one after another, the last of twenty would stop seconds after the first."""
    with ThreadPoolExecutor(max(1, len(started)), thread_name_prefix="crane-stop") as pool:
        list(pool.map(lambda service: service.stop(), started))


def _print_banner(server: ApiServer, cranes: SiteCranes, read_only: bool) -> None:
    """Where everything listens: a line per crane on a site of several, then the API's."""
    from gateway.api.auth import API_PREFIX

    access = "read-only (no API token)" if read_only else "PUT/POST need the bearer token"
    served = (
        f"API on {server.url}{API_PREFIX} ({access}), docs {server.url}/docs, "
        f"{_door_line(server, API_PREFIX)}"
    )
    if not cranes.several:
        service = next(iter(cranes.services.values()))
        served = f"profile '{service.profile.name}' ({service.profile_path}), {served}"
    for name, service in cranes.services.items() if cranes.several else ():
        print(
            f"crane-gateway: crane {name}: profile '{service.profile.name}' "
            f"({service.profile_path}), API on {server.url}{API_PREFIX}/cranes/{name}, "
            f"page {server.url}/cranes/{name}/",
            flush=True,
        )
    print(f"crane-gateway: {served}", flush=True)


def _door_line(server: ApiServer, prefix: str) -> str:
    if server.door is None:
        return f"no stop door ({flag_of('stop_api')} {STOP_API_OFF})"
    return f"stop door on {server.door.url}{prefix}/stop and /health"


async def _serve(
    server: ApiServer, site: SiteConfig, cranes: list[NorthCrane], actions: Actions
) -> None:
    """The API, with the site's northbound views around it (started first, stopped last).
    Without any, their libraries (asyncua's server, MQTT) are never imported."""
    if not site.serves_north:
        await server.serve()
        return
    from gateway.north.views import north_views

    async with north_views(site.north, cranes, actions) as started:
        for line in started:
            print(f"crane-gateway: {line}", flush=True)
        await server.serve()


def run_gateway(args: argparse.Namespace) -> int:
    settings = load_settings(
        {
            "profile": args.profile,
            "api": args.api,
            "stop_api": args.stop_api,
            "token_file": args.token_file,
            "users_file": args.users,
            "profiles_dir": args.profiles_dir,
            "state_dir": args.state_dir,
            "audit_log": args.audit_log,
            "site": args.site,
            "log_level": args.log_level,
            "log_format": args.log_format,
        }
    )
    logs.configure(settings.log_level, settings.log_format)
    host, port = settings.listen
    door_at = settings.stop_listen
    token_file = args.token_file or (None if settings.token else settings.token_file)
    token = resolve_token(str(token_file) if token_file else None, os.environ)
    users = resolve_users(settings.users_file)
    for listen in [(host, port), *([door_at] if door_at else [])]:
        if token is None and users is None and not is_loopback(listen[0]):
            raise ValueError(
                f"refusing to listen on {listen[0]}:{listen[1]} without an API token: set "
                f"{TOKEN_ENV} or {TOKEN_FILE_ENV}, or pass --token-file or --users (or listen "
                "on 127.0.0.1)"
            )
    # Imported here: the offline commands (plan, compare) need no web server.
    from gateway.api.access import SiteAccess
    from gateway.api.actions import Actions
    from gateway.api.app import create_crane_app
    from gateway.api.server import ApiServer
    from gateway.api.site_app import SiteApp
    from gateway.api.site_index import create_site_index
    from gateway.api.stop_door import StopDoor
    from gateway.cli_commands.site_cranes import site_cranes
    from gateway.control.realtime import freeze_heap
    from gateway.events import EventLog
    from gateway.health import cycle_alive
    from gateway.north.crane_source import NorthCrane
    from gateway.plc.timing_probe import start_timing
    from gateway.sd_notify import SystemdNotifier
    from gateway.site import site_from

    site = site_from(settings.site, os.environ)
    # Validated and planned here, once: a stale table is a configuration error (exit 2)
    # before any process starts, and each cycle process takes the result as it is.
    cranes = site_cranes(settings, site)
    services = cranes.services
    access = SiteAccess.open(token, users, cranes.audit_file)
    apps = {
        name: create_crane_app(
            service,
            Path(settings.profiles_dir or service.profile_path.parent),
            access,
            crane=name if cranes.from_site else "",
        )
        for name, service in services.items()
    }
    # Each crane's north commands recorded as its REST ones: its events, its audit lines.
    north = [
        NorthCrane(name, service, apps[name].state.api.actions)
        for name, service in services.items()
    ]
    app = SiteApp(apps, create_site_index(services))
    with _listening(host, port, "--api"):
        server = ApiServer(app, host, port)
    if door_at is not None:
        try:
            with _listening(*door_at, "--stop-api"):
                server.door = StopDoor(app, *door_at)
        except BaseException:
            server.close()
            raise
    refusals = _timing_refusals(services, start_timing)  # the ports are ours: PLCs next
    if refusals:
        server.close()
        raise ExitError(f"timing refused: {'; '.join(refusals)}", ExitCode.CONFIG)
    # systemd restarts the whole site when this stops: while one crane's cycle is down
    # (CycleHost restarts it) the others run on, so only a site without any is "dead".
    notifier = SystemdNotifier(
        served=lambda: server.server.started,
        alive=lambda: any(cycle_alive(service.snapshot()) for service in services.values()),
    )
    received: list[int] = []
    started: list[GatewayService] = []
    try:
        with _exit_on_signals(server, received):
            if cranes.planner is not None:
                cranes.planner.start()  # warms up while the cranes start
            _start_cranes(services, started)
            _print_banner(server, cranes, read_only=not (token or users))
            notifier.start()
            # A full collection of the API process's heap (the libraries, the app, the
            # profile and its tables: some 150 000 objects) holds the GIL 60-75 ms here,
            # the stop door's thread included; frozen, it walks only what came since.
            log.info("API process: gc %s", freeze_heap(True))
            # What the views record of their own (none of a crane's: each has its own).
            views = Actions(EventLog(), access.audit)
            asyncio.run(_serve(server, site, north, views))
    finally:
        notifier.stop()
        server.close()
        _stop_cranes(started)
        if cranes.planner is not None:
            cranes.planner.stop()
    print("crane-gateway: stopped", flush=True)
    return for_signal(received[0]) if received else 0
