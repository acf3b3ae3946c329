"""The fault matrix: each way a PLC can fail, what the gateway does about it, and how fast.

Each case runs the whole gateway (``GatewayService``: profile, link, cycle thread) against a
PLC on 127.0.0.1 whose inputs the test sets: the broken PLC of ``tests/broken_plc.py`` over
Modbus, the soft-PLC's own OPC UA server over OPC UA (for the failures OPC UA can have). A
move is started, the failure injected, and then the case checks

- the expected code within its bound, plus the stalls the cycle measured meanwhile (a host
  that starts a cycle late delays the verdict by as much, and only by as much), and for a
  failure judged by time not before the link loss time either. The PLC's own stalls count
  too: its server runs in the test's event loop, and a host that stalls that loop just
  before the injection makes the gateway rightly declare the link lost before the test
  could inject anything (the fault then precedes the injection by up to the stall);
  ``PlcStalls`` measures them, and the case "PLC stalled, then reset mid-frame" makes
  exactly that happen, so that a check without the measurement fails;
- the safe outputs (run off, setpoint 0, state FAULT, the code) in the PLC's register store,
  where the link lets writes through, and not where it does not;
- no traceback in the logs;
- recovery: once healed, a reset and a fresh press move the trolley again (a code that
  latches nothing clears by itself).

Every case adds a row to the table printed at the end of the session (``tests/conftest.py``).
"""

from __future__ import annotations

import asyncio
import contextlib
import itertools
import logging
import math
import time
from collections.abc import AsyncIterator, Awaitable, Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from types import SimpleNamespace

import pytest
import pytest_asyncio
from asyncua import ua

from gateway.codes import FaultCode, GatewayState
from gateway.control.telemetry import Sample
from gateway.plc.signal_names import Value
from gateway.profiles import Profile, load_profile
from gateway.service import GatewayService
from sim_plant.opcua_server import SoftPlcOpcUaServer
from sim_plant.process_image import ProcessImage, map_values
from tests.broken_plc import HEALTHY, BrokenPlc, Misbehaviour, PlcInputsTicker
from tests.fault_matrix_table import ROWS_KEY, Row
from tests.host_faults import ATTEMPTS, HostStall
from tests.image_support import changed
from tests.sim_support import endpoint_port, opcua_server, until

pytestmark = [pytest.mark.hil, pytest.mark.asyncio(loop_scope="module")]

PROFILES = Path(__file__).resolve().parents[1] / "plc_profiles"
MODBUS = load_profile(PROFILES / "lab-rig-modbus.toml")
OPCUA = load_profile(PROFILES / "lab-rig-opcua.toml")
CONTROL = MODBUS.control
CYCLE, LOSS, TIMEOUT = CONTROL.cycle_s, CONTROL.link_loss_s, CONTROL.request_timeout_s
BY_TIME = LOSS + 2 * CYCLE + 2 * TIMEOUT  # the cycle that notices, both requests timing out
AT_ONCE = 2 * CYCLE + TIMEOUT  # a closed connection: the next cycle, its request in flight
NEXT_READ = 2 * CYCLE + 0.005  # an input: the next read (OPC UA publishes every 5 ms)
HEARTBEAT = CONTROL.plc_heartbeat_timeout_s + 2 * CYCLE
MOVING = (GatewayState.ACCELERATING, GatewayState.CRUISING, GatewayState.DECELERATING)


class ModbusPlc:
    """The broken PLC of tests/broken_plc.py."""

    transport = "modbus"

    def __init__(self) -> None:
        assert MODBUS.plc is not None and MODBUS.plc.modbus is not None
        self._plc = BrokenPlc(MODBUS.plc.modbus)
        self.image = self._plc.image
        self.ticker = self._plc.ticker
        self.restarting: asyncio.Task[None] | None = None

    async def start(self) -> None:
        await self._plc.start()

    async def stop(self) -> None:
        await self._plc.stop()

    def misbehave(self, mode: Misbehaviour) -> None:
        self._plc.misbehaviour = mode

    def profile(self) -> Profile:
        assert MODBUS.plc is not None and MODBUS.plc.modbus is not None
        modbus = MODBUS.plc.modbus.model_copy(update={"port": self._plc.port})
        return MODBUS.model_copy(update={"plc": MODBUS.plc.model_copy(update={"modbus": modbus})})


class OpcUaPlc:
    """The soft-PLC's OPC UA server over an image the test sets."""

    transport = "opcua"

    def __init__(self) -> None:
        assert OPCUA.plc is not None and OPCUA.plc.opcua is not None
        self.map = OPCUA.plc.opcua  # pointed at the port the server binds, once it serves
        self.port = 0  # the first start binds a free one; a restart binds it again
        self.image = ProcessImage(inputs=HEALTHY)
        self.ticker = PlcInputsTicker(self.image, self._publish)
        self.server: SoftPlcOpcUaServer | None = None
        self._serving = contextlib.AsyncExitStack()
        self.restarting: asyncio.Task[None] | None = None

    async def _publish(self) -> None:
        if self.server is not None:
            await self.server.publish()

    async def start(self) -> None:
        serving = opcua_server(self.image, self.map, port=self.port)
        served = await self._serving.enter_async_context(serving)
        self.server, self.map = served.server, served.map
        self.port = endpoint_port(served.map.endpoint)
        self.ticker.start()

    async def stop(self) -> None:
        self.server = None
        await self._serving.aclose()

    def misbehave(self, mode: Misbehaviour) -> None:
        raise AssertionError(f"{mode}: not an OPC UA failure")

    async def serve_rope(self, value: float) -> None:
        """Serve ``value`` as the rope length, past the soft-PLC's codec, which refuses to
        publish a non-finite value (a real PLC's Double can hold NaN)."""
        assert self.server is not None
        node = next(entry.node for entry in self.map.inputs if entry.signal == "rope_length_m")
        nodeid = ua.NodeId(node, self.server.namespace_index)
        variant = ua.Variant(value, ua.VariantType.Double)
        await self.server.server.write_attribute_value(nodeid, ua.DataValue(variant))

    def profile(self) -> Profile:
        assert OPCUA.plc is not None
        return OPCUA.model_copy(update={"plc": OPCUA.plc.model_copy(update={"opcua": self.map})})


Plc = ModbusPlc | OpcUaPlc
Inject = Callable[[Plc], Awaitable[None]]


@dataclass(frozen=True)
class Case:
    name: str
    inject: Inject
    expected: FaultCode
    bound_s: float  # from the injection to the code, before stalls
    safe_outputs: bool | None  # whether they can reach the store; None: nothing latches
    not_before_s: float = 0.0  # a failure judged by time must not be called earlier
    transports: tuple[str, ...] = ("modbus",)
    moving: bool = True  # inject during a move (else the injection starts one)
    stall_before_s: float = 0.0  # the PLC's loop blocked this long just before the injection


class PlcStalls:
    """How long the test's event loop, where the PLC's server runs, stood still: a task
    that wakes every millisecond records each gap longer than ``threshold_s``."""

    threshold_s = 0.005

    def __init__(self) -> None:
        self.gaps: list[tuple[float, float]] = []  # (monotonic end, length s)
        self._last = time.monotonic()  # the watcher's last wake-up
        self._task = asyncio.get_running_loop().create_task(self._watch())

    async def _watch(self) -> None:
        while True:
            await asyncio.sleep(0.001)
            now = time.monotonic()
            if now - self._last > self.threshold_s:
                self.gaps.append((now, now - self._last))
            self._last = now

    def stalled_ms(self, since: float, until: float) -> float:
        """The stalls that overlapped [since, until] (monotonic s), in ms, the one still
        going on included (the loop has not turned since the watcher last woke)."""
        now = time.monotonic()
        gaps = [*self.gaps, (now, now - self._last)]
        return 1e3 * sum(
            gap
            for end, gap in gaps
            if gap > self.threshold_s and end >= since and end - gap <= until
        )

    def stop(self) -> None:
        self._task.cancel()


def misbehave(mode: Misbehaviour, for_s: float | None = None) -> Inject:
    async def inject(plc: Plc) -> None:
        plc.misbehave(mode)
        if for_s is not None:
            await asyncio.sleep(for_s)
            plc.misbehave(Misbehaviour.NONE)

    return inject


def inputs(**changes: Value) -> Inject:
    async def inject(plc: Plc) -> None:
        plc.image.inputs = changed(plc.image.inputs, **changes)

    return inject


async def rope_nan(plc: Plc) -> None:
    assert isinstance(plc, OpcUaPlc)
    await plc.serve_rope(math.nan)


async def freeze_heartbeat(plc: Plc) -> None:
    plc.ticker.heartbeat_frozen = True


async def jump_rope(plc: Plc) -> None:
    plc.ticker.rope_jumping = True


def restart(down_s: float) -> Inject:
    async def inject(plc: Plc) -> None:
        await plc.stop()
        plc.restarting = asyncio.create_task(_start_after(plc, down_s))

    return inject


async def _start_after(plc: Plc, delay_s: float) -> None:
    await asyncio.sleep(delay_s)
    await plc.start()


def by_time(name: str, mode: Misbehaviour, safe_outputs: bool) -> Case:
    """A failure the link's health judges by time: LINK_LOST after link_loss_s, not before."""
    return Case(name, misbehave(mode), FaultCode.LINK_LOST, BY_TIME, safe_outputs, LOSS - CYCLE)


LOST, M = FaultCode.LINK_LOST, Misbehaviour
CASES = [
    by_time("wrong transaction id", M.WRONG_TRANSACTION_ID, True),
    by_time("exception on reads", M.EXCEPTION_ON_READS, True),
    by_time("exception on writes", M.EXCEPTION_ON_WRITES, False),
    by_time("silent writes", M.SILENT_WRITES, False),
    by_time("late answers (30 ms)", M.LATE, True),
    Case("two late answers in a row", misbehave(M.LATE, 2 * CYCLE), FaultCode.NONE, 0.0, None),
    by_time("short byte count", M.SHORT_BYTE_COUNT, True),
    by_time("lying byte count", M.LYING_BYTE_COUNT, True),
    Case("reset mid-frame", misbehave(M.RESET_MID_FRAME), LOST, AT_ONCE, False),
    Case("PLC stalled, then reset mid-frame", misbehave(M.RESET_MID_FRAME), LOST, AT_ONCE,
         False, stall_before_s=2 * LOSS),
    Case("answers twice", misbehave(M.ANSWER_TWICE, 0.3), FaultCode.NONE, 0.0, None),
    Case("restart (down 0.3 s)", restart(0.3), LOST, AT_ONCE, True),
    Case("server stopped (0.3 s)", restart(0.3), LOST, AT_ONCE, True, transports=("opcua",)),
    Case("heartbeat frozen", freeze_heartbeat, FaultCode.PLC_HEARTBEAT, HEARTBEAT, True,
         CONTROL.plc_heartbeat_timeout_s - PlcInputsTicker.HEARTBEAT_S, ("modbus", "opcua")),
    Case("rope 0", inputs(rope_length_m=0.0), FaultCode.ROPE_IMPLAUSIBLE_MOVING, NEXT_READ,
         None, transports=("modbus", "opcua")),
    Case("rope full scale", inputs(rope_length_m=65.535), FaultCode.ROPE_IMPLAUSIBLE_MOVING,
         NEXT_READ, None),
    Case("rope NaN", rope_nan, FaultCode.ROPE_IMPLAUSIBLE_MOVING,
         NEXT_READ, None, transports=("opcua",)),
    Case("rope jumping", jump_rope, FaultCode.ROPE_IMPLAUSIBLE_MOVING, NEXT_READ + 0.013, None,
         transports=("modbus", "opcua")),
    Case("e-stop", inputs(estop_ok=False, drive_ready=False), FaultCode.ESTOP, NEXT_READ, True,
         transports=("modbus", "opcua")),
    Case("drive fault", inputs(drive_fault=True, drive_ready=False), FaultCode.DRIVE_FAULT,
         NEXT_READ, True, transports=("modbus", "opcua")),
    # A setpoint that cannot fit its register (a signed one on the lab rig's uint16) is no
    # longer a fault of the cycle: the profile is refused when it is loaded or changed,
    # naming both fields (test_config_bounds.py covers that cross-check).
]  # fmt: skip
PARAMS = [
    pytest.param(case, transport, id=f"{transport}: {case.name}")
    for transport in ("modbus", "opcua")
    for case in CASES
    if transport in case.transports
]


@pytest_asyncio.fixture(scope="module", loop_scope="module")
async def opcua_plcs() -> AsyncIterator[list[OpcUaPlc]]:
    """The OPC UA PLC, built by the first case that needs it (about a second) and shared."""
    built: list[OpcUaPlc] = []
    yield built
    for plc in built:
        await plc.ticker.stop()
        await plc.stop()


@pytest_asyncio.fixture(loop_scope="module")
async def stalls() -> AsyncIterator[PlcStalls]:
    watch = PlcStalls()
    yield watch
    watch.stop()


@pytest.fixture
def rows(pytestconfig: pytest.Config) -> list[Row]:
    return pytestconfig.stash.setdefault(ROWS_KEY, [])


@pytest_asyncio.fixture(loop_scope="module")
async def plc(transport: str, opcua_plcs: list[OpcUaPlc]) -> AsyncIterator[Plc]:
    if transport == "opcua":
        if not opcua_plcs:
            opcua_plcs.append(OpcUaPlc())
            await opcua_plcs[0].start()
        opcua = opcua_plcs[0]
        opcua.image.inputs = HEALTHY
        yield opcua
        await back_up(opcua)
        opcua.ticker.heartbeat_frozen = opcua.ticker.rope_jumping = False
        return
    modbus = ModbusPlc()
    await modbus.start()
    yield modbus
    await back_up(modbus)
    await modbus.stop()


@dataclass
class Gateway:
    service: GatewayService

    @property
    def state(self) -> GatewayState:
        return self.service.snapshot().supervisor.state

    @property
    def code(self) -> FaultCode:
        status = self.service.snapshot().supervisor
        return status.fault if status.fault is not FaultCode.NONE else status.refusal


@pytest.fixture
def gateway_for(tmp_path: Path) -> Iterator[Callable[[Profile], Gateway]]:
    started: list[GatewayService] = []

    def make(profile: Profile) -> Gateway:
        service = GatewayService(tmp_path / "profile.toml", profile)
        started.append(service)
        return Gateway(service)

    yield make
    for service in started:
        service.stop()


def store(plc: Plc) -> SimpleNamespace:
    """The PLC's output registers or nodes by map names (zero before the first write)."""
    return SimpleNamespace(**map_values(plc.image.outputs, MODBUS.axis_names))


def safe_in_store(outputs: SimpleNamespace, code: FaultCode) -> bool:
    return (
        not outputs.run
        and outputs.frequency_setpoint_hz == 0.0
        and outputs.state == GatewayState.FAULT
        and outputs.fault_code == code
    )


async def press(plc: Plc, gateway: Gateway, stalls: PlcStalls) -> None:
    """A fresh press of forward (released first, as an operator's button is).

    A link lost on the way, not injected, is the host's only where it measurably stalled
    the PLC's loop or the cycle by more than the link loss time leaves over the late
    answers' outage (the margin the no-fault cases use): then ``HostStall`` runs the case
    again, with fresh fixtures; any other failure fails it."""
    seq = gateway.service.telemetry.next_seq()
    since = time.monotonic()
    plc.image.inputs = changed(plc.image.inputs, forward=False, reverse=False)
    await asyncio.sleep(0.1)
    plc.image.inputs = changed(plc.image.inputs, forward=True)
    try:
        await until(lambda: gateway.state in MOVING and store(plc).run, 3, "moving")
    except AssertionError as error:
        status = gateway.service.snapshot()
        why = f"{error}: {status}; PLC outputs {plc.image.outputs}"
        if status.supervisor.fault is FaultCode.LINK_LOST:
            samples = gateway.service.telemetry.since(seq - 1, limit=10_000)
            stalled_ms = schedule_loss_ms(samples) + stalls.stalled_ms(since, time.monotonic())
            if stalled_ms > (LOSS - 4 * CYCLE) * 1e3:
                stalled = f"link lost during a press, {stalled_ms:.0f} ms stalled"
                raise HostStall(f"{stalled}: {why}") from error
        raise AssertionError(why) from None


async def back_up(plc: Plc) -> None:
    """Wait for a restarting PLC to serve again."""
    task, plc.restarting = plc.restarting, None
    if task is not None:
        await task


async def heal(plc: Plc) -> None:
    await back_up(plc)
    if isinstance(plc, ModbusPlc):
        plc.misbehave(Misbehaviour.NONE)
    else:
        await plc.serve_rope(HEALTHY.rope_length_m)
    plc.ticker.heartbeat_frozen = plc.ticker.rope_jumping = False
    heartbeat = plc.image.inputs.plc_heartbeat
    plc.image.inputs = HEALTHY.model_copy(update={"plc_heartbeat": heartbeat})


@pytest.mark.flaky(reruns=ATTEMPTS - 1, only_rerun=[HostStall.__name__])
@pytest.mark.parametrize(("case", "transport"), PARAMS)
async def test_fault_matrix(
    case: Case,
    transport: str,
    plc: Plc,
    gateway_for: Callable[[Profile], Gateway],
    rows: list[Row],
    stalls: PlcStalls,
    caplog: pytest.LogCaptureFixture,
) -> None:
    caplog.set_level(logging.WARNING)
    gateway = gateway_for(plc.profile())
    await asyncio.to_thread(gateway.service.start)
    await until(lambda: gateway.state is GatewayState.IDLE, 5, "idle")
    if case.moving:
        await press(plc, gateway, stalls)
        await asyncio.sleep(0.1)
    telemetry = gateway.service.telemetry
    seq = telemetry.next_seq()
    watched = time.monotonic()
    if case.stall_before_s:
        time.sleep(case.stall_before_s)  # noqa: ASYNC251  # the PLC's host stalls it, on purpose
    injected = time.monotonic()
    await case.inject(plc)

    # -- the code, in time --------------------------------------------------------------------
    fault_ms = bound_ms = None
    if case.expected is FaultCode.NONE:
        await asyncio.sleep(0.3)
        samples = telemetry.since(seq - 1, limit=10_000)
        observed = FaultCode(max(s.fault_code for s in samples))
        if observed is not FaultCode.NONE:  # only a stall the cycle measured may explain it
            margin_ms = (LOSS - 4 * CYCLE) * 1e3  # the late answers' outage is 2 cycles + 2
            assert schedule_loss_ms(samples) > margin_ms, describe(samples)
        else:
            assert gateway.state in MOVING and store(plc).run
    else:

        def reported() -> bool:  # in the telemetry: the cycle that decided it is complete
            return any(s.fault_code == case.expected for s in telemetry.since(seq, 10_000))

        await until(reported, case.bound_s + 2.0, case.name)
        observed = case.expected
        samples = telemetry.since(seq - 1, limit=10_000)
        first = next(s for s in samples if s.fault_code == case.expected)
        before = [s for s in samples if seq <= s.seq < first.seq]
        assert all(s.fault_code == 0 for s in before), describe(samples)
        fault_ms = (gateway.service.epoch + first.t - injected) * 1e3  # t counts from epoch
        # A stall just before the injection moves the last good request earlier, one after
        # it the verdict later: by as much as the cycle measured either way; a stall of the
        # PLC's loop before the injection can latch the loss before it, by as much.
        stalled_ms = schedule_loss_ms([s for s in samples if s.seq <= first.seq])
        stalled_ms += stalls.stalled_ms(watched, gateway.service.epoch + first.t)
        bound_ms = case.bound_s * 1e3 + stalled_ms
        not_before_ms = case.not_before_s * 1e3
        if case.expected is FaultCode.PLC_HEARTBEAT:
            # From the last beat the PLC sent, as measured: its ticker's period runs a little
            # over HEARTBEAT_S on a busy loop, which moves the last beat earlier by as much.
            last_beat = plc.ticker.beat_at + CONTROL.plc_heartbeat_timeout_s - injected
            not_before_ms = last_beat * 1e3
        assert not_before_ms - stalled_ms <= fault_ms <= bound_ms, describe(samples)

    # -- the safe outputs, where writes get through -------------------------------------------
    safe: bool | None = None
    if case.safe_outputs is not None:
        wait_s = 0.6
        if plc.restarting is not None:  # written to once it serves and the link is back
            await back_up(plc)  # OPC UA: a second or more to build the address space
            wait_s = CONTROL.reconnect_max_s + 1.0  # the backoff may have grown meanwhile
        deadline = time.monotonic() + wait_s
        while not (safe := safe_in_store(store(plc), case.expected)):
            if time.monotonic() > deadline:
                break
            await asyncio.sleep(0.01)
        assert safe is case.safe_outputs, (plc.image.outputs, gateway.service.snapshot().link)
    elif case.expected is not FaultCode.NONE:  # reported, not latched: the move goes on
        assert store(plc).run and store(plc).fault_code == case.expected

    # -- recovery -----------------------------------------------------------------------------
    await heal(plc)
    if observed.latched:
        await until(lambda: gateway.service.snapshot().link.state == "connected", 6, "link back")
        plc.image.inputs = changed(plc.image.inputs, forward=False, reverse=False)
        await asyncio.sleep(0.1)
        assert gateway.state is GatewayState.FAULT  # latched until reset
        gateway.service.request_reset()
        await until(lambda: gateway.state is GatewayState.IDLE, 3, "idle after reset")
        await press(plc, gateway, stalls)
    else:
        await until(lambda: gateway.code is FaultCode.NONE, 1.0, "the code cleared")
        assert gateway.state in MOVING and store(plc).run
    rows.append(
        Row(
            case=case.name,
            transport=transport,
            expected=case.expected.name,
            observed=observed.name,
            time_to_fault_ms=fault_ms,
            bound_ms=bound_ms,
            safe_outputs=safe,
            recovered=True,
        )
    )
    await asyncio.to_thread(gateway.service.stop)
    tracebacks = [r.getMessage() for r in caplog.records if r.exc_info or r.stack_info]
    assert not tracebacks, tracebacks


def schedule_loss_ms(samples: list[Sample]) -> float:
    """How far the cycle fell behind its schedule over ``samples``: the gaps beyond one cycle
    (a late start, a stalled request or host, the slots an overrun skipped)."""
    gaps = (b.t - a.t - CYCLE for a, b in itertools.pairwise(samples))
    return sum(max(gap, 0.0) for gap in gaps) * 1e3


def describe(samples: list[Sample]) -> str:
    return "; ".join(
        f"{s.seq}: t {s.t:.3f} state {s.state} code {s.fault_code} late {s.lateness_ms:.0f} ms"
        for s in samples[:40]
    )
