"""Hardware-in-the-loop: the gateway against the soft-PLC over real loopback sockets.

The soft-PLC runs in its own process (`crane-sim`), the gateway's cycle in the process its
service starts from here; swing is measured by the simulator (its recording), never by the
gateway. One run per transport of what sockets and wall time are the subject of: a shaped
move's residual swing with real scheduling, the PLC killed and back on the same port (a
reconnect over TCP), a REST reset refused (409) for a drive fault still present, and the
PLC's watchdog on a gateway that stopped. The cycle's other
behaviour (releases mid-move, the e-stop, drive faults, both buttons, no shaping) is tested
cycle by cycle in virtual time: tests/test_virtual_gateway.py.
"""

from __future__ import annotations

import asyncio
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest

from gateway.api.app import create_app
from gateway.api.server import ApiServer
from gateway.audit import read_audit
from gateway.codes import FAULT_TEXT, FaultCode, GatewayState
from gateway.demo.runner import DemoRig
from tests.api_support import AUTH, TOKEN
from tests.fault_matrix_table import ROWS_KEY, Row
from tests.hil_support import (
    fault,
    idle,
    press_until_cruising,
    recover,
    state,
    wait_until,
)
from tests.host_faults import rerun_after_host_stalls

pytestmark = [pytest.mark.hil]


@pytest.fixture(scope="module", params=["modbus", "opcua"])
def rig(request, tmp_path_factory) -> Iterator[DemoRig]:
    workdir: Path = tmp_path_factory.mktemp(f"hil-{request.param}")
    with DemoRig(request.param, workdir) as rig:
        yield rig


@pytest.fixture(autouse=True)
def back_to_rest(rig: DemoRig) -> Iterator[None]:
    """Whatever a test left behind (a fault, a held button), the next one starts at rest."""
    yield
    running = rig.service.snapshot().process.running
    if running and rig.sim.process and rig.sim.process.poll() is None:
        recover(rig)


@rerun_after_host_stalls
def test_killed_simulator_faults_within_three_cycles_and_needs_reset_and_press(rig) -> None:
    press_until_cruising(rig)
    seq = rig.service.telemetry.next_seq()
    rig.sim.kill()
    # In the telemetry, not the status: the status comes first, the cycle's sample at its end.
    wait_until(
        lambda: any(s.fault_code == FaultCode.LINK_LOST for s in rig.service.telemetry.since(seq)),
        2,
        "link loss reported",
    )
    samples = rig.service.telemetry.since(seq)
    first_fault = next(s for s in samples if s.fault_code == FaultCode.LINK_LOST)
    healthy = [s for s in samples if s.seq < first_fault.seq and s.trolley_speed_mps is not None]
    last_answer = healthy[-1].seq if healthy else seq
    assert first_fault.seq - last_answer <= 3
    assert first_fault.setpoint_mps == 0.0

    rig.sim.start()  # the PLC comes back on the same port
    wait_until(lambda: rig.service.snapshot().link.state == "connected", 30, "reconnect")
    assert rig.service.snapshot().link.reconnects >= 1
    rig.sim.operate("press_forward")
    time.sleep(0.5)
    assert state(rig) is GatewayState.FAULT  # no motion after a reconnect without a reset
    assert rig.sim.state()["inputs"]["trolley_speed_mps"] == 0.0
    rig.service.request_reset()
    wait_until(lambda: idle(rig), 10, "idle after reset")
    time.sleep(0.3)
    assert rig.sim.state()["inputs"]["trolley_speed_mps"] == 0.0  # button still held: no start
    rig.sim.operate("release_forward")
    time.sleep(0.1)  # a real release: the gateway must see it (it samples every 20 ms)
    press_until_cruising(rig)
    rig.sim.operate("release_forward")
    wait_until(lambda: idle(rig), 10, "at rest")


def test_a_reset_refused_for_a_present_drive_fault_answers_409_naming_it(
    rig: DemoRig, tmp_path: Path, pytestconfig: pytest.Config
) -> None:
    """Over REST on the rig's transport: the drive's fault, its cause still there, is
    named in the 409 and the audit's refusal; once its cause is gone the reset clears."""
    audit = tmp_path / "audit.jsonl"
    server = ApiServer(create_app(rig.service, TOKEN, tmp_path, audit_file=audit), "127.0.0.1", 0)
    serving = threading.Thread(target=asyncio.run, args=(server.serve(),), daemon=True)
    serving.start()
    try:
        wait_until(lambda: server.server.started, 10, "uvicorn to start")
        rig.sim.operate("drive_fault")
        wait_until(lambda: fault(rig) is FaultCode.DRIVE_FAULT, 2, "drive fault latched")
        with httpx.Client(base_url=server.url, headers=AUTH, timeout=5) as client:
            asked = time.monotonic()
            refused = client.post("/api/v1/reset")
            answered_s = time.monotonic() - asked
            body = refused.json()
            assert refused.status_code == 409, refused.text
            assert [c["code"] for c in body["present"]] == [4]
            assert body["present"][0]["text"] == FAULT_TEXT[FaultCode.DRIVE_FAULT]
            assert "code 4: drive fault" in body["detail"]
            assert fault(rig) is FaultCode.DRIVE_FAULT and rig.sim.state()["drive_fault"]
            outputs = rig.sim.state()["outputs"]
            safe = not outputs["run"] and outputs["frequency_setpoint_hz"] == 0.0
            assert safe
            lines = [r for r in read_audit(audit) if r.action == "reset"]
            assert [(r.outcome, r.status) for r in lines] == [("intent", None), ("refused", 409)]
            assert "code 4: drive fault" in lines[1].detail
            ready = client.get("/api/v1/ready").json()
            assert any("present now: code 4: drive fault" in r for r in ready["reasons"])

            rig.sim.operate("drive_fault_clear")
            assert client.post("/api/v1/reset").status_code == 202
            wait_until(lambda: idle(rig), 5, "idle after the reset")
        transport = rig.service.profile.plc.transport  # type: ignore[union-attr]
        print(f"\n{transport}: reset refused with 409 in {answered_s * 1e3:.0f} ms")
        pytestconfig.stash.setdefault(ROWS_KEY, []).append(
            Row(
                case="4: REST reset while a drive fault is present",
                transport=transport,
                expected="409 naming code 4, audited refused",
                observed=f"409 in {answered_s * 1e3:.0f} ms, code 4 named, audit refused",
                time_to_fault_ms=None,
                bound_ms=None,
                safe_outputs=safe,
                recovered=True,
            )
        )
    finally:
        server.request_exit()
        serving.join(10)


def test_killed_gateway_is_stopped_by_the_plc_watchdog(rig: DemoRig) -> None:
    """Last: it stops the rig's gateway. The PLC sees the heartbeat freeze mid-move."""
    press_until_cruising(rig)
    rig.service.stop()  # nothing left to recover: back_to_rest sees no cycle running
    # The 200 ms + ramp timing is checked tick-exact in tests/test_sim_plc.py; here, over
    # real sockets and processes, that the trip happens and stops the trolley.
    wait_until(lambda: rig.sim.state()["watchdog_tripped"], 3, "watchdog trip")
    wait_until(lambda: rig.sim.state()["inputs"]["trolley_speed_mps"] == 0.0, 5, "stopped")
    time.sleep(0.3)
    assert rig.sim.state()["watchdog_tripped"]  # latched until the fault-reset bit
