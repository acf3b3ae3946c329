"""Supervision of the cycle process: replaced when it dies or hangs, within a budget, and
gone when the gateway is.

No PLC is needed: pointed at a loopback port nobody listens on, the cycle runs with its
link down (refusal LINK_LOST), which is all that supervision looks at. What a restart
does to a crane is tested against crane-sim in test_hil_cycle_restart.py.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
from prometheus_client import generate_latest

from gateway.codes import FaultCode, GatewayState
from gateway.control import cycle_host
from gateway.control.channel import Stop
from gateway.control.cycle_host import CycleHost, CycleUnavailable, RestartPolicy
from gateway.control.payload_plans import plan_profile
from gateway.control.realtime import RealtimeConfig
from gateway.control.telemetry import TelemetryBuffer
from gateway.profiles import load_profile
from gateway.service import GatewayService
from tests.api_support import profile_copy
from tests.sim_support import port_nobody_serves, wait_until
from tests.tiers import WALL_CLOCK

pytestmark = [pytest.mark.slow, WALL_CLOCK]


def process_gone(pid: int) -> bool:
    """Exited (a zombie nobody reaped counts as gone)."""
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except FileNotFoundError:
        return True
    return state in ("Z", "X")


@pytest.fixture
def profile(tmp_path: Path) -> Iterator[Path]:
    with port_nobody_serves() as port:
        yield profile_copy(tmp_path, port)


@pytest.fixture
def service(profile: Path) -> Iterator[GatewayService]:
    service = GatewayService(profile)
    service.start()
    yield service
    service.stop()


def test_a_killed_cycle_process_is_replaced_at_rest_with_the_fault_latched(
    service: GatewayService,
) -> None:
    before = service.snapshot()
    assert before.process.running and before.process.restarts == 0
    realtime = before.process.realtime
    assert realtime is not None and realtime.affinity and realtime.scheduler and realtime.gc
    old_pid = before.process.pid
    assert old_pid is not None
    seq = service.telemetry.next_seq()
    os.kill(old_pid, signal.SIGKILL)
    wait_until(lambda: not service.snapshot().process.running, 2, "the death noticed")
    down = service.snapshot()
    assert down.supervisor.state is GatewayState.FAULT
    assert down.supervisor.fault is FaultCode.CYCLE_RESTARTED
    assert "killed by SIGKILL" in down.supervisor.fault_text
    assert down.link.state == "disconnected"
    with pytest.raises(CycleUnavailable, match="killed by SIGKILL"):
        service.request_reset()

    wait_until(lambda: service.snapshot().process.running, 30, "a new cycle process")
    after = service.snapshot()
    assert after.process.pid != old_pid and after.process.restarts == 1
    assert after.process.last_exit == "killed by SIGKILL"
    assert after.supervisor.fault is FaultCode.CYCLE_RESTARTED  # latched until reset
    assert after.supervisor.fault_text.endswith("killed by SIGKILL")
    assert after.supervisor.direction == 0 and after.supervisor.setpoint_mps == 0.0
    # telemetry and metrics run on: sequence numbers continue, counters keep counting
    samples = service.telemetry.since(seq)
    assert [s.seq for s in samples] == list(range(samples[0].seq, samples[-1].seq + 1))
    assert samples[-1].fault_code == FaultCode.CYCLE_RESTARTED
    cycles = next(
        line
        for line in generate_latest(service.metrics.registry).decode().splitlines()
        if line.startswith("crane_cycles_total")
    )
    assert float(cycles.split()[-1]) >= samples[-1].seq + 1 - 2  # a cycle or two unpumped
    service.request_stop()  # commands reach the new process


def test_restarts_are_bounded_then_the_cycle_is_reported_down(profile: Path) -> None:
    host = CycleHost(
        plan_profile(load_profile(profile)),
        TelemetryBuffer(),
        RealtimeConfig(),
        RestartPolicy(max_restarts=1, window_s=600, backoff_s=(0.0,)),
    )
    host.start()
    try:
        first = host.status().pid
        assert first is not None
        os.kill(first, signal.SIGKILL)
        wait_until(lambda: host.status().restarts == 1 and host.running, 30, "one restart")
        second = host.status().pid
        assert second is not None and second != first
        os.kill(second, signal.SIGKILL)
        time.sleep(3.0)  # a restart would have started by now (the first took < 3 s)
        status = host.status()
        assert not status.running and status.restarts == 1 and process_gone(second)
        with pytest.raises(CycleUnavailable, match="not running"):
            host.send(Stop())
    finally:
        host.stop()


def test_a_hung_cycle_process_is_killed_and_replaced(
    service: GatewayService, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(cycle_host, "HANG_S", 1.0)
    pid = service.snapshot().process.pid
    assert pid is not None
    os.kill(pid, signal.SIGSTOP)  # alive, but no cycle runs
    wait_until(lambda: service.snapshot().process.restarts == 1, 30, "the hung process replaced")
    assert process_gone(pid)
    assert service.snapshot().process.last_exit.startswith("no cycle for ")
    assert service.snapshot().supervisor.fault is FaultCode.CYCLE_RESTARTED


GATEWAY = """
import sys, time
from gateway.service import GatewayService
if __name__ == "__main__":
    service = GatewayService(sys.argv[1])
    service.start()
    print(service.snapshot().process.pid, flush=True)
    time.sleep(60)
"""


def test_the_cycle_process_ends_with_the_gateway(profile: Path, tmp_path: Path) -> None:
    """A gateway killed outright leaves no cycle driving a crane that nobody supervises."""
    script = tmp_path / "gateway_main.py"
    script.write_text(GATEWAY, encoding="utf-8")
    gateway = subprocess.Popen(
        [sys.executable, str(script), str(profile)], stdout=subprocess.PIPE, text=True
    )
    try:
        assert gateway.stdout is not None
        cycle_pid = int(gateway.stdout.readline())
        assert not process_gone(cycle_pid)
        gateway.kill()
        gateway.wait(5)
        wait_until(lambda: process_gone(cycle_pid), 5, "the orphaned cycle process to stop")
    finally:
        gateway.kill()
        gateway.wait(5)
