"""`crane-sim`: run the soft-PLC in real time behind Modbus TCP and/or OPC UA.

    crane-sim --profile plc_profiles/lab-rig-modbus.toml [--modbus 127.0.0.1:5020]
              [--opcua opc.tcp://127.0.0.1:4840/crane] [--maps-from OTHER_PROFILE]
              [--scenario FILE] [--record out.csv] [--speed 1.0] [--duration S]
              [--api 127.0.0.1:8020] [--opcua-secure DIR [--opcua-user NAME]] [--payload ID]
    crane-sim --crane NAME=PROFILE[@HOST:PORT] [--crane NAME2=PROFILE2[@HOST:PORT] ...]
              [--speed 1.0] [--duration S]

Servers: ``--modbus`` and ``--opcua`` may be given together; with neither, the profile's own
transport is served on its map's port or endpoint. Every listener binds 127.0.0.1 unless an
address says otherwise (a profile's map names the PLC the *gateway* talks to, which is not
an address this machine can bind). A server's map comes from ``--profile`` or, when that
profile lacks it, from the first ``--maps-from`` profile that has it: the lab rig's Modbus
and OPC UA maps live in two profiles. Port 0 binds a free port; each listener, once bound,
prints the port it got on stdout ("crane-sim: Modbus TCP on 127.0.0.1:PORT", "... OPC UA
on URL", "... operator API on http://HOST:PORT/docs"), which is how a parent learns it.

``--opcua-secure DIR`` serves Basic256Sha256 SignAndEncrypt only, with the certificates in
DIR (generated there if absent: ``plc.der``/``plc.pem`` for the server and
``gateway.der``/``gateway.pem`` for the gateway); ``--opcua-user NAME`` admits that user
only, with the password from the environment variable CRANE_SIM_OPCUA_PASSWORD (never on
the command line, where other users could read it).

Every travel axis of the profile is simulated (a ``[bridge]``'s by ``[simulator.bridge]``, a
further ``[axes.<name>]``'s by ``[simulator.axes.<name>]``), served over its map rows.

Several cranes in one process (``--crane``, repeated; instead of ``--profile``): each
its own soft-PLC and Modbus TCP server (its profile's map; 127.0.0.1 at the map's port
unless the crane says ``@HOST:PORT``), all paced by one clock (`sim_plant.fleet`), each
announced as "crane-sim: crane NAME Modbus TCP on HOST:PORT". Names are 1-40 letters,
digits, ``_`` or ``-``, each once. The options that configure one crane's run (servers,
scenario, recording, operator API, payload) belong to ``--profile``'s form. A crane whose
tick raises is logged and stops serving; the others run on (exit status 4 once none is
left).

``--payload ID`` hangs that payload of the profile on the hook at the start instead of
``[simulator] payload_id``; scenarios and the operator API change it later.

The run ends with the scenario's ``end``, after ``--duration`` simulated seconds, or on
Ctrl-C / SIGTERM; servers are stopped and the recording is flushed in every case. Exit
statuses are the gateway's (``gateway.exit_codes``): 0 at the end of the run, 2 for a bad
command line, profile or scenario, 3 when a port to listen on is taken, 130 / 143 after
SIGINT / SIGTERM.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import gc
import os
import signal
import socket
import sys
from collections.abc import Awaitable, Iterator, Sequence
from pathlib import Path
from typing import Literal, overload
from urllib.parse import urlsplit, urlunsplit

import uvicorn

from gateway import exit_codes, logs
from gateway.plc.maps import ModbusMap, OpcUaMap
from gateway.profiles import Profile, ProfileError, load_profile
from gateway.version import gateway_version
from sim_plant.clock import RealTimeClock
from sim_plant.config import SimConfig, SimConfigError, sim_config_from_profile
from sim_plant.crane_spec import CraneSpec, duplicate_names, parse_crane
from sim_plant.drive_models import register_problem
from sim_plant.fleet import CraneSetupError, Fleet, PreparedCrane, prepare, serve
from sim_plant.modbus_server import serve_modbus
from sim_plant.opcua_security import ServerSecurity, generate_certificates
from sim_plant.opcua_server import serve_opcua
from sim_plant.operator_api import create_app
from sim_plant.recorder import Recorder
from sim_plant.rigging import no_such_payload
from sim_plant.scenario import ScenarioError, load_scenario
from sim_plant.softplc import Publisher, SoftPlc

LOOPBACK = "127.0.0.1"
PASSWORD_ENV = "CRANE_SIM_OPCUA_PASSWORD"
# OPC UA nodes are refreshed this often in wall time: a 20 ms gateway cycle then reads
# values at most a quarter cycle old, without pushing every 1 ms tick through asyncua.
OPCUA_PUBLISH_WALL_S = 0.005


class UsageError(ValueError):
    """A command line that cannot be run; the message says why in one line."""


def host_port(text: str, default_host: str = LOOPBACK) -> tuple[str, int]:
    """'HOST:PORT' or 'PORT' -> (host, port)."""
    host, sep, port = text.rpartition(":")
    if not sep:
        host, port = default_host, text
    if not port.isdigit() or not 0 <= int(port) <= 65535:
        raise argparse.ArgumentTypeError(f"'{text}' is not HOST:PORT")
    return host.strip("[]") or default_host, int(port)


def opc_url(text: str) -> str:
    if not text.startswith("opc.tcp://") or urlsplit(text).port is None:
        raise argparse.ArgumentTypeError(f"'{text}' is not opc.tcp://HOST:PORT[/PATH]")
    return text


def positive(text: str) -> float:
    value = float(text)
    if not value > 0:
        raise argparse.ArgumentTypeError(f"must be positive, got {text}")
    return value


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="crane-sim", description="Soft-PLC plant simulator of the crane-gateway project"
    )
    parser.add_argument("--version", action="version", version=f"%(prog)s {gateway_version()}")
    cranes = parser.add_mutually_exclusive_group(required=True)
    cranes.add_argument("--profile", type=Path, help="crane profile (TOML)")
    cranes.add_argument(
        "--crane",
        type=parse_crane,
        action="append",
        metavar="NAME=PROFILE[@HOST:PORT]",
        help="simulate this crane too, over Modbus (repeat for more; instead of --profile)",
    )
    parser.add_argument("--modbus", type=host_port, metavar="HOST:PORT", help="serve Modbus TCP")
    parser.add_argument("--opcua", type=opc_url, metavar="URL", help="serve OPC UA")
    parser.add_argument(
        "--maps-from",
        type=Path,
        action="append",
        default=[],
        metavar="PROFILE",
        help="take a server's map from this profile when --profile has none",
    )
    parser.add_argument("--scenario", type=Path, help="operator scenario (TOML)")
    parser.add_argument("--record", type=Path, metavar="CSV", help="record the run to CSV")
    parser.add_argument("--speed", type=positive, default=1.0, help="times faster than real time")
    parser.add_argument("--duration", type=positive, metavar="S", help="simulated seconds to run")
    parser.add_argument("--api", type=host_port, metavar="HOST:PORT", help="serve operator REST")
    parser.add_argument("--opcua-secure", type=Path, metavar="DIR", help="certificates directory")
    parser.add_argument("--opcua-user", metavar="NAME", help=f"password in ${PASSWORD_ENV}")
    parser.add_argument(
        "--payload", type=int, metavar="ID", help="payload on the hook at the start"
    )
    logs.add_arguments(parser)
    return parser


def _sim_config(args: argparse.Namespace, profile: Profile) -> SimConfig:
    """The profile's [simulator] table, with --payload in place of its payload_id."""
    config = sim_config_from_profile(profile, str(args.profile))
    if args.payload is None:
        return config
    problem = no_such_payload(args.payload, profile.payload_ids)
    if problem is not None:
        raise UsageError(f"--payload {args.payload}: {problem}")
    return config.model_copy(update={"payload_id": args.payload})


@overload
def _map(kind: Literal["modbus"], profile: Profile, others: Sequence[Path]) -> ModbusMap: ...
@overload
def _map(kind: Literal["opcua"], profile: Profile, others: Sequence[Path]) -> OpcUaMap: ...
def _map(kind: str, profile: Profile, others: Sequence[Path]) -> ModbusMap | OpcUaMap:
    """The profile's [plc.<kind>] map, else the first --maps-from profile's."""
    for candidate in (profile, *(load_profile(path) for path in others)):
        plc = candidate.plc
        found = getattr(plc, kind) if plc is not None else None
        if found is not None:
            return found
    raise UsageError(f"no [plc.{kind}] map in --profile or --maps-from profiles")


def _loopback_endpoint(endpoint: str) -> str:
    parts = urlsplit(endpoint)
    return urlunsplit(parts._replace(netloc=f"{LOOPBACK}:{parts.port or 4840}"))


def _opcua_security(args: argparse.Namespace) -> ServerSecurity | None:
    """Certificates (generated if missing; blocking, so before the loop starts) and users."""
    if args.opcua_secure is None:
        if args.opcua_user:
            raise UsageError("--opcua-user needs --opcua-secure")
        return None
    directory: Path = args.opcua_secure
    certificate, key = directory / "plc.der", directory / "plc.pem"
    if not (certificate.exists() and key.exists()):
        generate_certificates(directory)
    users: dict[str, str] = {}
    if args.opcua_user:
        password = os.environ.get(PASSWORD_ENV)
        if not password:
            raise UsageError(f"--opcua-user needs the password in ${PASSWORD_ENV}")
        users[args.opcua_user] = password
    return ServerSecurity(certificate=certificate, private_key=key, users=users)


class _EmbeddedApiServer(uvicorn.Server):
    """uvicorn without its signal handlers: Ctrl-C and SIGTERM belong to crane-sim."""

    @contextlib.contextmanager
    def capture_signals(self) -> Iterator[None]:
        yield


async def _run(args: argparse.Namespace, profile: Profile, security: ServerSecurity | None) -> None:
    config = _sim_config(args, profile)
    scenario = (
        load_scenario(args.scenario, profile.crane, profile.payload_ids, profile.axis_names)
        if args.scenario
        else None
    )
    modbus: tuple[str, int] | None = args.modbus
    opcua: str | None = args.opcua
    if modbus is None and opcua is None:
        transport = profile.plc.transport if profile.plc else "modbus"
        if transport == "modbus":
            modbus = (LOOPBACK, _map("modbus", profile, args.maps_from).port)
        else:
            opcua = _loopback_endpoint(_map("opcua", profile, args.maps_from).endpoint)
    modbus_map = _map("modbus", profile, args.maps_from) if modbus else None
    opcua_map = _map("opcua", profile, args.maps_from) if opcua else None
    problem = register_problem(
        config, modbus_map if isinstance(modbus_map, ModbusMap) else None, profile.axis_names
    )
    if problem is not None:
        raise UsageError(f"{args.profile}: {problem}")
    recorder = Recorder(args.record, axes=profile.axis_names) if args.record else None
    sim = SoftPlc.from_profile(profile, config, scenario=scenario, recorder=recorder)
    publishers: list[Publisher] = []
    async with contextlib.AsyncExitStack() as stack:
        if recorder is not None:
            stack.callback(recorder.close)
        if modbus is not None and modbus_map is not None:
            handle = await serve_modbus(sim.image, modbus_map, *modbus, config.modbus)
            stack.push_async_callback(handle.stop)
            print(f"crane-sim: Modbus TCP on {handle.host}:{handle.port}", flush=True)
        if isinstance(opcua_map, OpcUaMap):
            server = await serve_opcua(sim.image, opcua_map, opcua, security)
            stack.push_async_callback(server.stop)
            publishers.append(server.publish)
            print(f"crane-sim: OPC UA on {server.endpoint}", flush=True)
        if args.api is not None:
            host, port = args.api
            # Bound here, not by uvicorn, so that a taken port is an OSError of ours (exit
            # status 3) rather than uvicorn's own exit from inside a task.
            family = socket.AF_INET6 if ":" in host else socket.AF_INET
            listener = socket.create_server((host, port), family=family)
            stack.callback(listener.close)
            api = _EmbeddedApiServer(
                uvicorn.Config(create_app(sim), log_level="warning", log_config=None)
            )
            api_task = asyncio.create_task(api.serve(sockets=[listener]))
            stack.push_async_callback(_stop_api, api, api_task)
            bound = listener.getsockname()[1]  # the one it got, when 0 was asked for
            print(f"crane-sim: operator API on http://{host}:{bound}/docs", flush=True)
        # Everything built so far (libraries, servers, address space) leaves the collector's
        # reach: full collections over asyncua's objects stalled the plant loop 45-105 ms.
        gc.freeze()
        clock = RealTimeClock(args.speed)
        try:
            await sim.run(clock, args.duration, publishers, OPCUA_PUBLISH_WALL_S * args.speed)
        finally:
            print(f"crane-sim: stopped at t = {sim.time_s:.3f} s", flush=True)


# Options of one crane's run, refused beside --crane (their dest, their flag).
_SINGLE_CRANE_ONLY = {
    "modbus": "--modbus",
    "opcua": "--opcua",
    "maps_from": "--maps-from",
    "scenario": "--scenario",
    "record": "--record",
    "api": "--api",
    "opcua_secure": "--opcua-secure",
    "opcua_user": "--opcua-user",
    "payload": "--payload",
}


def _crane_specs(args: argparse.Namespace) -> list[CraneSpec]:
    """The --crane specs, once the command line is known to be a multi-crane one."""
    for dest, flag in _SINGLE_CRANE_ONLY.items():
        if getattr(args, dest) not in (None, []):
            raise UsageError(f"{flag} is for --profile's form; each --crane has its own address")
    specs: list[CraneSpec] = args.crane
    twice = duplicate_names(specs)
    if twice:
        raise UsageError(f"--crane: each crane needs a name of its own: {', '.join(twice)} twice")
    return specs


async def _run_fleet(args: argparse.Namespace, cranes: Sequence[PreparedCrane]) -> None:
    async with contextlib.AsyncExitStack() as stack:
        fleet = Fleet([])
        for crane in cranes:
            served = await serve(crane)
            stack.push_async_callback(served.server.stop)
            fleet.cranes.append(served)
            where = f"{served.server.host}:{served.server.port}"
            print(f"crane-sim: crane {served.name} Modbus TCP on {where}", flush=True)
        gc.freeze()  # as in _run: the built servers and cranes leave the collector's reach
        try:
            await fleet.run(RealTimeClock(args.speed), args.duration)
        finally:
            for served in fleet.cranes:
                plc = served.plc
                state = "failed" if served.failure is not None else "stopped"
                print(
                    f"crane-sim: crane {served.name} {state} at t = {plc.time_s:.3f} s, "
                    f"{plc.stall_count} stalls, worst {plc.worst_stall_ms:.1f} ms"
                )
            sys.stdout.flush()


async def _stop_api(api: uvicorn.Server, task: asyncio.Task[None]) -> None:
    api.should_exit = True
    await task


async def _main_task(run: Awaitable[None]) -> None:
    task = asyncio.current_task()
    assert task is not None
    asyncio.get_running_loop().add_signal_handler(signal.SIGTERM, task.cancel)
    await run


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logs.configure(args.log_level, args.log_format)
    try:
        if args.crane:
            cranes = [prepare(spec) for spec in _crane_specs(args)]
            asyncio.run(_main_task(_run_fleet(args, cranes)))
        else:
            profile = load_profile(args.profile)
            security = _opcua_security(args)
            asyncio.run(_main_task(_run(args, profile, security)))
    except (
        ProfileError,
        SimConfigError,
        ScenarioError,
        UsageError,
        CraneSetupError,
        exit_codes.ExitError,
        OSError,
    ) as error:
        print(f"crane-sim: {error}", file=sys.stderr)
        return exit_codes.exit_status(error)
    except KeyboardInterrupt:
        return exit_codes.SIGINT_STATUS
    except asyncio.CancelledError:  # the SIGTERM handler cancelled the run
        return exit_codes.SIGTERM_STATUS
    return exit_codes.ExitCode.OK


if __name__ == "__main__":
    sys.exit(main())
