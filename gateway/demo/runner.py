"""`crane-gateway demo`: simulator, gateway and API on loopback, a scenario, a swing table.

The default scenario is the paper's experiment twice: press, cruise 6 s, release with the
profile's anti-sway method, then the same with `none`; the table reports the swing the
simulator measured per transition. With ``--scenario`` the simulator plays that file
instead (timed operator actions, see sim_plant/scenario.py).
"""

from __future__ import annotations

import contextlib
import math
import time
from collections.abc import Callable
from importlib import resources
from pathlib import Path
from typing import Literal

import httpx
import tomlkit
from pydantic import BaseModel

from gateway.codes import GatewayState
from gateway.control.cycle_host import HANG_S
from gateway.control.planner_service import PlannerService
from gateway.demo.simulator import LOOPBACK, SimulatorProcess
from gateway.demo.swing_report import TransitionSwing, load_recording, transition_swings
from gateway.profiles import load_profile
from gateway.service import GatewayService
from gateway.shaping.registry import make_shaper

Protocol = Literal["modbus", "opcua"]
RECORDER_FLUSH_S = 2.5  # the soft-PLC writes its CSV in 2 s batches


class DemoPlan(BaseModel):
    protocol: Protocol = "modbus"
    methods: tuple[str, ...] = ("erl", "none")
    cruise_s: float = 6.0
    settle_s: float = 10.0
    scenario: Path | None = None


def bundled_profile(name: str) -> str:
    """The text of ``plc_profiles/<name>``, from the installed package (its package data):
    the same in an editable install, a wheel and the Docker image."""
    return resources.files("plc_profiles").joinpath(name).read_text(encoding="utf-8")


def demo_profile(protocol: Protocol, workdir: Path, port: int, rig: str = "lab-rig") -> Path:
    """A working copy of the bundled ``rig`` profile for ``protocol`` ("lab-rig",
    "lab-rig-2axis"), pointed at ``port`` (0: left at the bundled port, for ``point_at``
    to set once the soft-PLC has bound one)."""
    target = workdir / f"{rig}-{protocol}.toml"
    target.write_text(bundled_profile(f"{rig}-{protocol}.toml"), encoding="utf-8")
    if port:
        point_at(target, protocol, port)
    load_profile(target)
    return target


def point_at(profile: Path, protocol: Protocol, port: int) -> None:
    """Point the profile's ``protocol`` map at ``port`` on loopback, its other lines as they are."""
    document = tomlkit.parse(profile.read_text(encoding="utf-8"))
    if protocol == "modbus":
        document["plc"]["modbus"]["port"] = port
    else:
        document["plc"]["opcua"]["endpoint"] = f"opc.tcp://{LOOPBACK}:{port}/crane"
    profile.write_text(tomlkit.dumps(document), encoding="utf-8")


def wait_for(condition: Callable[[], bool], timeout_s: float, what: str) -> None:
    deadline = time.monotonic() + timeout_s
    while not condition():
        if time.monotonic() > deadline:
            raise TimeoutError(f"timed out after {timeout_s} s waiting for {what}")
        time.sleep(0.02)


def at_rest(service: GatewayService) -> bool:
    """Idle, or stopped by a fault (which ``play`` then reports)."""
    return service.snapshot().supervisor.state in (GatewayState.IDLE, GatewayState.FAULT)


Notes = Callable[[str], None]
RESETS_AT_REST = 5  # faults latched at rest that are reset before the demo gives up
RESET_WAIT_S = 2.0  # one reset: the 200 ms pulse, the PLC's acknowledge, a few cycles
MOVE_STARTS = 3  # presses answered by a fault (nothing commanded yet) before giving up
START_WAIT_S = 5.0  # a press to the first shaped setpoint, with room for a busy host


def why_faulted(sim: SimulatorProcess, fault_text: str) -> str:
    """The gateway's fault text, and what the soft-PLC knows about its cause."""
    try:
        tripped = bool(sim.state()["watchdog_tripped"])
    except httpx.HTTPError:
        return fault_text
    if not tripped:
        return fault_text
    return (
        f"{fault_text} (the soft-PLC's watchdog tripped: the gateway's heartbeat stood still "
        "longer than the watchdog allows, a stall of this host)"
    )


def clear_start_up_fault(service: GatewayService, note: Notes | None = None) -> list[str]:
    """Reset faults latched at rest until none is left; returns the fault texts reset.

    A host that stalls the gateway for longer than the PLC's 200 ms watchdog, while the
    processes start or between two moves (seen on a loaded 2-core machine, and reproduced
    by freezing the cycle process for 0.4 s), leaves the PLC's watchdog trip latched, and
    the gateway's cycle, running again, latches CYCLE_STALLED. Nothing moved, so an
    operator would press reset and carry on; so does this, again if another stall trips it
    again, at most ``RESETS_AT_REST`` times (a fault whose cause stays, an open e-stop, is
    reported then). While the cycle is still stalled (reported as faulted) no reset could
    act: this waits for it to run again first. ``note`` hears about each reset before it
    is made.
    """
    reset: list[str] = []
    while faulted(service):
        with contextlib.suppress(TimeoutError):  # hung: its replacement's fault is reset
            wait_for(lambda: not service.snapshot().cycle.stalled, HANG_S, "the cycle to run")
        status = service.snapshot().supervisor
        if status.state is not GatewayState.FAULT:
            break
        if len(reset) == RESETS_AT_REST:
            raise RuntimeError(
                f"the gateway stays faulted at rest after {RESETS_AT_REST} resets: "
                f"{status.fault_text}"
            )
        if note is not None:
            note(status.fault_text)
        reset.append(status.fault_text)
        service.request_reset()
        with contextlib.suppress(TimeoutError):  # another stall: the loop resets again
            wait_for(lambda: not faulted(service), RESET_WAIT_S, "the reset")
    return reset


def idle(service: GatewayService) -> bool:
    return service.snapshot().supervisor.state is GatewayState.IDLE


def faulted(service: GatewayService) -> bool:
    return service.snapshot().supervisor.state is GatewayState.FAULT


def check_no_fault(sim: SimulatorProcess, service: GatewayService, during: str) -> None:
    status = service.snapshot().supervisor
    if status.state is GatewayState.FAULT:
        raise RuntimeError(
            f"the gateway faulted during {during}: {why_faulted(sim, status.fault_text)}"
        )


def ready_at_rest(sim: SimulatorProcess, service: GatewayService, note: Notes) -> None:
    """Idle with no fault: faults latched at rest are reset (and said why)."""
    wait_for(lambda: at_rest(service), 15, "the gateway to be at rest")
    clear_start_up_fault(service, lambda text: note(f"{why_faulted(sim, text)} at rest: reset"))
    wait_for(lambda: idle(service), 10, "the gateway to be idle")


def commanded_since(service: GatewayService, seq: int) -> bool:
    """Whether any cycle since ``seq`` sent the drive a setpoint other than 0."""
    return any(s.setpoint_mps != 0.0 for s in service.telemetry.since(seq, limit=1_000_000))


def start_move(sim: SimulatorProcess, service: GatewayService, note: Notes) -> tuple[float, float]:
    """Press forward until the gateway moves; returns (sim time, ``time.monotonic()``) of
    the press that started the move.

    A fault latched before the first setpoint left the drive (a stall that tripped the
    watchdog just then) spoils nothing: the press is released, the fault reset and the
    press repeated, at most ``MOVE_STARTS`` times. Once anything was commanded, a fault
    ends the demo: the swing it leaves is no measurement of the method.
    """
    for _attempt in range(MOVE_STARTS):
        ready_at_rest(sim, service, note)
        time.sleep(0.1)  # buttons seen released for a few cycles, as an operator's would be
        seq = service.telemetry.next_seq()
        pressed = sim.state()["time_s"], time.monotonic()
        sim.operate("press_forward")
        try:  # accelerating (cruising at once with `none`), or a fault
            wait_for(lambda: not idle(service), START_WAIT_S, "the gateway to start the move")
        except TimeoutError as error:
            refusal = service.snapshot().supervisor.refusal_text
            raise RuntimeError(f"{error} (refusal: {refusal})") from None
        if not faulted(service):
            return pressed
        if commanded_since(service, seq):
            check_no_fault(sim, service, "the start of a move")
        sim.operate("release_forward")
        note("a fault latched as the move began, before any setpoint: pressed again")
    raise RuntimeError(f"the gateway faulted at {MOVE_STARTS} presses in a row")


def press_cruise_release(
    sim: SimulatorProcess,
    service: GatewayService,
    method: str,
    cruise_s: float,
    note: Notes = lambda _: None,
) -> float:
    """One press-cruise-release move with ``method``; returns the sim time it started."""
    service.update_profile({"shaping": {"method": method}})
    ready_at_rest(sim, service, note)
    # The payload the gateway plans for (what the PLC reports on the hook), not payload 0.
    payload = service.profile.payload(service.snapshot().supervisor.payload_id)
    if payload is None:
        raise RuntimeError("the soft-PLC carries a payload the profile does not know")
    l1 = sim.state()["inputs"]["rope_length_m"]
    shaper = make_shaper(method, payload.crane, **payload.tables)
    started, pressed_at = start_move(sim, service, note)
    hold_s = shaper.transition(l1).duration + cruise_s
    time.sleep(max(0.0, hold_s - (time.monotonic() - pressed_at)))
    sim.operate("release_forward")
    return started


def scenario_over(sim: SimulatorProcess) -> bool:
    """`crane-sim` exits when its scenario reaches `end`; that counts as over too."""
    if sim.process is None or sim.process.poll() is not None:
        return True
    try:
        return bool(sim.state()["finished"])
    except httpx.HTTPError:
        return sim.process.poll() is not None


def play(
    plan: DemoPlan,
    sim: SimulatorProcess,
    service: GatewayService,
    note: Notes = lambda _: None,
) -> list[tuple[float, str]]:
    """Run the moves; returns (sim time, method) labels for the report. ``note`` hears
    about the faults reset at rest (see ``clear_start_up_fault``)."""
    wait_for(lambda: at_rest(service), 15, "the gateway to connect and be idle")
    labels: list[tuple[float, str]] = []
    if plan.scenario is not None:
        ready_at_rest(sim, service, note)
        labels.append((0.0, service.profile.shaping.method))
        wait_for(lambda: scenario_over(sim), 3600, "the scenario to end")
        return labels
    for number, method in enumerate(plan.methods, start=1):
        labels.append((press_cruise_release(sim, service, method, plan.cruise_s, note), method))
        time.sleep(0.5)
        wait_for(lambda: at_rest(service), 60, "the trolley to come to rest")
        check_no_fault(sim, service, f"move {number} ({method})")
        time.sleep(plan.settle_s)
    return labels


STALL_S = 0.005  # a cycle or simulator tick this late counts as a stall
MOVING_STATES = (GatewayState.ACCELERATING, GatewayState.DECELERATING, GatewayState.STOPPING)


class Stalls(BaseModel):
    """Stalls (> STALL_S) measured during the transitions of a run, in seconds."""

    gateway: list[float]
    simulator: list[float]

    def swing_allowance_deg(self, a_max: float, l_v: float) -> float:
        """Swing the stalls can leave: a setpoint held d too long during an acceleration
        a is a velocity error of area a d^2 / 2, about a d^2 / (2 l_v) rad of swing."""
        return sum(math.degrees(a_max * d * d / (2 * l_v)) for d in self.gateway + self.simulator)

    def describe(self) -> str:
        def part(name: str, values: list[float]) -> str:
            worst = f", worst {max(values) * 1e3:.0f} ms" if values else ""
            return f"{name} {len(values)}{worst}"

        return (
            f"stalls > {STALL_S * 1e3:.0f} ms during transitions: "
            f"{part('gateway', self.gateway)}; {part('simulator', self.simulator)}"
        )


def stalls_during(
    service: GatewayService, sim: SimulatorProcess, since_seq: int, rows: list[TransitionSwing]
) -> Stalls:
    """Late gateway outputs and simulator lag episodes that fall in ``rows``' transitions.

    A gateway stall is how late a cycle's outputs reached the PLC against the cycle's slot:
    a late start and a slow PLC answer delay the new setpoint alike.
    """
    moving = {int(state) for state in MOVING_STATES}
    gateway = [
        s.output_delay_ms / 1e3
        for s in service.telemetry.since(since_seq, limit=1_000_000)
        if s.state in moving and s.output_delay_ms / 1e3 > STALL_S
    ]
    simulator = [
        lag_ms / 1e3
        for t, lag_ms in sim.state()["stalls"]
        if any(r.start_s <= t and t - lag_ms / 1e3 <= r.end_s for r in rows)
    ]
    return Stalls(gateway=gateway, simulator=simulator)


def measure(
    record: Path, labels: list[tuple[float, str]], settle_s: float
) -> list[TransitionSwing]:
    time.sleep(RECORDER_FLUSH_S)
    return transition_swings(load_recording(record), labels, window_s=settle_s)


class DemoRig:
    """Simulator process + gateway service for one protocol, in a working directory."""

    def __init__(
        self,
        protocol: Protocol,
        workdir: Path,
        scenario: Path | None = None,
        port: int = 0,
        rig: str = "lab-rig",
        profile: Path | None = None,
        planner: PlannerService | None = None,
    ) -> None:
        """``port``: the soft-PLC's Modbus or OPC UA port, 0 for the free one it binds
        (``port`` and ``service`` are there once entered); ``rig``: the bundled profile's
        name without its protocol ("lab-rig-2axis": two axes); ``profile``: a working copy
        of another profile instead (its ``protocol`` map is pointed at the soft-PLC);
        ``planner``: a site's shared planner service, started, for the gateway's cycle."""
        self.workdir = workdir
        self.protocol = protocol
        self.port = port
        self.profile = profile or demo_profile(protocol, workdir, port, rig)
        self.record = workdir / "recording.csv"
        modbus = protocol == "modbus"
        self.sim = SimulatorProcess(
            self.profile,
            self.record,
            modbus_port=port if modbus else None,
            opcua_port=None if modbus else port,
            log=workdir / "crane-sim.log",
            scenario=scenario,
        )
        self._planner = planner
        self._service: GatewayService | None = None

    @property
    def service(self) -> GatewayService:
        """The gateway, on the working profile pointed at the port the soft-PLC bound."""
        assert self._service is not None, "the rig's gateway exists once the rig is entered"
        return self._service

    def __enter__(self) -> DemoRig:
        try:
            self.sim.start()
            port = self.sim.modbus_port if self.protocol == "modbus" else self.sim.opcua_port
            assert port, "crane-sim did not say which port it serves"
            self.port = port
            point_at(self.profile, self.protocol, port)
            self._service = GatewayService(self.profile, planner=self._planner)
            self._service.start()
        except BaseException:  # a failed start (or Ctrl-C during it) leaves no process
            self.__exit__()
            raise
        return self

    def __exit__(self, *_exc: object) -> None:
        if self._service is not None:
            self._service.stop()
        self.sim.close()
