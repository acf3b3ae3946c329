"""Hardware-in-the-loop: a two-crane site's Sparkplug B node on a real mosquitto.

Two real gateways, each against its soft-PLC process: ``bay-1`` the two-axis lab rig,
``bay-2`` the industrial example crane (its tables solved once a session). One MQTT session
for the site, a device per crane. A paho-mqtt subscriber (not the product's client)
records what the broker delivers and ``tests.sparkplug_wire`` decodes it from the wire
format (not the product's library): births with every metric, DDATA by exception on a
button press, DCMD Stop obeyed and Reset refused, Rebirth, a broker outage replayed as
historical data in order and none lost, and one crane's cycle killed: DDEATH for it only.
"""

from __future__ import annotations

import asyncio
import contextlib
import itertools
import json
import os
import signal
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest

from gateway.api.actions import Actions
from gateway.audit import AuditLog
from gateway.codes import FaultCode, GatewayState
from gateway.demo.runner import DemoRig
from gateway.events import EventLog
from gateway.north.commands import NorthCommands
from gateway.north.crane_source import NorthCrane
from gateway.north.sparkplug_config import SparkplugConfig
from gateway.north.sparkplug_metrics import metric_specs
from gateway.north.sparkplug_node import SparkplugNode
from tests.hil_support import describe, recover
from tests.mosquitto_support import Mosquitto, Received, Subscriber
from tests.solved_profiles import SolvedProfile
from tests.sparkplug_wire import WirePayload, encode_command

pytestmark = [pytest.mark.hil, pytest.mark.timeout(240)]

GROUP, EDGE, HOST = "plant-7", "gw-1", "scada-1"
CRANES = ("bay-1", "bay-2")
OUTAGE_S = 4.0  # the bench's is 30 s
PRESS_S = 2.0  # the lab rig's trolley is at cruise after 1.2 s


@dataclass
class Site:
    rigs: dict[str, DemoRig]
    folder: Path

    def cranes(self) -> list[NorthCrane]:
        return [NorthCrane(name, rig.service) for name, rig in self.rigs.items()]


@pytest.fixture(scope="module")
def site(
    tmp_path_factory: pytest.TempPathFactory, industrial_solved: SolvedProfile
) -> Iterator[Site]:
    folder = tmp_path_factory.mktemp("sparkplug-site")
    (folder / "bay-1").mkdir()
    (folder / "bay-2").mkdir()
    industrial = industrial_solved.copy_to(folder / "bay-2")
    with contextlib.ExitStack() as stack:
        bay1 = stack.enter_context(DemoRig("modbus", folder / "bay-1", rig="lab-rig-2axis"))
        bay2 = stack.enter_context(DemoRig("modbus", folder / "bay-2", profile=industrial))
        yield Site({"bay-1": bay1, "bay-2": bay2}, folder)


@pytest.fixture(autouse=True)
def at_rest(site: Site) -> Iterator[None]:
    """Every crane at rest with no fault before and after each test."""
    for name, rig in site.rigs.items():
        at_rest_again(name, rig)
    yield
    for name, rig in site.rigs.items():
        rig.sim.operate("release_forward")
        at_rest_again(name, rig)


def at_rest_again(name: str, rig: DemoRig) -> None:
    """``recover``, a second time where the first left a fault: a host stall while the
    other crane's cycle process restarts (a new interpreter, on 2 busy cores) has tripped
    the soft-PLC's watchdog of a moving crane, whose first reset then came too soon."""
    try:
        recover(rig)
    except AssertionError as first:
        print(f"{name}: {first} ({describe(rig)}); once more")
        try:
            recover(rig)
        except AssertionError as error:
            raise AssertionError(f"{name}: {error} ({describe(rig)})") from None


@pytest.fixture
def host(broker: Mosquitto) -> Iterator[Subscriber]:
    """The primary host application (the test's subscriber): STATE online on connect."""
    sub = Subscriber(broker.port, host_id=HOST).start()
    yield sub
    sub.stop()


def make_node(site: Site, port: int, tmp_path: Path, **fields: object) -> SparkplugNode:
    config = SparkplugConfig.model_validate(
        {
            "enabled": True,
            "port": port,
            "group_id": GROUP,
            "edge_node_id": EDGE,
            "primary_host_id": HOST,
            "keepalive_s": 5,
            "reconnect_min_s": 0.2,
            "reconnect_max_s": 1.0,
            "buffer_dir": str(tmp_path / "buffer"),
        }
        | fields
    )
    actions = Actions(EventLog(), AuditLog(tmp_path / "audit.jsonl"))
    commands = NorthCommands(actions, "mqtt", config.reset_enabled)
    return SparkplugNode(config, site.cranes(), commands)


def topic(kind: str, device: str | None = None) -> str:
    base = f"spBv1.0/{GROUP}/{kind}/{EDGE}"
    return base if device is None else f"{base}/{device}"


class Births:
    """Per device, alias -> (name, datatype) from its latest DBIRTH, to read DDATA."""

    def __init__(self) -> None:
        self.names: dict[str, dict[int, tuple[str, int]]] = {}

    def learn(self, message: Received) -> WirePayload:
        birth = message.decoded()
        assert message.device is not None
        table = {}
        for metric in birth.metrics:
            assert metric.name is not None and metric.alias is not None
            assert metric.datatype is not None
            table[metric.alias] = (metric.name, metric.datatype)
        self.names[message.device] = table
        return birth

    def values(self, message: Received) -> tuple[WirePayload, dict[str, object]]:
        """A DDATA's metrics by name (they carry aliases only)."""
        assert message.device is not None
        data = message.decoded()
        table = self.names[message.device]
        out = {}
        for metric in data.metrics:
            assert metric.name is None and metric.alias is not None
            name, datatype = table[metric.alias]
            out[name] = metric.value(datatype)
        return data, out


def check_seq(messages: list[Received]) -> None:
    """Within each session (from its NBIRTH on), seq counts 0, 1, ... 255, 0 over every
    NBIRTH / DBIRTH / DDATA / DDEATH, in the order the broker delivered them."""
    expected: int | None = None
    for message in messages:
        if message.kind not in ("NBIRTH", "DBIRTH", "DDATA", "DDEATH"):
            continue
        seq = message.decoded().seq
        if message.kind == "NBIRTH":
            assert seq == 0
        elif expected is not None:
            assert seq == expected, f"{message.kind} {message.device}: seq {seq}, not {expected}"
        expected = (seq + 1) % 256 if seq is not None else None


async def until(condition: object, timeout_s: float, what: str, rig: DemoRig | None = None) -> None:
    """Poll ``condition`` without holding the event loop the node runs on; AssertionError
    naming ``what`` (and ``rig``'s state) after ``timeout_s``."""
    assert callable(condition)
    end = time.monotonic() + timeout_s
    while not condition():
        if time.monotonic() > end:
            raise AssertionError(
                f"not within {timeout_s} s: {what}" + (f" ({describe(rig)})" if rig else "")
            )
        await asyncio.sleep(0.02)


def trolley_at_rest(rig: DemoRig) -> bool:
    status = rig.service.snapshot().supervisor
    # at rest the shaped setpoint may end a rounding error away from 0 (seen: IDLE, the
    # drive at 0 Hz, the setpoint not exactly 0)
    return abs(status.setpoint_mps) < 1e-6 and status.state in (
        GatewayState.IDLE,
        GatewayState.FAULT,
        GatewayState.DISABLED,
    )


def state(rig: DemoRig) -> GatewayState:
    return rig.service.snapshot().supervisor.state


async def test_births_data_by_exception_commands_and_rebirth(
    site: Site,
    broker: Mosquitto,
    host: Subscriber,
    tmp_path: Path,
    caplog: pytest.LogCaptureFixture,
) -> None:
    node = make_node(site, broker.port, tmp_path)
    births = Births()
    started = time.monotonic()
    await node.start()
    try:
        nbirth = (await host.wait_for("NBIRTH")).decoded()
        assert nbirth.by_name()["bdSeq"].value() == 0
        for name in CRANES:
            dbirth = births.learn(await host.wait_for("DBIRTH", name))
            rig = site.rigs[name]
            specs = metric_specs(list(rig.service.profile.axis_names))
            metrics = dbirth.by_name()
            # every metric, its datatype and its alias (the birth order) announced
            assert [(m.name, m.alias, m.datatype) for m in dbirth.metrics] == [
                (s.name, i, int(s.datatype)) for i, s in enumerate(specs)
            ]
            assert metrics["State"].value() == "IDLE"
            assert metrics["Fault/Code"].value() == 0
            rope = metrics["RopeLength"].value()
            assert isinstance(rope, float) and rope > 0
            assert metrics["Payload/Name"].value() == rig.service.snapshot().supervisor.payload_name
        print(f"births within {time.monotonic() - started:.2f} s")

        # idle: data by exception only
        idle_from = host.count()
        await asyncio.sleep(3.0)
        quiet = host.received()[idle_from:]
        idle = {n: sum(1 for m in quiet if m.kind == "DDATA" and m.device == n) for n in CRANES}
        print(f"DDATA at rest over 3 s: {idle}, {len(quiet)} messages in all")

        # a button press on bay-1: its trolley's speed reported as it rises, bay-2 quiet
        moving_from = host.count()
        site.rigs["bay-1"].sim.operate("press_forward")
        t0 = time.monotonic()
        await until(lambda: state(site.rigs["bay-1"]) is GatewayState.CRUISING, 20, "cruising")
        cruise_speed = site.rigs["bay-1"].service.snapshot().supervisor.setpoint_mps

        def reported_speeds() -> list[float]:
            speeds = []
            for message in host.received()[moving_from:]:
                if message.kind == "DDATA" and message.device == "bay-1":
                    speed = births.values(message)[1].get("Axes/trolley/SetpointSpeed")
                    if isinstance(speed, float):
                        speeds.append(speed)
            return speeds

        # the cruise speed reported within its deadband (by the sampler's next period)
        await until(
            lambda: max(reported_speeds(), default=0.0) >= abs(cruise_speed) - 0.005 - 1e-9,
            5,
            "the cruise speed reported",
        )
        seen_speeds = reported_speeds()
        moving_s = time.monotonic() - t0
        ddata = [m for m in host.received()[moving_from:] if m.kind == "DDATA"]
        per_crane = {n: sum(1 for m in ddata if m.device == n) for n in CRANES}
        sizes = [len(m.payload) for m in ddata if m.device == "bay-1"]
        print(
            f"accelerating {moving_s:.2f} s: DDATA {per_crane}, "
            f"{per_crane['bay-1'] / moving_s:.1f}/s for bay-1, "
            f"{sum(sizes) / max(len(sizes), 1):.0f} bytes each"
        )
        assert seen_speeds, "no speed reported while the trolley accelerated"
        assert all(b >= a for a, b in itertools.pairwise(seen_speeds))
        # the speed steps reported are at least the deadband (from the last reported)
        steps = [b - a for a, b in itertools.pairwise(seen_speeds)]
        assert all(step >= 0.005 - 1e-9 for step in steps[:-1]), steps

        # DCMD Stop: the crane decelerates, the command audited as the MQTT session's
        before_stop = host.count()
        host.publish(topic("DCMD", "bay-1"), encode_command(1, [("Command/Stop", True)]))
        await until(
            lambda: (
                state(site.rigs["bay-1"])
                in (GatewayState.DECELERATING, GatewayState.STOPPING, GatewayState.IDLE)
            ),
            10,
            "bay-1 decelerating after DCMD Stop",
        )
        await until(
            lambda: any(
                births.values(m)[1].get("State") in ("DECELERATING", "STOPPING")
                for m in host.received()[before_stop:]
                if m.kind == "DDATA" and m.device == "bay-1"
            ),
            10,
            "DDATA telling bay-1 decelerates",
        )
        site.rigs["bay-1"].sim.operate("release_forward")
        audit = [json.loads(line) for line in (tmp_path / "audit.jsonl").read_text().splitlines()]
        assert any(
            a.get("action") == "mqtt:bay-1/stop" and a.get("outcome") == "done" for a in audit
        ), audit

        # DCMD Reset: refused (not enabled), and said so in the audit log
        host.publish(topic("DCMD", "bay-1"), encode_command(2, [("Command/Reset", True)]))
        await until(
            lambda: "reset via mqtt is not enabled" in (tmp_path / "audit.jsonl").read_text(),
            10,
            "the refused reset audited",
        )

        # any other DCMD: refused and logged, nothing sent to the crane
        host.publish(topic("DCMD", "bay-1"), encode_command(3, [("State", True)]))
        await until(lambda: "DCMD bay-1: State=True refused" in caplog.text, 10, "the DCMD refused")

        # NCMD Rebirth: NBIRTH (same bdSeq: same session) and every DBIRTH again
        before = host.count()
        host.publish(topic("NCMD"), encode_command(3, [("Node Control/Rebirth", True)]))
        again = (await host.wait_for("NBIRTH", after=before)).decoded()
        assert again.by_name()["bdSeq"].value() == 0
        for name in CRANES:
            births.learn(await host.wait_for("DBIRTH", name, after=before))
        # bay-1 at rest before the last seq check (its subject is the numbering, not the
        # stop: a host stall that latched a fault during the stop leaves it at rest too)
        bay_1 = site.rigs["bay-1"]
        await until(lambda: trolley_at_rest(bay_1), 30, "bay-1 at rest", bay_1)
        await asyncio.sleep(0.5)
        check_seq(host.received())
    finally:
        await node.stop()
    assert host.received("DDEATH") == []
    print(f"sent: {dict(node.sent)}")


async def test_a_broker_outage_is_born_again_and_replayed_as_history(
    site: Site, broker: Mosquitto, host: Subscriber, tmp_path: Path
) -> None:
    node = make_node(site, broker.port, tmp_path)
    births = Births()
    await node.start()
    try:
        for name in CRANES:
            births.learn(await host.wait_for("DBIRTH", name))
        replayed_before = node.sent["historical"]  # what waited for the first births
        broker.stop()
        outage_start_ms = time.time_ns() // 1_000_000
        t0 = time.monotonic()
        for rig in site.rigs.values():  # both cranes move while the broker is away
            rig.sim.operate("press_forward")
        await asyncio.sleep(PRESS_S)
        for rig in site.rigs.values():
            rig.sim.operate("release_forward")
        # at rest, faulted or not: a host stall may latch one (tests/host_faults.py), and
        # the history is what it is either way
        await until(
            lambda: trolley_at_rest(site.rigs["bay-1"]), 30, "bay-1 at rest", site.rigs["bay-1"]
        )
        await asyncio.sleep(max(0.0, OUTAGE_S - (time.monotonic() - t0)))
        outage_s = time.monotonic() - t0
        assert not node.born
        on_disk = [
            json.loads(line)
            for segment in sorted((tmp_path / "buffer").glob("sparkplug-buffer-*.jsonl"))
            for line in segment.read_text().splitlines()
        ]
        seen = host.count()
        broker.start()  # the same port
        nbirth = (await host.wait_for("NBIRTH", after=seen, timeout_s=30)).decoded()
        assert nbirth.by_name()["bdSeq"].value() == 1
        for name in CRANES:
            births.learn(await host.wait_for("DBIRTH", name, after=seen))
        await until(
            lambda: node.sent["historical"] - replayed_before >= len(on_disk), 20, "the replay"
        )
        replayed = node.sent["historical"] - replayed_before
        await asyncio.sleep(1.0)
        session = host.received()[seen:]
        first_dbirths = [i for i, m in enumerate(session) if m.kind == "DBIRTH"]
        historical: list[tuple[str | None, int, dict[str, object]]] = []
        for index, message in enumerate(session):
            if message.kind != "DDATA":
                continue
            data, values = births.values(message)
            flags = {m.is_historical for m in data.metrics}
            assert len(flags) == 1
            if True in flags:
                assert index > max(first_dbirths[: len(CRANES)])  # after the births
                stamps = {m.timestamp for m in data.metrics}
                assert len(stamps) == 1
                historical.append((message.device, stamps.pop() or 0, values))
        print(
            f"outage {outage_s:.1f} s: {len(on_disk)} records on disk at the restart, "
            f"{len(historical)} replayed, {replayed} counted by the node, "
            f"{node.buffer.dropped} dropped"
        )
        # none lost, in order: the file's records are the first replayed, one for one
        assert len(historical) == replayed >= len(on_disk) > 0
        for record, (device, stamp, values) in zip(on_disk, historical, strict=False):
            assert (device, stamp) == (record["device"], record["timestamp_ms"])
            assert values == pytest.approx(record["values"])
        stamps = [stamp for _, stamp, _ in historical]
        assert stamps == sorted(stamps) and stamps[0] >= outage_start_ms - 1_000
        assert node.buffer.dropped == 0 and len(node.buffer) == 0
        assert list((tmp_path / "buffer").glob("sparkplug-buffer-*")) == []
        # the motion is in the history: bay-1's trolley went up to cruise and back to 0
        speeds = [
            v["Axes/trolley/SetpointSpeed"]
            for d, _, v in historical
            if d == "bay-1" and "Axes/trolley/SetpointSpeed" in v
        ]
        assert speeds and max(speeds) > 0.05 and abs(speeds[-1]) < 1e-6, speeds  # at rest
        check_seq(session)
    finally:
        await node.stop()


async def test_a_dead_cycle_is_a_ddeath_of_its_crane_only_and_reset_where_enabled(
    site: Site, broker: Mosquitto, host: Subscriber, tmp_path: Path
) -> None:
    node = make_node(site, broker.port, tmp_path, reset_enabled=True)
    births = Births()
    await node.start()
    try:
        for name in CRANES:
            births.learn(await host.wait_for("DBIRTH", name))
        bay1, bay2 = site.rigs["bay-1"], site.rigs["bay-2"]
        pid = bay1.service.snapshot().process.pid
        assert pid is not None
        before = host.count()
        bay2.sim.operate("press_forward")  # bay-2 moves while bay-1's cycle is down
        os.kill(pid, signal.SIGKILL)
        death = await host.wait_for("DDEATH", "bay-1", after=before)
        assert death.decoded().seq is not None
        reborn = await host.wait_for("DBIRTH", "bay-1", after=before, timeout_s=30)
        birth = births.learn(reborn)
        assert birth.by_name()["Fault/Code"].value() == int(FaultCode.CYCLE_RESTARTED)
        session = host.received()[before:]
        dead = session[session.index(death) + 1 : session.index(reborn)]
        bay2_data = [m for m in dead if m.kind == "DDATA" and m.device == "bay-2"]
        print(
            f"bay-1 dead for {reborn.at - death.at:.2f} s: {len(bay2_data)} DDATA of bay-2 "
            "meanwhile"
        )
        assert bay2_data, "bay-2's data stopped with bay-1's cycle"
        assert not [m for m in dead if m.device == "bay-1"]
        assert host.received("DDEATH", "bay-2") == []
        bay2.sim.operate("release_forward")

        # the restart's latched fault, reset by DCMD where the site enables it
        before_reset = host.count()
        host.publish(topic("DCMD", "bay-1"), encode_command(4, [("Command/Reset", True)]))
        await until(
            lambda: any(
                births.values(m)[1].get("Fault/Code") == 0
                for m in host.received()[before_reset:]
                if m.kind == "DDATA" and m.device == "bay-1"
            ),
            15,
            "DDATA telling bay-1's fault is reset",
        )
        assert bay1.service.snapshot().supervisor.fault is FaultCode.NONE
        check_seq(host.received())
    finally:
        await node.stop()


async def test_what_a_stopped_gateway_buffered_is_replayed_by_the_next(
    site: Site, broker: Mosquitto, host: Subscriber, tmp_path: Path
) -> None:
    """The buffer survives the process: a gateway that buffered during an outage and was
    restarted before the broker came back replays what the first one kept."""
    broker.stop()
    first = make_node(site, broker.port, tmp_path)
    await first.start()
    try:
        site.rigs["bay-1"].sim.operate("press_forward")
        await asyncio.sleep(PRESS_S)
        site.rigs["bay-1"].sim.operate("release_forward")
        await until(
            lambda: trolley_at_rest(site.rigs["bay-1"]), 30, "bay-1 at rest", site.rigs["bay-1"]
        )
    finally:
        await first.stop()
    kept = len(first.buffer)
    assert kept > 0
    seen = host.count()
    second = make_node(site, broker.port, tmp_path)
    assert len(second.buffer) == kept
    broker.start()
    await second.start()
    try:
        await until(lambda: second.sent["historical"] >= kept, 30, "the first one's records")
        await asyncio.sleep(0.5)
        replayed = [
            m
            for m in host.received()[seen:]
            if m.kind == "DDATA" and any(x.is_historical for x in m.decoded().metrics)
        ]
        print(f"{kept} records kept across the restart, {len(replayed)} replayed")
        assert len(replayed) == second.sent["historical"] >= kept
        stamps = [m.decoded().metrics[0].timestamp or 0 for m in replayed]
        assert stamps == sorted(stamps)
    finally:
        await second.stop()
