"""`crane-gateway init`: a profile for a new crane, from flags or prompts.

Copying a bundled profile and editing it carries another crane along: its payloads, its
tables, its simulator, comments that describe it. `init` writes only what the integrator
gave (the crane, its rope range, speed and acceleration, its payload and rigging, the
drive's Hz per m/s, the PLC's address) and one of the bundled maps as the data path
(``--map``): the map's signals and registers, never the crane around it, the soft-PLC's
evaluation registers or its comments. The gateway's own defaults fill the rest ([shaping]
erl, [control] timings), written out so the integrator sees what runs.

The file is validated before it is written, every problem named by the flag it came
from, so what `init` writes loads and passes `crane-gateway check`; it has no table yet
(`crane-gateway erl solve` is the next step). An existing file is refused unless
``--force``. A value not given as a flag is asked for when stdin is a terminal (or with
``--prompt``); otherwise the missing flags are named and nothing is written.
"""

from __future__ import annotations

import argparse
import sys
import tomllib
from collections.abc import Callable
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any
from urllib.parse import urlsplit

import tomlkit
from pydantic import ValidationError

from gateway.atomic_file import atomic_write_text
from gateway.exit_codes import ExitCode, ExitError
from gateway.profiles import ControlConfig, Profile
from gateway.validation_report import problems

# --map: the bundled profile each data path is taken from, by transport.
MAPS: dict[str, dict[str, str]] = {
    "gateway": {"modbus": "lab-rig-modbus.toml", "opcua": "lab-rig-opcua.toml"},
    "sinamics": {"modbus": "sinamics-stw1-template.toml"},
    "delta": {"modbus": "delta-vfd-template.toml"},
}
MAP_HELP = (
    "gateway: the gateway's own map (holding registers 0-15, or its OPC UA nodes); "
    "sinamics: a PLC passing SINAMICS STW1/HSW (telegram 1) through; delta: a PLC mirroring "
    "a Delta VFD's 2000H block (Modbus only)"
)
EVALUATION = "sensors"  # the soft-PLC's swing-angle registers: no real PLC serves them
MODBUS_PORT = 502


@dataclass(frozen=True)
class Question:
    """One value of the crane: its flag, where it goes in the profile, how to ask for it."""

    dest: str
    flag: str
    location: tuple[str, str]
    prompt: str


CRANE_QUESTIONS = (
    Question("l1_min", "--l1-min", ("crane", "l1_min"), "shortest hoist rope in service, m"),
    Question("l1_max", "--l1-max", ("crane", "l1_max"), "longest hoist rope in service, m"),
    Question("v_max", "--v-max", ("crane", "v_max"), "trolley cruise speed, m/s"),
    Question("a_max", "--a-max", ("crane", "a_max"), "trolley acceleration the drive allows, m/s2"),
    Question("payload_length", "--payload-length", ("crane", "l_p"), "payload length, m"),
    Question("payload_mass", "--payload-mass", ("crane", "m2"), "payload mass, kg"),
    Question("hook_mass", "--hook-mass", ("crane", "m1"), "hook block mass, kg"),
    Question(
        "sling",
        "--sling",
        ("crane", "l_2"),
        "sling length, hook to one end of the payload, m (or --hook-to-payload)",
    ),
    Question(
        "hz_per_mps", "--hz-per-mps", ("inverter", "hz_per_mps"), "drive Hz per m/s of trolley"
    ),
)
CRANE_ORDER = ("l_p", "l_2", "l_h", "m1", "m2", "g", "l1_min", "l1_max", "v_max", "a_max")
OTHER_FLAGS = {
    ("crane", "l_h"): "--hook-to-payload",
    ("crane", "g"): "--g",
    ("inverter", "max_frequency_hz"): "--max-frequency-hz",
    ("inverter", "rated_frequency_hz"): "--rated-frequency-hz",
    ("inverter", "drive_max_frequency_hz"): "--drive-max-frequency-hz",
    ("inverter", "ramp_time_s"): "--ramp-time-s",
    ("name",): "--name",
    ("plc",): "--address",
}


def register(commands: argparse._SubParsersAction) -> None:
    init = commands.add_parser(
        "init",
        help="write a profile for a new crane (flags, or prompts on a terminal)",
        description="Write a new profile with only this crane in it: the values given, one "
        "of the bundled maps, the gateway's defaults. Next: crane-gateway check, then "
        "crane-gateway erl solve.",
    )
    init.add_argument("--profile", required=True, help="the profile file to write")
    init.add_argument("--force", action="store_true", help="replace an existing file")
    init.add_argument(
        "--prompt",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="ask for values not given (default: when stdin is a terminal)",
    )
    init.add_argument("--name", default=None, help="the profile's name (default: the file's)")
    init.add_argument("--description", default="", help="one line about the crane")
    init.add_argument("--transport", choices=("modbus", "opcua"), default="modbus")
    init.add_argument(
        "--address",
        default=None,
        help=f"the PLC: HOST[:PORT] for Modbus TCP (port {MODBUS_PORT}), an opc.tcp:// "
        "endpoint for OPC UA",
    )
    init.add_argument("--unit-id", type=int, default=1, help="Modbus unit id (default 1)")
    init.add_argument("--namespace", default=None, help="OPC UA: the namespace URI of the nodes")
    init.add_argument(
        "--allow-insecure",
        action="store_true",
        help="OPC UA off loopback without security (an isolated network you trust)",
    )
    init.add_argument("--map", choices=tuple(MAPS), default="gateway", help=MAP_HELP)
    for question in CRANE_QUESTIONS:
        init.add_argument(question.flag, dest=question.dest, type=float, help=question.prompt)
    init.add_argument(
        "--hook-to-payload",
        type=float,
        default=None,
        help="instead of --sling: vertical distance hook to payload centre line, m",
    )
    init.add_argument("--g", type=float, default=9.81, help="gravity, m/s2 (default 9.81)")
    init.add_argument(
        "--max-frequency-hz",
        type=float,
        default=50.0,
        help="highest setpoint the drive may get (default 50 Hz)",
    )
    init.add_argument(
        "--rated-frequency-hz",
        type=float,
        default=50.0,
        help="the motor's rated frequency, from the drive's parameters (default 50 Hz)",
    )
    init.add_argument(
        "--drive-max-frequency-hz",
        type=float,
        default=50.0,
        help="the drive's own maximum frequency parameter (default 50 Hz)",
    )
    init.add_argument(
        "--ramp-time-s",
        type=float,
        default=1.0,
        help="the drive's ramp time from 0 to its maximum frequency, the longer of up and "
        "down (default 1 s)",
    )
    init.add_argument("--payload-name", default="payload 0", help="what payload 0 is called")
    init.set_defaults(handler=run_init)


def _ask(prompt: str, read: Callable[[str], str]) -> float:
    """A number from the user; asked again until it is one."""
    while True:
        try:
            text = read(f"{prompt}: ")
        except EOFError:
            raise ExitError(f"no answer for '{prompt}'", ExitCode.CONFIG) from None
        try:
            return float(text)
        except ValueError:
            print(f"'{text.strip()}' is not a number", file=sys.stderr)


def _interactive(args: argparse.Namespace) -> bool:
    return sys.stdin.isatty() if args.prompt is None else bool(args.prompt)


def _answers(args: argparse.Namespace, read: Callable[[str], str]) -> dict[str, float]:
    """The crane's numbers: flags, then prompts (if allowed) for the ones not given."""
    interactive = _interactive(args)
    answers: dict[str, float] = {}
    missing = [] if args.address is not None or interactive else ["--address"]
    for question in CRANE_QUESTIONS:
        value = getattr(args, question.dest)
        if value is None and question.dest == "sling" and args.hook_to_payload is not None:
            continue
        if value is None and interactive:
            value = _ask(question.prompt, read)
        if value is None:
            missing.append(question.flag)
        else:
            answers[question.dest] = value
    if missing:
        raise ExitError(
            f"missing {', '.join(missing)} (or run on a terminal, or with --prompt, to be asked)",
            ExitCode.CONFIG,
        )
    return answers


def _template_map(transport: str, map_name: str) -> tuple[dict[str, Any], dict[str, Any]]:
    """The map of the bundled profile ``map_name`` stands for, and its [inverter]."""
    name = MAPS[map_name].get(transport)
    if name is None:
        raise ValueError(f"--map {map_name}: a Modbus map; use --map gateway with {transport}")
    data = tomllib.loads(resources.files("plc_profiles").joinpath(name).read_text("utf-8"))
    link = dict(data["plc"][transport])
    link.pop(EVALUATION, None)
    return link, data.get("inverter", {})


def _host_port(address: str) -> tuple[str, str]:
    """'host', 'host:502', '[v6]:502' or a bare IPv6 address -> (host, port text)."""
    if address.startswith("["):
        host, _, rest = address[1:].partition("]")
        return host, rest.removeprefix(":")
    if address.count(":") == 1:
        host, _, port = address.partition(":")
        return host, port
    return address, ""


def _link(args: argparse.Namespace, link: dict[str, Any], read: Callable[[str], str]) -> None:
    """Point the template's map at the integrator's PLC."""
    address = args.address
    if address is None and _interactive(args):
        try:
            address = read("PLC address (HOST[:PORT], or opc.tcp://... for OPC UA): ").strip()
        except EOFError:
            address = None
    if not address:
        raise ExitError("missing --address (the PLC)", ExitCode.CONFIG)
    if args.transport == "modbus":
        host, port = _host_port(address)
        try:
            link["port"] = int(port) if port else MODBUS_PORT
        except ValueError:
            raise ValueError(f"--address {address}: expected HOST[:PORT]") from None
        link["host"], link["unit_id"] = host, args.unit_id
        return
    if urlsplit(address).scheme != "opc.tcp":
        raise ValueError(f"--address {address}: an OPC UA endpoint is opc.tcp://HOST:PORT/...")
    link["endpoint"] = address
    if args.namespace:
        link["namespace"] = args.namespace
    # Policy None: the map refuses it off loopback unless allow_insecure, naming why.
    link["security"] = {"policy": "None", "mode": "None"}
    if args.allow_insecure:
        link["security"]["allow_insecure"] = True


def build_profile(args: argparse.Namespace, read: Callable[[str], str] = input) -> dict[str, Any]:
    """The new profile as plain TOML data, validated; ExitError naming every problem."""
    answers = _answers(args, read)
    link, template_inverter = _template_map(args.transport, args.map)
    _link(args, link, read)
    given = {q.location[1]: answers[q.dest] for q in CRANE_QUESTIONS if q.dest in answers}
    if args.hook_to_payload is not None:
        given["l_h"] = args.hook_to_payload
    given["g"] = args.g
    crane = {key: given[key] for key in CRANE_ORDER if key in given}
    data: dict[str, Any] = {
        "name": args.name or Path(args.profile).stem,
        **({"description": args.description} if args.description else {}),
        "payload_name": args.payload_name,
        "crane": crane,
        "shaping": {"method": "erl"},
        "inverter": {
            "hz_per_mps": answers["hz_per_mps"],
            "max_frequency_hz": args.max_frequency_hz,
            "rated_frequency_hz": args.rated_frequency_hz,
            "drive_max_frequency_hz": args.drive_max_frequency_hz,
            "ramp_time_s": args.ramp_time_s,
            "direction": template_inverter.get("direction", "reverse_bit"),
        },
        "control": ControlConfig().model_dump(),
        "plc": {"transport": args.transport, args.transport: link},
    }
    try:
        Profile.model_validate(data)
    except ValidationError as error:
        found = problems(error.errors(include_url=False), Profile)
        raise ExitError(
            "refused, nothing written: " + "; ".join(_with_flags(found)), ExitCode.CONFIG
        ) from None
    return data


def _with_flags(lines: list[str]) -> list[str]:
    """'crane.v_max: ...' -> 'crane.v_max (--v-max): ...', where a flag gave the value."""
    flags = {".".join(q.location): q.flag for q in CRANE_QUESTIONS}
    flags |= {".".join(location): flag for location, flag in OTHER_FLAGS.items()}
    named = []
    for line in lines:
        where = line.split(":", 1)[0]
        flag = next(
            (f for loc, f in flags.items() if where == loc or where.startswith(loc + ".")), None
        )
        named.append(line.replace(where, f"{where} ({flag})", 1) if flag else line)
    return named


HEADER = """\
Written by crane-gateway init for this crane only: nothing in it describes another crane.
Next: crane-gateway check --profile {path}
      crane-gateway erl solve --profile {path}   (the table the erl method runs on)
Set plc_watchdog_s to the PLC's own watchdog on the gateway heartbeat, and the drive's ramp
at least as fast as a_max (docs/commissioning.md)."""


def profile_text(data: dict[str, Any], path: str) -> str:
    """The TOML text: the header, the values, each map entry on a line of its own."""
    document = tomlkit.document()
    for line in HEADER.format(path=path).splitlines():
        document.add(tomlkit.comment(line))
    for key, value in data.items():
        document.add(key, _item(value))
    return tomlkit.dumps(document)


def _item(value: Any) -> Any:
    if isinstance(value, dict):
        table = tomlkit.table()
        for key, sub in value.items():
            table.add(key, _item(sub))
        return table
    if isinstance(value, list) and value and all(isinstance(v, dict) for v in value):
        array = tomlkit.array()
        for entry in value:
            inline = tomlkit.inline_table()
            inline.update(entry)
            array.append(inline)
        return array.multiline(True)
    return value


def run_init(args: argparse.Namespace) -> int:
    target = Path(args.profile)
    if target.exists() and not args.force:
        raise ExitError(f"{target} exists: give --force to replace it", ExitCode.CONFIG)
    data = build_profile(args)
    atomic_write_text(target, profile_text(data, str(target)))
    print(f"wrote {target} ({data['name']}, {args.transport}, map {args.map})")
    print(f"next: crane-gateway check --profile {target}")
    return 0
