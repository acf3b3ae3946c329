"""Hardware-in-the-loop: a client not built on our library (node-opcua, in a Node process)
against the northbound OPC UA server on a real two-axis gateway and soft-PLC.

Over Basic256Sha256 SignAndEncrypt, pinning the server's certificate, it browses the
crane by browse names from the root, reads its state and rope length, subscribes to them,
calls Stop as an operator once the crane moves, receives the e-stop as an alarm and
acknowledges it; a viewer's Stop is refused and an anonymous session is not admitted.
node-opcua comes from tests/node_opcua's lock file (`npm ci --prefix tests/node_opcua`,
in .ci/run); without it this test fails, saying so.
"""

from __future__ import annotations

import asyncio
import json
import time
from pathlib import Path
from typing import Any

import pytest
from cryptography import x509
from cryptography.hazmat.primitives import serialization

from gateway.codes import FaultCode, GatewayState
from gateway.demo.runner import DemoRig
from gateway.north.opcua_model import NAMESPACE, ROBOTICS
from tests.north_opcua_support import (
    CLIENT_URI,
    CRANE,
    audit_lines,
    eventually,
    make_pki,
    make_users,
    north_config,
    press_until_moving,
    serving,
)

pytestmark = [pytest.mark.hil]

CLIENT_DIR = Path(__file__).parent / "node_opcua"
NODE = "/usr/bin/node"
MARK = "north-test "  # client.mjs's lines start with it
STEP_TIMEOUT_S = 60.0  # node-opcua's first connect loads its modules: seconds on a busy host


def pem_of(der: Path, target: Path) -> Path:
    certificate = x509.load_der_x509_certificate(der.read_bytes())
    target.write_bytes(certificate.public_bytes(serialization.Encoding.PEM))
    return target


async def next_line(process: asyncio.subprocess.Process, seen: list[dict[str, Any]]) -> dict:
    """The client's next step (node-opcua's own log lines on stdout are printed, not read)."""
    assert process.stdout is not None
    while True:
        raw = await asyncio.wait_for(process.stdout.readline(), STEP_TIMEOUT_S)
        assert raw, f"node-opcua's client ended early after {seen}"
        text = raw.decode(errors="replace")
        if text.startswith(MARK):
            break
        print(f"node-opcua: {text.rstrip()}")
    line: dict[str, Any] = json.loads(text.removeprefix(MARK))
    seen.append(line)
    assert line["step"] != "error", line["error"]
    return line


async def until_step(process: asyncio.subprocess.Process, step: str, seen: list[dict]) -> dict:
    while True:
        line = await next_line(process, seen)
        if line["step"] == step:
            return line


async def test_node_opcua_browses_subscribes_gets_the_alarm_and_stops(tmp_path: Path) -> None:
    if not (CLIENT_DIR / "node_modules" / "node-opcua").is_dir():
        pytest.fail(
            "node-opcua is not installed: run `npm ci --prefix tests/node_opcua --no-audit "
            "--no-fund` (.ci/run does) before this test"
        )
    pki = await asyncio.to_thread(make_pki, tmp_path / "pki")
    users = make_users(tmp_path)
    settings = {
        "crane": CRANE,
        "namespace": NAMESPACE,
        "clientCertificate": str(pem_of(pki.certs.client_certificate, tmp_path / "client.pem")),
        "clientKey": str(pki.certs.client_private_key),
        "serverCertificate": str(pki.certs.server_certificate),
        "pki": str(tmp_path / "node-pki"),
        "applicationUri": CLIENT_URI,
        "operator": {"user": "olivia", "token": users.operator},
        "viewer": {"user": "victor", "token": users.viewer},
        "timeoutMs": int(STEP_TIMEOUT_S * 1000),
    }
    audit = tmp_path / "audit.jsonl"
    (tmp_path / "rig").mkdir()
    with DemoRig("modbus", tmp_path / "rig", rig="lab-rig-2axis") as rig:
        state = lambda: rig.service.snapshot().supervisor.state  # noqa: E731
        await eventually(lambda: state() is GatewayState.IDLE, 30, "gateway idle")
        async with serving(rig, north_config(pki, users), audit) as north:
            settings["endpoint"] = north.endpoint
            config_file = tmp_path / "client.json"
            config_file.write_text(json.dumps(settings), encoding="utf-8")
            started = time.monotonic()
            process = await asyncio.create_subprocess_exec(
                NODE,
                str(CLIENT_DIR / "client.mjs"),
                str(config_file),
                cwd=CLIENT_DIR,
                stdout=asyncio.subprocess.PIPE,
                stderr=asyncio.subprocess.PIPE,
            )
            seen: list[dict[str, Any]] = []
            try:
                browsed = await until_step(process, "browsed", seen)
                read = await until_step(process, "read", seen)
                await until_step(process, "subscribed", seen)
                await press_until_moving(rig)
                stop = await until_step(process, "stop", seen)
                await eventually(lambda: state() is not GatewayState.CRUISING, 10, "stopping")
                rig.sim.operate("release_forward")
                rest = (GatewayState.IDLE, GatewayState.FAULT)
                await eventually(lambda: state() in rest, 20, "at rest")
                rig.sim.operate("estop")
                alarm = await until_step(process, "alarm", seen)
                acknowledged = await until_step(process, "acknowledged", seen)
                viewer = await until_step(process, "viewer-stop", seen)
                anonymous = await until_step(process, "anonymous", seen)
                await until_step(process, "done", seen)
                assert await asyncio.wait_for(process.wait(), 10) == 0
            finally:
                if process.returncode is None:
                    process.kill()
                    await process.wait()
                assert process.stderr is not None
                errors = (await process.stderr.read()).decode(errors="replace")
            print(
                f"node-opcua client: {time.monotonic() - started:.1f} s; stderr: {errors[-2000:]}"
            )

    ours = {f"{NAMESPACE}|{name}" for name in ("State", "RopeLength", "Stop", "Fault")}
    assert ours | {f"{ROBOTICS}|Axes"} <= set(browsed["children"]), browsed["children"]
    assert sorted(browsed["axes"]) == ["bridge", "trolley"]
    # IDLE, unless a host stall on this busy machine latched a fault just then
    assert read["state"] in {"IDLE", "FAULT"} and read["status"] == ["Good", "Good"]
    assert 0.1 < read["rope"] < 20.0
    changes = [line for line in seen if line["step"] == "change"]
    states = [c["value"] for c in changes if c["path"] == "State"]
    assert {"IDLE", "STOPPING"} <= set(states), states  # by data change, as the crane went
    speeds = [c["value"] for c in changes if c["path"] == "Axes/trolley/SetpointSpeed"]
    assert max(speeds) > 0.0, speeds
    assert any(c["path"] == "RopeLength" for c in changes)
    assert stop["status"] == "Good"
    assert alarm["message"] == f"fault {int(FaultCode.ESTOP)}: e-stop opened"
    assert alarm["acked"] is False and alarm["retain"] is True and alarm["severity"] == 800
    assert acknowledged == {"step": "acknowledged", "status": "Good", "active": True}
    assert viewer["status"] == "BadUserAccessDenied"
    assert anonymous["session"] is False, anonymous
    stops = [(r.who, r.outcome) for r in audit_lines(audit, f"opcua:{CRANE}/stop")]
    assert stops == [
        ("olivia", "intent"),
        ("olivia", "done"),
        ("victor", "intent"),
        ("victor", "refused"),
    ]
