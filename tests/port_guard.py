"""No child process is told to bind a port that a test found free.

A port found free (a socket bound to port 0, its number read, the socket closed) and then
handed to another process is free only until that process binds it; on a busy host some
other process took it first now and then ("Address already in use"). A server binds port 0
itself and says which port it got (crane-sim prints it, ``SimulatorProcess`` reads it).

``PortGuard`` checks that, while the suite runs, at every start of a process
(``subprocess.Popen``, which ``asyncio``'s subprocesses use too): every port the command
line asks a server of ours to listen on is 0, one that is taken at that moment (a test
holding it to see the refusal), or one a soft-PLC of this session bound before and now
binds again (a PLC restarting on its port). Any other port free then was picked in
advance. The check is on what is started, not on how the test spelled it, so a helper of
another name or in another module is caught all the same.
"""

from __future__ import annotations

import errno
import itertools
import socket
import subprocess
import tomllib
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any
from urllib.parse import urlsplit

from gateway.demo.simulator import SimulatorProcess

# The options under which our CLIs take an address to listen on (sim_plant/cli.py,
# gateway/cli_commands): crane-sim's servers and operator API, the gateway's API and its
# stop door, the demo's soft-PLC.
LISTEN_OPTIONS = ("--modbus", "--opcua", "--api", "--stop-api", "--sim-port")
SIM_MODULE = "sim_plant.cli"


class PortHandedOver(AssertionError):
    """A process was started to listen on a port that was free: picked in advance."""


def _port(value: str) -> int | None:
    """The port in ``HOST:PORT``, ``PORT`` or ``opc.tcp://HOST:PORT/...``."""
    text = value if "://" in value else f"//{value}" if ":" in value else f"//x:{value}"
    try:
        return urlsplit(text).port
    except ValueError:
        return None


def _profile_ports(path: str) -> Iterator[int]:
    """The ports a profile's maps name: crane-sim serves them when no option says otherwise."""
    try:
        document = tomllib.loads(Path(path).read_text(encoding="utf-8"))
    except (OSError, tomllib.TOMLDecodeError):
        return
    plc = document.get("plc", {})
    if isinstance(plc.get("modbus"), dict) and "port" in plc["modbus"]:
        yield int(plc["modbus"]["port"])
    if isinstance(plc.get("opcua"), dict) and "endpoint" in plc["opcua"]:
        port = _port(str(plc["opcua"]["endpoint"]))
        if port is not None:
            yield port


def listen_ports(argv: Sequence[str]) -> list[int]:
    """Every port ``argv`` asks to be listened on (0: any free one)."""
    args = [str(arg) for arg in argv]
    ports = [
        port
        for option, value in itertools.pairwise(args)
        if option in LISTEN_OPTIONS and (port := _port(value)) is not None
    ]
    serves_its_profile = SIM_MODULE in args and not {"--modbus", "--opcua"} & set(args)
    if serves_its_profile and "--profile" in args[:-1]:
        ports += _profile_ports(args[args.index("--profile") + 1])
    return ports


def is_free(port: int) -> bool:
    """Whether nothing holds ``port`` on loopback right now."""
    with socket.socket() as probe:
        try:
            probe.bind(("127.0.0.1", port))
        except OSError as error:
            if error.errno == errno.EADDRINUSE:
                return False
            raise
    return True


def check(argv: Sequence[str], bound_before: set[int] | frozenset[int] = frozenset()) -> None:
    """Raise PortHandedOver if ``argv`` asks to listen on a port that is free now and not
    one in ``bound_before``."""
    asked = [port for port in listen_ports(argv) if port and port not in bound_before]
    picked = [port for port in asked if is_free(port)]
    if picked:
        raise PortHandedOver(
            f"{' '.join(map(str, argv))}: told to listen on {picked}, free when it was "
            "started: picked in advance (let it bind port 0 and say which port it got)"
        )


class PortGuard:
    """``subprocess.Popen`` checked by ``check`` while installed; the ports each started
    ``SimulatorProcess`` bound are remembered as its own (a restart binds them again)."""

    def __init__(self) -> None:
        self.bound: set[int] = set()
        self._popen = subprocess.Popen.__init__
        self._sim_start = SimulatorProcess.start

    def __enter__(self) -> PortGuard:
        popen_init, sim_start, bound = self._popen, self._sim_start, self.bound

        def popen(process: subprocess.Popen[Any], args: Any, *rest: Any, **kwargs: Any) -> None:
            if isinstance(args, list | tuple):
                check(args, bound)
            popen_init(process, args, *rest, **kwargs)

        def start(sim: SimulatorProcess, *args: Any, **kwargs: Any) -> None:
            sim_start(sim, *args, **kwargs)
            bound.update(p for p in (sim.modbus_port, sim.opcua_port, sim.api_port) if p)

        subprocess.Popen.__init__ = popen  # type: ignore[assignment,method-assign]
        SimulatorProcess.start = start  # type: ignore[method-assign]
        return self

    def __exit__(self, *_exc: object) -> None:
        subprocess.Popen.__init__ = self._popen  # type: ignore[method-assign]
        SimulatorProcess.start = self._sim_start  # type: ignore[method-assign]
