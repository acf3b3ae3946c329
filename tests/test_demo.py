"""`crane-gateway demo`: a PLC-watchdog trip at start, --sim-port, and nothing left behind.

The trip is a real one: the gateway's control-cycle process is frozen (SIGSTOP, then
SIGCONT 0.4 s later) as a host stall would, so the soft-PLC in its own process sees the
gateway's heartbeat stand still for longer than its 200 ms watchdog and trips. Once before
the demo's first move (the trip latched at rest) and once just as the first press goes out
(the fault comes before any setpoint): the demo resets and presses again, and the move
that follows is as calm as any.

The command line runs as a subprocess with its own TMPDIR: stopped by SIGTERM while it
starts and while it serves, it leaves no process and no folder behind. That a regular
`pip install .` runs `demo --once` and removes its folder is `.ci/fresh_install_demo`'s
job (a fresh venv takes minutes: not in this suite).
"""

from __future__ import annotations

import os
import queue
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from gateway.codes import FaultCode
from gateway.demo.runner import DemoPlan, DemoRig, measure, play
from tests.hil_support import calm_bound, wait_until
from tests.host_faults import ATTEMPTS, HostStall, Mark

pytestmark = [pytest.mark.hil]

REPO = Path(__file__).resolve().parents[1]
STALL_S = 0.4  # twice the soft-PLC's watchdog (200 ms)
# Starting Python, numba and crane-sim on a 2-core machine that other work keeps busy has
# taken over 30 s; the bounds are for a hang, not for speed.
START_S = 120


def freeze(pid: int, seconds: float) -> threading.Timer:
    """Stop ``pid`` now and let it go on after ``seconds``: a host stall of that process."""
    os.kill(pid, signal.SIGSTOP)
    thaw = threading.Timer(seconds, os.kill, (pid, signal.SIGCONT))
    thaw.start()
    return thaw


def stall_after_the_freezes(rig: DemoRig, thawed_at: float, mark: Mark) -> str | None:
    """Why the move's link loss is the host's: a stall of the gateway after this test's own
    freezes ended (``thawed_at``, monotonic), or of the soft-PLC since ``mark``, at least the
    link-loss time less two cycles long (None: nothing measured says so)."""
    control = rig.service.running.control
    if rig.service.snapshot().supervisor.fault is not FaultCode.LINK_LOST:
        return None
    epoch = rig.service.epoch
    samples = rig.service.telemetry.since(mark.seq, limit=1_000_000)
    gateway_ms = max((s.output_delay_ms for s in samples if epoch + s.t > thawed_at), default=0)
    sim_stalls = rig.sim.state()["stalls"]
    sim_ms = max((lag for t, lag in sim_stalls if t >= mark.sim_time_s), default=0.0)
    stall_ms = max(gateway_ms, sim_ms)
    if stall_ms < (control.link_loss_s - 2 * control.cycle_s) * 1e3:
        return None
    return f"link lost after a host stall of {stall_ms:.0f} ms (soft-PLC {sim_ms:.0f} ms)"


@pytest.mark.flaky(reruns=ATTEMPTS - 1, only_rerun=[HostStall.__name__])
def test_a_watchdog_trip_at_start_is_reset_and_the_move_after_it_is_calm(tmp_path: Path):
    with DemoRig("modbus", tmp_path) as rig:
        wait_until(lambda: rig.sim.state()["gateway_live"], 10, "the PLC sees the gateway")
        pid = rig.service.snapshot().process.pid
        assert pid is not None
        freeze(pid, STALL_S).join()
        wait_until(lambda: rig.sim.state()["watchdog_tripped"], 5, "the PLC's watchdog trip")

        # The second stall begins just before the first press reaches the PLC.
        real_operate, stalls, thawed = rig.sim.operate, [], []

        def operate(do: str, **fields: float) -> dict:
            if do == "press_forward" and not stalls:
                thawed.append(time.monotonic() + STALL_S + 0.1)  # the freeze's end, and a cycle
                stalls.append(freeze(pid, STALL_S))
            return real_operate(do, **fields)

        rig.sim.operate = operate  # type: ignore[method-assign]
        notes: list[str] = []
        plan = DemoPlan(methods=("erl",), cruise_s=1.5, settle_s=2.0)  # cruise > STEADY_S
        seq = rig.service.telemetry.next_seq()
        mark = Mark.of(rig)
        try:
            played = play(plan, rig.sim, rig.service, notes.append)
        except RuntimeError as error:  # a fault in the move itself: a host stall's, if measured
            if not stalls:
                raise
            stalls[0].join()
            why = stall_after_the_freezes(rig, thawed[0], mark)
            if why is None:
                raise
            raise HostStall(why) from error
        rows = measure(rig.record, played, plan.settle_s)
        stalls[0].join()
        assert rig.service.snapshot().process.restarts == 0  # the same cycle process, thawed

        resets = [n for n in notes if n.endswith("at rest: reset")]
        assert len(resets) == 2 and all("watchdog tripped" in n for n in resets), notes
        assert any("pressed again" in n for n in notes), notes
        assert [r.kind for r in rows] == ["accelerate", "decelerate"]
        bound, why = calm_bound(rig, seq, rows)
        for row in rows:
            assert row.residual_dmp_deg <= bound, (why, row)


# -- the command line --------------------------------------------------------------------


class Demo:
    """`crane-gateway demo` in a subprocess, its output read line by line."""

    def __init__(self, tmp_path: Path, *args: str) -> None:
        self.tmp = tmp_path / "tmp"
        self.tmp.mkdir()
        env = {**os.environ, "PYTHONPATH": str(REPO), "TMPDIR": str(self.tmp)}
        self.process = subprocess.Popen(
            [sys.executable, "-m", "gateway.cli", "demo", "--api", "127.0.0.1:0", *args],
            cwd=tmp_path,
            env=env,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
        )
        self.lines: queue.Queue[str] = queue.Queue()
        self.output: list[str] = []
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        assert self.process.stdout is not None
        for line in self.process.stdout:
            self.lines.put(line)

    def wait_for_line(self, words: str, timeout_s: float) -> str:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            try:
                line = self.lines.get(timeout=0.1)
            except queue.Empty:
                continue
            self.output.append(line)
            if words in line:
                return line
        raise AssertionError(f"no line with {words!r} in {timeout_s} s: {self.output}")

    def descendants(self) -> set[int]:
        """Every live process below the demo (crane-sim, the cycle, multiprocessing's)."""
        found: set[int] = set()
        parents = [self.process.pid]
        while parents:
            parent = parents.pop()
            for task in Path(f"/proc/{parent}/task").glob("*"):
                try:
                    children = (task / "children").read_text().split()
                except OSError:
                    continue
                for child in map(int, children):
                    if child not in found:
                        found.add(child)
                        parents.append(child)
        return found

    def finish(self, timeout_s: float = START_S) -> tuple[int, str]:
        code = self.process.wait(timeout_s)
        time.sleep(0.2)  # the reader's last lines
        while not self.lines.empty():
            self.output.append(self.lines.get())
        return code, "".join(self.output)

    def kill(self) -> None:
        if self.process.poll() is None:
            self.process.kill()
            self.process.wait(10)


@pytest.fixture
def demo_factory(tmp_path: Path) -> Iterator:
    started: list[Demo] = []

    def start(name: str, *args: str) -> Demo:
        folder = tmp_path / name
        folder.mkdir()
        started.append(Demo(folder, *args))
        return started[-1]

    yield start
    for demo in started:
        demo.kill()


def alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().split(") ")[-1].split()[0]
    except OSError:
        return False
    return state != "Z"


@pytest.mark.timeout(4 * START_S)
def test_sigterm_while_starting_and_while_serving_leaves_nothing_behind(demo_factory) -> None:
    serving = demo_factory("serving")
    starting = demo_factory("starting")

    # While starting: once crane-sim runs, before the gateway's cycle is up.
    wait_until(lambda: len(starting.descendants()) >= 1, START_S, "crane-sim started")
    below = starting.descendants()
    starting.process.send_signal(signal.SIGTERM)
    code, output = starting.finish()
    assert code == 143, output  # 128 + SIGTERM, as `run` exits: every finally ran

    # While serving: the scenario plays; a graceful stop.
    line = serving.wait_for_line("soft-PLC on", START_S)
    sim_port = int(line.split("127.0.0.1:", 1)[1].split(",", 1)[0])
    socket.create_connection(("127.0.0.1", sim_port), timeout=5).close()  # the one it serves
    serving.wait_for_line("(removed on exit)", 5)
    serving_below = serving.descendants()
    assert len(serving_below) >= 2, "crane-sim and the cycle process"
    serving.process.send_signal(signal.SIGTERM)
    code, output = serving.finish()
    assert code == 143 and "crane-demo: stopped" in output, output

    for demo, pids in ((starting, below), (serving, serving_below)):
        wait_until(lambda pids=pids: not any(alive(p) for p in pids), 30, "children gone")
        assert list(demo.tmp.iterdir()) == [], "the demo's temporary folder is left behind"


def test_a_taken_sim_port_is_refused_before_anything_starts(demo_factory) -> None:
    with socket.create_server(("127.0.0.1", 0)) as taken:
        port = taken.getsockname()[1]
        demo = demo_factory("taken", "--sim-port", str(port), "--once")
        code, output = demo.finish()
    assert code != 0 and f"--sim-port {port}: cannot listen" in output, output
    assert list(demo.tmp.iterdir()) == []
    # A free one is what crane-sim is told to bind (nothing is started to show it).
    argv = DemoRig("modbus", demo.tmp, port=port).sim.command_line()
    assert argv[argv.index("--modbus") + 1] == f"127.0.0.1:{port}"
