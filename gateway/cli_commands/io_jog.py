"""`crane-gateway io jog`: the trolley at creep speed, each direction in turn, on confirmation.

The checks commissioning engineers make first (``gateway.plc.jog_checks``): does the trolley
go the way it is told, at the frequency per m/s the profile says, and do the speed and
position feedback have the right sign. Nothing else commands the drive meanwhile: a PLC
gives its outputs to one master (the soft-PLC does, ``sim_plant.output_owner``), so the jog
refuses to start while another master's heartbeat moves (a running gateway), and says so.

The jog is the gateway's own link (``ModbusLink``, the map's codecs) writing every
``cycle_s``: the heartbeat moving, run, direction and the setpoint for ``--speed`` (the
profile's scaling, ``gateway.control.scaling.drive_command``), unshaped. Each direction runs
only after the user confirms it (a line "y" on stdin), for ``--seconds`` at most, then run
drops and the trolley ramps to rest. Hold-to-run as a terminal can offer it: a bounded
pulse per confirmation, Ctrl-C (or any failure) ends it at once with run off, and the PLC's
watchdog on the heartbeat stops the drive should this process die. Exit 0 when every check
passed, 2 when one failed, 4 when the jog could not run (no connection, another master).
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import sys
import time

from gateway.control.scaling import drive_command
from gateway.exit_codes import ExitCode, ExitError
from gateway.plc.jog_checks import JogSample, Verdict, jog_verdicts
from gateway.plc.link import LinkError
from gateway.plc.maps import ModbusMap
from gateway.plc.modbus_link import ModbusLink
from gateway.plc.signal_names import TROLLEY
from gateway.plc.signals import AxisOutputs, PlcInputs, PlcOutputs
from gateway.plc.tag_reader import TagReader
from gateway.profiles import Profile, load_profile

OWNER_WATCH_S = 0.5  # a running gateway writes its heartbeat every cycle (20 ms)
RESET_S = 0.3  # fault reset held high: acknowledges a watchdog trip from an earlier master
REST_S = 3.0  # the longest wait for the trolley to come to rest after a jog


def register(actions: argparse._SubParsersAction) -> None:
    jog = actions.add_parser(
        "jog",
        help="creep forward and back on confirmation; check direction, Hz per m/s, feedback",
        description="Jog the trolley at creep speed, each direction after a confirmation "
        "(a line 'y'), and check the direction, the Hz per m/s and the sign of the speed "
        "and position feedback. Refuses while another master's heartbeat moves. "
        "Exit 0: every check passed; 2: one failed; 4: the jog could not run.",
    )
    jog.add_argument("--profile", required=True, help="profile TOML file")
    jog.add_argument("--host", default=None, help="PLC host (default: the profile's)")
    jog.add_argument("--port", type=int, default=None, help="PLC port (default: the profile's)")
    jog.add_argument("--speed", type=float, default=None, help="m/s (default: 10 %% of v_max)")
    jog.add_argument("--seconds", type=float, default=2.0, help="each jog's length (default 2)")
    jog.set_defaults(handler=run_io_jog)


class Jog:
    """The link writing the jog's outputs every cycle, and the inputs it read."""

    def __init__(self, modbus_map: ModbusMap, profile: Profile) -> None:
        self.link = ModbusLink(modbus_map, profile.control)
        self.cycle_s = profile.control.cycle_s
        self.outputs = AxisOutputs()
        self.samples: list[JogSample] = []
        self.recording = False
        self.inputs: PlcInputs | None = None
        self._heartbeat = 0

    async def cycle(self, stop: asyncio.Event) -> None:
        """Read, record, write (heartbeat + the current command) every ``cycle_s``."""
        while not stop.is_set():
            began = time.monotonic()
            with contextlib.suppress(LinkError):
                self.inputs = await self.link.read_inputs()
                if self.recording:
                    axis = self.inputs.axes[TROLLEY]
                    self.samples.append(
                        JogSample(
                            t_s=began,
                            speed_mps=axis.speed_mps,
                            position_m=axis.position_m,
                            drive_frequency_hz=axis.drive_frequency_hz,
                        )
                    )
            await self.write()
            await asyncio.sleep(max(0.0, self.cycle_s - (time.monotonic() - began)))

    async def write(self) -> None:
        self._heartbeat = (self._heartbeat + 1) % 0x10000
        outputs = PlcOutputs(heartbeat=self._heartbeat, axes={TROLLEY: self.outputs})
        with contextlib.suppress(LinkError):
            await self.link.write_outputs(outputs)


def modbus_map_of(profile: Profile, host: str | None, port: int | None) -> ModbusMap:
    """The profile's Modbus map, at ``host``/``port`` where given."""
    if profile.plc is None or profile.plc.transport != "modbus" or profile.plc.modbus is None:
        raise ExitError(
            "io reads a Modbus map: the profile has no [plc] with transport = 'modbus'",
            ExitCode.CONFIG,
        )
    changes = {k: v for k, v in (("host", host), ("port", port)) if v is not None}
    return profile.plc.modbus.model_copy(update=changes)


async def _owner_moving(modbus_map: ModbusMap) -> tuple[int, int] | None:
    """The heartbeat output's two readings if another master moves it, else None."""
    async with TagReader(modbus_map, 1.0) as reader:
        before = await reader.heartbeat()
        await asyncio.sleep(OWNER_WATCH_S)
        after = await reader.heartbeat()
    if before is not None and after is not None and before != after:
        return before, after
    return None


async def _ask(prompt: str) -> str:
    print(prompt, end="", flush=True)
    line = await asyncio.to_thread(sys.stdin.readline)
    return line.strip().lower()


async def _one_direction(
    jog: Jog, profile: Profile, name: str, sign: int, speed: float, seconds: float
) -> list[Verdict] | None:
    """One confirmed jog; its verdicts, or None when skipped."""
    answer = await _ask(
        f"jog {name} at {speed:g} m/s for {seconds:g} s (position should go "
        f"{'up' if sign > 0 else 'down'}): clear the path, then 'y' + Enter "
        "(anything else skips, 'q' quits): "
    )
    if answer == "q":
        raise KeyboardInterrupt
    if answer != "y":
        print(f"{name}: skipped")
        return None
    command = drive_command(speed, sign, profile.inverter)
    jog.samples = []
    jog.recording = True
    jog.outputs = AxisOutputs(
        frequency_setpoint_hz=command.frequency_hz,
        run=True,
        reverse=command.reverse,
        planned_speed_mps=sign * speed,
    )
    await asyncio.sleep(seconds)
    jog.recording = False
    jog.outputs = AxisOutputs()
    rest_until = time.monotonic() + REST_S
    while time.monotonic() < rest_until:
        inputs = jog.inputs
        if inputs is not None and abs(inputs.axes[TROLLEY].speed_mps) < 1e-3:
            break
        await asyncio.sleep(jog.cycle_s)
    verdicts = jog_verdicts(
        jog.samples, sign, abs(command.frequency_hz), profile.inverter.hz_per_mps
    )
    for verdict in verdicts:
        print(verdict.line(name))
    return verdicts


async def _session(modbus_map: ModbusMap, profile: Profile, speed: float, seconds: float) -> bool:
    moving = await _owner_moving(modbus_map)
    if moving is not None:
        raise ExitError(
            f"another master drives the outputs: its heartbeat moved from {moving[0]} to "
            f"{moving[1]} within {OWNER_WATCH_S:g} s; stop the gateway before jogging",
            ExitCode.RUNTIME,
        )
    jog = Jog(modbus_map, profile)
    await jog.link.start()
    stop = asyncio.Event()
    cycling: asyncio.Task[None] | None = None
    try:
        async with asyncio.timeout(5.0):
            while not jog.link.connected:  # noqa: ASYNC110 - the link has no event to await
                await asyncio.sleep(0.01)
        cycling = asyncio.create_task(jog.cycle(stop))
        jog.outputs = AxisOutputs(fault_reset=True)  # acknowledge an earlier master's trip
        await asyncio.sleep(RESET_S)
        jog.outputs = AxisOutputs()
        await asyncio.sleep(RESET_S)  # run seen low before the first jog
        results: list[Verdict] = []
        for name, sign in (("forward", 1), ("reverse", -1)):
            verdicts = await _one_direction(jog, profile, name, sign, speed, seconds)
            results += verdicts or []
        return bool(results) and all(verdict.ok for verdict in results)
    except TimeoutError:
        raise ExitError(f"no connection to {jog.link.peer}", ExitCode.RUNTIME) from None
    finally:
        stop.set()
        if cycling is not None:
            await cycling
        jog.outputs = AxisOutputs()
        if jog.link.connected:
            await jog.write()  # run off, setpoint 0: the last thing written
        await jog.link.close()


def run_io_jog(args: argparse.Namespace) -> int:
    profile = load_profile(args.profile)
    modbus_map = modbus_map_of(profile, args.host, args.port)
    speed = args.speed if args.speed is not None else 0.1 * profile.crane.v_max
    if not 0 < speed <= 0.25 * profile.crane.v_max:
        raise ValueError(f"--speed {speed:g} m/s: creep is above 0 and at most 25 % of v_max")
    try:
        passed = asyncio.run(_session(modbus_map, profile, speed, args.seconds))
    except ConnectionError as error:
        raise ExitError(str(error), ExitCode.RUNTIME) from None
    print(f"io jog: {'every check passed' if passed else 'FAILED'}")
    return ExitCode.OK if passed else ExitCode.CONFIG
