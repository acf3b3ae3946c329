"""POST /api/v1/settle: who may ask, when it is refused (409, with the reason) and that it
reaches the supervisor through the cycle process's command path, audited like stop and
reset."""

from __future__ import annotations

import threading
from multiprocessing import Pipe
from pathlib import Path

import pytest

from gateway.audit import DEFAULT_NAME, read_audit
from gateway.codes import FaultCode, GatewayState
from gateway.control import cycle_process
from gateway.control.channel import Settle, Shutdown
from gateway.profiles import load_profile
from gateway.tokens import Role, add_token
from sim_plant.virtual_rig import VirtualRig
from tests.api_support import AUTH, TOKEN, gateway_state, offline_service, rig, running_app
from tests.sim_support import REPO, until

SETTLE = "/api/v1/settle"


def bearer(token: str) -> dict[str, str]:
    return {"Authorization": f"Bearer {token}"}


async def test_an_operator_may_ask_a_viewer_may_not(tmp_path: Path) -> None:
    users = tmp_path / "users.json"
    viewer = add_token(users, "vic", Role.VIEWER)
    operator = add_token(users, "ann", Role.OPERATOR)
    service = offline_service(tmp_path)  # never started: a command let through is 503
    audit = tmp_path / "audit.jsonl"
    options = {"users_file": users, "audit_file": audit}
    async with running_app(service, TOKEN, tmp_path, **options) as (_app, client):
        refused = await client.post(SETTLE, headers=bearer(viewer))
        assert refused.status_code == 403
        assert "needs operator or above" in refused.json()["detail"]
        assert (await client.post(SETTLE)).status_code == 401
        assert (await client.post(SETTLE, headers=bearer(operator))).status_code == 503
    summary = [(r.who, r.action, r.outcome, r.status) for r in read_audit(audit)]
    assert summary == [
        ("vic", "settle", "refused", 403),
        ("anonymous", "settle", "refused", 401),
        ("ann", "settle", "intent", None),
        ("ann", "settle", "refused", 503),
    ]


@pytest.mark.parametrize("profile", ["lab-rig-modbus.toml", "industrial-example-modbus.toml"])
def test_the_command_reaches_the_supervisor_through_the_cycle_pipe(profile: str) -> None:
    """The cycle process's command thread, on a real pipe, with a real supervisor and loop."""
    crane = VirtualRig(load_profile(REPO / "plc_profiles" / profile))
    cycle = cycle_process._Cycle(crane.supervisor, crane.link, crane.loop, crane.lock)
    ours, theirs = Pipe()
    replies = cycle_process._Replies(theirs)
    stop = threading.Event()
    thread = threading.Thread(
        target=cycle_process._serve_commands, args=(theirs, replies, cycle, stop)
    )
    thread.start()
    assert crane.supervisor.settle_requested is False
    ours.send(Settle())
    ours.send(Shutdown())
    thread.join(5)
    assert not thread.is_alive()
    assert crane.supervisor.settle_requested is True


@pytest.mark.hil
async def test_accepted_at_rest_refused_moving_and_not_ready(tmp_path: Path) -> None:
    async with rig(tmp_path) as crane:
        client = crane.client
        accepted = await client.post(SETTLE, headers=AUTH)
        assert accepted.status_code == 202
        assert accepted.json() == {"command": "settle", "state": "IDLE"}

        crane.plc.operate("press_forward")
        await until(lambda: gateway_state(crane.service) is GatewayState.CRUISING, 10, "cruise")
        moving = await client.post(SETTLE, headers=AUTH)
        assert moving.status_code == 409
        assert moving.json()["detail"] == "trolley not at rest (cruising)"
        crane.plc.operate("release_forward")
        await until(lambda: gateway_state(crane.service) is GatewayState.IDLE, 15, "at rest")

        crane.plc.operate("remote_disable")
        await until(lambda: gateway_state(crane.service) is GatewayState.DISABLED, 5, "disabled")
        disabled = await client.post(SETTLE, headers=AUTH)
        assert disabled.status_code == 409
        assert "trolley disabled (remote enable off" in disabled.json()["detail"]
        crane.plc.operate("remote_enable")

        crane.plc.operate("estop")
        await until(lambda: gateway_state(crane.service) is GatewayState.FAULT, 5, "e-stop")
        latched = await client.post(SETTLE, headers=AUTH)
        assert latched.status_code == 409
        detail = latched.json()["detail"]
        assert detail.startswith(f"fault {FaultCode.ESTOP.value} latched: e-stop opened")
        assert "needs a reset" in detail
    records = [r for r in read_audit(crane.profile.with_name(DEFAULT_NAME)) if r.action == "settle"]
    outcomes = [(r.outcome, r.status) for r in records]
    assert outcomes == [("intent", None), ("done", 202)] + [("intent", None), ("refused", 409)] * 3
    assert records[3].detail == "trolley not at rest (cruising)"
