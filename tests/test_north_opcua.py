"""Hardware-in-the-loop: the northbound OPC UA server on a real two-axis gateway and soft-PLC.

An asyncua client over Basic256Sha256 SignAndEncrypt browses the crane, reads and
subscribes to its state, rope length and setpoints while the soft-PLC's buttons move it,
receives an e-stop as an alarm and acknowledges it, and calls Stop and Reset as each role;
sessions the server must not admit are refused at ActivateSession. (node-opcua does the
same from another process: tests/test_north_opcua_node.py.)
"""

from __future__ import annotations

import asyncio
import math
import os
import signal
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from asyncua import ua
from asyncua.common.subscription import DataChangeNotif
from asyncua.ua.uaerrors import BadIdentityTokenRejected, BadUserAccessDenied, UaStatusCodeError

from gateway.api.actions import Actions
from gateway.audit import AuditLog
from gateway.codes import FaultCode, GatewayState
from gateway.demo.runner import DemoRig
from gateway.events import EventLog
from gateway.north.crane_source import NorthCrane
from gateway.north.opcua_model import CRANES_HOISTS, DI, NAMESPACE, ROBOTICS
from gateway.north.opcua_north import OpcUaNorth
from tests.hil_support import recover
from tests.north_opcua_support import (
    CRANE,
    Pki,
    Users,
    audit_lines,
    crane_node,
    eventually,
    make_pki,
    make_users,
    north_config,
    press_until_moving,
    serving,
    session,
    variable,
)

pytestmark = [pytest.mark.hil]

REST = ("IDLE", "FAULT")
MOVING = {"ACCELERATING", "CRUISING"}
STOPPED = (GatewayState.STOPPING, GatewayState.IDLE, GatewayState.FAULT)
ACKNOWLEDGE = ua.NodeId(ua.ObjectIds.AcknowledgeableConditionType_Acknowledge)


@pytest.fixture(scope="module")
def rig(tmp_path_factory: pytest.TempPathFactory) -> Iterator[DemoRig]:
    with DemoRig("modbus", tmp_path_factory.mktemp("rig"), rig="lab-rig-2axis") as started:
        yield started


@pytest.fixture(scope="module")
def pki(tmp_path_factory: pytest.TempPathFactory) -> Pki:
    return make_pki(tmp_path_factory.mktemp("pki"))


@pytest.fixture(scope="module")
def users(tmp_path_factory: pytest.TempPathFactory) -> Users:
    return make_users(tmp_path_factory.mktemp("tokens"))


@pytest.fixture
def at_rest(rig: DemoRig) -> DemoRig:
    """The rig idle with no fault and its controls released, whatever a test before left
    (before the test's server starts: ``recover`` blocks while it waits)."""
    recover(rig)
    return rig


class Changes:
    """Data changes and events as an asyncua subscription handler receives them."""

    def __init__(self) -> None:
        self.values: dict[str, list[Any]] = {}
        self.events: list[Any] = []
        self.names: dict[ua.NodeId, str] = {}

    def datachange_notification(self, node: Any, value: Any, data: DataChangeNotif) -> None:
        self.values.setdefault(self.names[node.nodeid], []).append(value)

    def event_notification(self, event: Any) -> None:
        self.events.append(event)


async def test_browse_read_and_names(at_rest: DemoRig, pki: Pki, users: Users, tmp_path: Path):
    config = north_config(pki, users)
    async with serving(at_rest, config, tmp_path / "audit.jsonl") as north:
        assert north.endpoint.startswith("opc.tcp://127.0.0.1:")
        assert not north.endpoint.startswith("opc.tcp://127.0.0.1:0/")
        async with session(north, pki, "victor", users.viewer) as client:
            uris = await client.get_namespace_array()
            crane = await crane_node(client)
            children = {
                (await c.read_browse_name()).to_string() for c in await crane.get_children()
            }
            ours, robotics = uris.index(NAMESPACE), uris.index(ROBOTICS)
            for name in ("State", "FaultCode", "FaultText", "RopeLength", "PresentCauses"):
                assert f"{ours}:{name}" in children
            assert f"{robotics}:Axes" in children
            axes = await crane.get_child(f"{robotics}:Axes")
            names = {(await a.read_browse_name()).Name for a in await axes.get_children()}
            assert names == {"trolley", "bridge"}
            ch, di = uris.index(CRANES_HOISTS), uris.index(DI)
            trolley = await axes.get_child([f"{ours}:trolley"])
            function = await trolley.get_child([f"{di}:ParameterSet", f"{ch}:CraneAxisFunction"])
            assert await function.read_value() == [4]  # ANTISWAY
            operational = await trolley.get_child(f"{di}:Operational")
            organized = await operational.get_referenced_nodes(ua.ObjectIds.Organizes)
            organized_names = {(await n.read_browse_name()).Name for n in organized}
            assert {"IsMoving", "SetpointSpeed", "SwingPayload", "State"} <= organized_names

            snapshot = at_rest.service.snapshot().supervisor
            # the gateway's state (IDLE, or a host stall's FAULT on this busy machine)
            gateway = lambda: at_rest.service.snapshot().supervisor.state.name  # noqa: E731
            state_node = await variable(client, "State")
            for _ in range(20):  # a read between an update pass and a change may lag it
                shown = await state_node.read_value()
                if shown == gateway():
                    break
                await asyncio.sleep(0.1)
            assert shown == gateway()
            rope = await (await variable(client, "RopeLength")).read_value()
            assert snapshot.rope_length_m is not None
            assert math.isclose(rope, snapshot.rope_length_m, abs_tol=0.01)
            assert await (await variable(client, "CycleRunning")).read_value() is True
            await asyncio.sleep(1.0)  # a second of update passes at rest, to measure
        stats = north.stats
        per_pass_ms = stats.busy_s / stats.passes * 1e3
        print(f"update loop: {stats.passes} passes, {stats.writes} writes, {per_pass_ms:.3f} ms")
        # one crane at 20 Hz: a pass must take a small part of its period (the event loop
        # is the REST API's too); bound loose, for a busy 2-core host
        assert per_pass_ms < 0.2 * 1e3 / config.update_hz


async def test_nothing_is_writable(at_rest: DemoRig, pki: Pki, users: Users, tmp_path: Path):
    """An engineer's session writes nothing either: every variable is CurrentRead only."""
    async with (
        serving(at_rest, north_config(pki, users), tmp_path / "audit.jsonl") as north,
        session(north, pki, "erin", users.engineer) as client,
    ):
        nodes = list(north._cranes[CRANE].nodes.variables.values())
        assert len(nodes) > 20
        for node in nodes:
            remote = client.get_node(node.nodeid)
            level = await remote.read_attribute(ua.AttributeIds.UserAccessLevel)
            assert level.Value.Value == ua.AccessLevel.CurrentRead.mask, node
        setpoint = await variable(client, "Axes/trolley/SetpointSpeed")
        with pytest.raises(UaStatusCodeError):
            await setpoint.write_value(ua.Variant(0.1, ua.VariantType.Double))
        assert at_rest.service.snapshot().supervisor.axes["trolley"].setpoint_mps == 0.0


async def test_subscription_sees_a_press_move_the_setpoint(
    at_rest: DemoRig, pki: Pki, users: Users, tmp_path: Path
) -> None:
    async with (
        serving(at_rest, north_config(pki, users), tmp_path / "audit.jsonl") as north,
        session(north, pki, "victor", users.viewer) as client,
    ):
        changes = Changes()
        subscription = await client.create_subscription(50, changes)
        nodes = {}
        for path in ("State", "Axes/trolley/SetpointSpeed", "RopeLength"):
            node = await variable(client, path)
            changes.names[node.nodeid] = path
            nodes[path] = node
        await subscription.subscribe_data_change(list(nodes.values()))
        await eventually(lambda: len(changes.values) == 3, 10, "the initial values")
        gateway = lambda: at_rest.service.snapshot().supervisor.state.name  # noqa: E731
        await eventually(lambda: changes.values["State"][-1] == gateway(), 5, "its state")
        assert changes.values["Axes/trolley/SetpointSpeed"][0] == 0.0
        assert math.isfinite(changes.values["RopeLength"][0])

        await press_until_moving(at_rest)
        speeds = lambda: changes.values["Axes/trolley/SetpointSpeed"]  # noqa: E731
        await eventually(lambda: max(speeds()) > 0.05, 15, "the setpoint rising by data change")
        assert set(changes.values["State"]) & MOVING, changes.values["State"]
        at_rest.sim.operate("release_forward")
        # at rest again: IDLE, or FAULT where a host stall on this busy machine lost the link
        # for a cycle (the setpoint then goes to 0 at once, and that must be seen too)
        await eventually(lambda: changes.values["State"][-1] in REST, 20, "at rest again")
        trolley = lambda: at_rest.service.snapshot().supervisor.axes["trolley"]  # noqa: E731
        await eventually(lambda: speeds()[-1] == trolley().setpoint_mps, 5, "the setpoint shown")
        # by exception: only changes were sent, not one value per update pass
        assert len(changes.values["RopeLength"]) < north.stats.passes


async def test_fault_alarm_and_acknowledge(
    at_rest: DemoRig, pki: Pki, users: Users, tmp_path: Path
) -> None:
    audit = tmp_path / "audit.jsonl"
    async with (
        serving(at_rest, north_config(pki, users), audit) as north,
        session(north, pki, "olivia", users.operator) as operator,
        session(north, pki, "victor", users.viewer) as viewer,
    ):
        changes = Changes()
        subscription = await operator.create_subscription(50, changes)
        await subscription.subscribe_events(operator.nodes.server, ua.ObjectIds.OffNormalAlarmType)
        await asyncio.sleep(0.3)
        at_rest.sim.operate("estop")
        active = lambda: [e for e in changes.events if getattr(e, "ActiveState/Id")]  # noqa: E731
        await eventually(lambda: bool(active()), 15, "the e-stop's alarm")
        alarm = active()[0]
        # the e-stop's, unless a host stall on this busy machine latched a fault just before
        latched = at_rest.service.snapshot().supervisor
        assert alarm.Message.Text == f"fault {int(latched.fault)}: {latched.fault_text}", alarm
        if latched.fault is not FaultCode.ESTOP:
            print(f"a fault latched before the e-stop: {latched.fault_text}")
        assert getattr(alarm, "AckedState/Id") is False
        assert alarm.Retain is True
        assert alarm.SourceName == CRANE
        condition_id = north._cranes[CRANE].nodes.fault.nodeid
        assert alarm.NodeId == condition_id  # the ConditionId, for Acknowledge

        comment = ua.LocalizedText("seen by olivia")
        event_id = ua.Variant(alarm.EventId, ua.VariantType.ByteString)
        with pytest.raises(BadUserAccessDenied):
            await viewer.get_node(condition_id).call_method(ACKNOWLEDGE, event_id, comment)
        stale = ua.Variant(b"not-an-event", ua.VariantType.ByteString)
        with pytest.raises(UaStatusCodeError, match="BadEventIdUnknown"):
            await operator.get_node(condition_id).call_method(ACKNOWLEDGE, stale, comment)
        await operator.get_node(condition_id).call_method(ACKNOWLEDGE, event_id, comment)
        acked = lambda: [e for e in changes.events if getattr(e, "AckedState/Id")]  # noqa: E731
        await eventually(lambda: bool(acked()), 10, "the acknowledged event")
        assert getattr(acked()[0], "ActiveState/Id") is True  # the e-stop is still open
        newest = ua.Variant(acked()[0].EventId, ua.VariantType.ByteString)
        with pytest.raises(UaStatusCodeError, match="BadConditionBranchAlreadyAcked"):
            await operator.get_node(condition_id).call_method(ACKNOWLEDGE, newest, comment)
        target = f"opcua:{CRANE}/acknowledge"
        outcomes = [(r.who, r.outcome) for r in audit_lines(audit, target)]
        assert outcomes == [
            ("victor", "refused"),  # a viewer
            ("olivia", "refused"),  # a stale event id
            ("olivia", "done"),
            ("olivia", "refused"),  # twice
        ]

        fault = await variable(operator, "FaultCode")
        assert await fault.read_value() == int(latched.fault)
        causes = await (await variable(operator, "PresentCauses")).read_value()
        assert f"code {int(FaultCode.ESTOP)}: e-stop opened" in causes

        # ConditionRefresh resends the retained condition: still active, now acknowledged
        before = len(changes.events)
        refresh = operator.get_node(ua.NodeId(ua.ObjectIds.ConditionType))
        await refresh.call_method(
            ua.NodeId(ua.ObjectIds.ConditionType_ConditionRefresh),
            ua.Variant(subscription.subscription_id, ua.VariantType.UInt32),
        )

        def ours() -> list[Any]:
            return [
                e for e in changes.events[before:] if getattr(e, "NodeId", None) == condition_id
            ]

        await eventually(lambda: bool(ours()), 10, "the refreshed condition")
        again = ours()[-1]
        assert again.Retain is True
        assert getattr(again, "ActiveState/Id") is True and getattr(again, "AckedState/Id") is True


async def test_stop_and_reset_by_role(
    at_rest: DemoRig, pki: Pki, users: Users, tmp_path: Path
) -> None:
    audit = tmp_path / "audit.jsonl"
    config = north_config(pki, users, allow_anonymous=True)
    async with serving(at_rest, config, audit) as north:
        stop = north._cranes[CRANE].nodes.stop.nodeid
        reset = north._cranes[CRANE].nodes.reset.nodeid
        crane = north._cranes[CRANE].nodes.crane.nodeid
        async with session(north, pki) as anonymous:
            shown = await (await variable(anonymous, "State")).read_value()
            assert shown in {state.name for state in GatewayState}  # anonymous reads
            with pytest.raises(BadUserAccessDenied):
                await anonymous.get_node(crane).call_method(stop)
        async with session(north, pki, "victor", users.viewer) as viewer:
            with pytest.raises(BadUserAccessDenied):
                await viewer.get_node(crane).call_method(stop)
        async with session(north, pki, "olivia", users.operator) as operator:
            elsewhere = north._cranes[CRANE].nodes.fault.nodeid  # not the method's object
            with pytest.raises(UaStatusCodeError, match="BadMethodInvalid"):
                await operator.get_node(elsewhere).call_method(stop)
            await press_until_moving(at_rest)
            state = lambda: at_rest.service.snapshot().supervisor.state  # noqa: E731
            await operator.get_node(crane).call_method(stop)
            # STOPPING, then at rest (a host stall's fault ends it at once: FAULT)
            await eventually(lambda: state() in STOPPED, 10, "stopping")
            with pytest.raises(UaStatusCodeError, match="BadRequestNotAllowed"):
                await operator.get_node(crane).call_method(reset)
            at_rest.sim.operate("release_forward")
        outcomes = [(r.who, r.outcome) for r in audit_lines(audit, f"opcua:{CRANE}/stop")]
        assert outcomes == [
            ("anonymous", "refused"),  # refused at the door: no intent, as REST's 401
            ("victor", "intent"),
            ("victor", "refused"),
            ("olivia", "intent"),
            ("olivia", "done"),
        ]
        resets = [(r.who, r.outcome) for r in audit_lines(audit, f"opcua:{CRANE}/reset")]
        assert resets == [("olivia", "intent"), ("olivia", "refused")]


async def test_reset_where_the_site_enables_it(
    at_rest: DemoRig, pki: Pki, users: Users, tmp_path: Path
) -> None:
    """Reset enabled for this crane only: refused while the e-stop is open (no reset clears
    it), sent once it is closed, and the fault clears; a viewer is still refused. The alarm
    it leaves is inactive and retained until acknowledged."""
    config = north_config(pki, users, cranes={CRANE: {"reset_enabled": True}})
    async with (
        serving(at_rest, config, tmp_path / "audit.jsonl") as north,
        session(north, pki, "olivia", users.operator) as operator,
        session(north, pki, "victor", users.viewer) as viewer,
    ):
        crane = north._cranes[CRANE].nodes.crane.nodeid
        reset = north._cranes[CRANE].nodes.reset.nodeid
        fault = lambda: at_rest.service.snapshot().supervisor.fault  # noqa: E731
        changes = Changes()
        subscription = await operator.create_subscription(50, changes)
        await subscription.subscribe_events(operator.nodes.server, ua.ObjectIds.OffNormalAlarmType)
        at_rest.sim.operate("estop")
        present = lambda: {c.code for c in at_rest.service.snapshot().supervisor.present}  # noqa: E731
        # present (and latched, unless a host stall latched another fault first)
        await eventually(lambda: FaultCode.ESTOP in present(), 15, "e-stop open")
        await eventually(lambda: fault() is not FaultCode.NONE, 5, "a fault latched")
        with pytest.raises(UaStatusCodeError, match="BadInvalidState"):
            await operator.get_node(crane).call_method(reset)
        at_rest.sim.operate("estop_release")
        at_rest.sim.operate("reset")  # the soft-PLC's safety chain, reset by hand
        await eventually(lambda: not at_rest.service.snapshot().supervisor.present, 15, "closed")
        with pytest.raises(BadUserAccessDenied):
            await viewer.get_node(crane).call_method(reset)
        await operator.get_node(crane).call_method(reset)
        await eventually(lambda: fault() is FaultCode.NONE, 15, "the fault reset")
        code = await variable(operator, "FaultCode")
        await eventually(lambda: north._cranes[CRANE].last["FaultCode"][0] == 0, 5, "shown")
        assert await code.read_value() == 0

        # the alarm: inactive now, but retained until acknowledged, then no longer retained
        cleared = lambda: [e for e in changes.events if e.Message.Text == "fault cleared"]  # noqa: E731
        await eventually(lambda: bool(cleared()), 10, "the cleared alarm")
        event = cleared()[0]
        assert (
            getattr(event, "ActiveState/Id") is False and getattr(event, "AckedState/Id") is False
        )
        assert event.Retain is True
        event_id = ua.Variant(event.EventId, ua.VariantType.ByteString)
        condition = operator.get_node(north._cranes[CRANE].nodes.fault.nodeid)
        await condition.call_method(ACKNOWLEDGE, event_id, ua.LocalizedText("cleared, seen"))
        acked = lambda: [e for e in changes.events if getattr(e, "AckedState/Id")]  # noqa: E731
        await eventually(lambda: bool(acked()), 10, "the acknowledged, cleared alarm")
        assert acked()[-1].Retain is False and getattr(acked()[-1], "ActiveState/Id") is False


async def test_per_crane_users_narrow_the_role(
    at_rest: DemoRig, pki: Pki, users: Users, tmp_path: Path
) -> None:
    """olivia is an operator, but this crane's site entry lists only erin: she reads it
    and may not stop it."""
    config = north_config(pki, users, cranes={CRANE: {"users": {"erin": "operator"}}})
    async with (
        serving(at_rest, config, tmp_path / "audit.jsonl") as north,
        session(north, pki, "olivia", users.operator) as operator,
    ):
        crane = north._cranes[CRANE].nodes.crane.nodeid
        with pytest.raises(BadUserAccessDenied):
            await operator.get_node(crane).call_method(north._cranes[CRANE].nodes.stop.nodeid)


@pytest.mark.parametrize(
    "who",
    ["anonymous-not-allowed", "wrong-token", "token-of-another", "untrusted-certificate"],
)
async def test_sessions_refused(
    at_rest: DemoRig, pki: Pki, users: Users, tmp_path: Path, who: str
) -> None:
    async with serving(at_rest, north_config(pki, users), tmp_path / "audit.jsonl") as north:
        attempt: dict[str, Any] = {
            "anonymous-not-allowed": {},
            "wrong-token": {"user": "olivia", "token": "not-a-token"},
            "token-of-another": {"user": "olivia", "token": users.viewer},
            "untrusted-certificate": {
                "user": "olivia",
                "token": users.operator,
                "certs": pki.rogue,
            },
        }[who]
        # ActivateSession's answer: no anonymous token offered, or NorthUserManager's refusal
        refused = (
            BadIdentityTokenRejected if who == "anonymous-not-allowed" else BadUserAccessDenied
        )
        with pytest.raises(refused):
            async with session(north, pki, **attempt):
                pass
        async with session(north, pki, "olivia", users.operator) as admitted:  # the server is up
            assert await (await variable(admitted, "CycleRunning")).read_value() is True


async def test_a_dead_cycle_is_shown_not_fatal(tmp_path: Path, pki: Pki, users: Users) -> None:
    """kill -9 of the crane's cycle process: the server goes on, CycleRunning and the
    restarted cycle's latched CYCLE_RESTARTED reach the client. A rig of its own: the kill
    leaves it latched."""
    (tmp_path / "rig").mkdir()
    with DemoRig("modbus", tmp_path / "rig", rig="lab-rig-2axis") as rig:
        state = lambda: rig.service.snapshot().supervisor.state  # noqa: E731
        await eventually(lambda: state() is GatewayState.IDLE, 30, "idle")
        async with (
            serving(rig, north_config(pki, users), tmp_path / "audit.jsonl") as north,
            session(north, pki, "victor", users.viewer) as client,
        ):
            changes = Changes()
            subscription = await client.create_subscription(20, changes)
            for path in ("CycleRunning", "FaultCode"):
                node = await variable(client, path)
                changes.names[node.nodeid] = path
                await subscription.subscribe_data_change(node)
            await eventually(lambda: len(changes.values) == 2, 10, "the initial values")
            pid = rig.service.snapshot().process.pid
            assert pid is not None
            os.kill(pid, signal.SIGKILL)
            restarted = int(FaultCode.CYCLE_RESTARTED)
            await eventually(
                lambda: restarted in changes.values["FaultCode"], 30, "CYCLE_RESTARTED shown"
            )
            passes = north.stats.passes
            await eventually(lambda: north.stats.passes > passes + 3, 5, "the loop goes on")
            text = await (await variable(client, "FaultText")).read_value()
            assert text, "the fault's text"


async def test_two_cranes_on_one_server(
    at_rest: DemoRig, tmp_path: Path, pki: Pki, users: Users
) -> None:
    """The site's several cranes: one object each under Cranes, each with its own axes,
    alarm and access. The second is the one-axis lab rig, on a soft-PLC of its own, where
    olivia is only a viewer."""
    (tmp_path / "rig").mkdir()
    with DemoRig("modbus", tmp_path / "rig") as second:
        state = lambda: second.service.snapshot().supervisor.state  # noqa: E731
        await eventually(lambda: state() is GatewayState.IDLE, 30, "the second crane idle")
        config = north_config(pki, users, cranes={"bay-2": {"users": {"olivia": "viewer"}}})
        cranes = [NorthCrane(CRANE, at_rest.service), NorthCrane("bay-2", second.service)]
        actions = Actions(EventLog(), AuditLog(tmp_path / "audit.jsonl"))
        async with (
            OpcUaNorth(config, cranes, actions) as north,
            session(north, pki, "olivia", users.operator) as client,
        ):
            ns = await client.get_namespace_index(NAMESPACE)
            folder = await client.nodes.objects.get_child(f"{ns}:Cranes")
            names = {(await c.read_browse_name()).Name for c in await folder.get_children()}
            assert names == {CRANE, "bay-2"}
            robotics = await client.get_namespace_index(ROBOTICS)
            axes = await folder.get_child([f"{ns}:bay-2", f"{robotics}:Axes"])
            assert [(await a.read_browse_name()).Name for a in await axes.get_children()] == [
                "trolley"
            ]
            changes = Changes()
            subscription = await client.create_subscription(50, changes)
            await subscription.subscribe_events(
                client.nodes.server, ua.ObjectIds.OffNormalAlarmType
            )
            await asyncio.sleep(0.3)
            second.sim.operate("estop")
            await eventually(lambda: bool(changes.events), 15, "the second crane's alarm")
            assert {e.SourceName for e in changes.events} == {"bay-2"}
            first_fault = client.get_node(north._cranes[CRANE].nodes.variables["FaultCode"].nodeid)
            assert await first_fault.read_value() == int(
                at_rest.service.snapshot().supervisor.fault
            )
            second_crane = north._cranes["bay-2"].nodes
            with pytest.raises(BadUserAccessDenied):
                await client.get_node(second_crane.crane.nodeid).call_method(
                    second_crane.stop.nodeid
                )
            first = north._cranes[CRANE].nodes
            await client.get_node(first.crane.nodeid).call_method(first.stop.nodeid)
