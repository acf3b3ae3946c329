"""The site's shared transition planner: one worker process, many cycles' connections.

The service is the real one a site of several cranes runs (``PlannerService``: the worker
process, its AF_UNIX socket and key, its supervisor thread), the clients the real one each
cycle process uses (``SharedPlanner``), on this host's sockets. Answers are checked against
the linear modes (``leftover_deg``), not only by their ids.
"""

from __future__ import annotations

import os
import pickle
import signal
import stat
import subprocess
import sys
import time
from collections.abc import Iterator
from dataclasses import replace
from multiprocessing import AuthenticationError
from multiprocessing.connection import Client
from pathlib import Path

import pytest

from gateway.control.planner_service import PlannerService
from gateway.control.shared_planner import MAX_OUTSTANDING, PlannerAddress, SharedPlanner
from gateway.control.transition_planner import PlanAnswer
from tests.sim_support import wait_until
from tests.test_transition_planner import leftover_deg, request

pytestmark = [pytest.mark.slow]

WARM_UP_S = 60.0  # scipy's import in a niced process on a loaded 2-core host


@pytest.fixture
def service() -> Iterator[PlannerService]:
    planner = PlannerService()
    planner.start()
    try:
        wait_until(lambda: planner.ready, WARM_UP_S, "the planner service warmed up")
        yield planner
    finally:
        planner.stop()


def answers_to(planner: SharedPlanner, count: int, timeout_s: float = 30.0) -> list[PlanAnswer]:
    """The first ``count`` answers ``planner`` polls (AssertionError if they do not come)."""
    got: list[PlanAnswer] = []
    deadline = time.monotonic() + timeout_s
    while len(got) < count:
        assert time.monotonic() < deadline, f"{len(got)} of {count} answers"
        got += planner.poll()
        time.sleep(0.005)
    return got


def test_an_address_without_a_path_or_a_real_key_is_refused() -> None:
    with pytest.raises(ValueError, match="path is empty"):
        PlannerAddress("", b"k" * 32)
    with pytest.raises(ValueError, match="at least 16 bytes"):
        PlannerAddress("/tmp/x.sock", b"short")
    assert "k" * 32 not in repr(PlannerAddress("/tmp/x.sock", b"k" * 32))


def test_the_worker_is_private_niced_and_ends_with_the_service() -> None:
    """Its socket in a directory of mode 0700, the worker at normal scheduling and niced
    (``step_aside``); stopped, the worker has ended and the directory is gone."""
    planner = PlannerService()
    planner.start()
    try:
        wait_until(lambda: planner.ready, WARM_UP_S, "the planner service warmed up")
        folder = Path(planner.address.path).parent
        assert stat.S_IMODE(folder.stat().st_mode) == 0o700
        assert stat.S_ISSOCK(Path(planner.address.path).stat().st_mode)
        pid = planner.pid
        assert pid is not None
        assert os.sched_getscheduler(pid) == os.SCHED_OTHER
        assert os.getpriority(os.PRIO_PROCESS, pid) >= os.getpriority(os.PRIO_PROCESS, 0) + 10
    finally:
        planner.stop()
    assert not folder.exists()
    with pytest.raises(ProcessLookupError):  # ended and reaped
        os.kill(pid, 0)


def test_two_clients_each_get_their_own_answers(service: PlannerService) -> None:
    a, b = SharedPlanner(service.address), SharedPlanner(service.address)
    try:
        assert a.connected and b.connected  # connected before a cycle would run
        asked = {
            f"{who}:{n}": request(f"{who}:{n}", l1=0.8 + 0.1 * n) for n in range(3) for who in "ab"
        }
        for request_id, one in asked.items():
            (a if request_id.startswith("a") else b).submit(one)
        for planner, who in ((a, "a"), (b, "b")):
            got = answers_to(planner, 3)
            assert sorted(answer.request_id for answer in got) == [f"{who}:{n}" for n in range(3)]
            for answer in got:
                assert leftover_deg(asked[answer.request_id], answer) < 1e-4
        time.sleep(0.2)
        assert a.poll() == [] and b.poll() == []  # nothing more, nobody else's
    finally:
        a.close()
        b.close()


CLIENT = """
import pickle, sys, time
from gateway.control.shared_planner import SharedPlanner
from tests.test_transition_planner import request
planner = SharedPlanner(pickle.load(sys.stdin.buffer))
assert planner.connected
for n in range(4):
    planner.submit(request(f"gone:{n}", l1=0.5 + 0.1 * n))
print("sent", flush=True)
time.sleep(60)
"""


def test_a_client_closed_or_killed_mid_request_leaves_the_others_served(
    service: PlannerService,
) -> None:
    """A cycle process killed with requests in flight, another's planner closed with one:
    the worker goes on (same process, not restarted) and answers the one left."""
    repo = Path(__file__).resolve().parents[1]
    killed = subprocess.Popen(
        [sys.executable, "-c", CLIENT], stdin=subprocess.PIPE, stdout=subprocess.PIPE, cwd=repo
    )
    assert killed.stdin is not None and killed.stdout is not None
    killed.stdin.write(pickle.dumps(service.address))
    killed.stdin.close()
    assert killed.stdout.readline() == b"sent\n"
    killed.kill()
    killed.wait()
    closed, left = SharedPlanner(service.address), SharedPlanner(service.address)
    try:
        closed.submit(request("closed:1"))
        closed.close()
        asked = request("left:1")
        left.submit(asked)
        (answer,) = answers_to(left, 1)
        assert answer.request_id == "left:1" and leftover_deg(asked, answer) < 1e-4
        assert service.restarts == 0
    finally:
        left.close()


def test_a_killed_worker_is_restarted_and_its_clients_reconnect(
    service: PlannerService, caplog: pytest.LogCaptureFixture
) -> None:
    planner = SharedPlanner(service.address)
    try:
        first = service.pid
        assert first is not None
        os.kill(first, signal.SIGKILL)
        # the client learns of it where a cycle would: polling (end of file)
        wait_until(lambda: not (planner.poll() or planner.connected), 5.0, "the death seen")
        began = time.perf_counter()
        planner.submit(request("trolley:1"))  # dropped, not waited for
        assert time.perf_counter() - began < 0.01
        wait_until(lambda: service.ready and service.pid != first, WARM_UP_S, "a new worker")
        assert service.restarts == 1
        assert f"worker {first} died (killed by SIGKILL): restarting" in caplog.text
        wait_until(lambda: planner.connected, 5.0, "the client reconnected")
        asked = request("trolley:2")
        planner.submit(asked)
        (answer,) = answers_to(planner, 1)
        assert answer.request_id == "trolley:2" and leftover_deg(asked, answer) < 1e-4
    finally:
        planner.close()


def test_a_client_without_the_key_is_refused(service: PlannerService) -> None:
    wrong = PlannerAddress(service.address.path, bytes(32))
    with pytest.raises(AuthenticationError):
        Client(wrong.path, "AF_UNIX", authkey=wrong.authkey)
    stranger, planner = SharedPlanner(wrong), SharedPlanner(service.address)
    try:
        assert not stranger.connected
        stranger.submit(request("stranger:1"))
        asked = request("trolley:1")
        planner.submit(asked)
        (answer,) = answers_to(planner, 1)
        assert answer.request_id == "trolley:1"
        assert stranger.poll() == [] and not stranger.connected
    finally:
        stranger.close()
        planner.close()


def test_a_stopped_worker_never_holds_submit_and_a_burst_is_capped(
    service: PlannerService,
) -> None:
    """The worker stopped (SIGSTOP): every submit returns at once; past MAX_OUTSTANDING
    unanswered the client sends no more, so once the worker runs again exactly those come."""
    planner = SharedPlanner(service.address)
    pid = service.pid
    assert pid is not None
    os.kill(pid, signal.SIGSTOP)
    try:
        for n in range(3 * MAX_OUTSTANDING):
            began = time.perf_counter()
            planner.submit(request(f"trolley:{n}"))
            assert time.perf_counter() - began < 0.01
    finally:
        os.kill(pid, signal.SIGCONT)
    try:
        got = answers_to(planner, MAX_OUTSTANDING)
        time.sleep(0.5)
        got += planner.poll()
        assert [answer.request_id for answer in got] == [
            f"trolley:{n}" for n in range(MAX_OUTSTANDING)
        ]
        planner.submit(request("trolley:next"))  # answered again: room once they came
        assert [answer.request_id for answer in answers_to(planner, 1)] == ["trolley:next"]
    finally:
        planner.close()


def test_what_no_cycle_sends_drops_that_client_alone(service: PlannerService) -> None:
    """A client that sends no request is dropped (its connection closed); a request the
    solver breaks on is answered with the error; the other client is served all along."""
    rogue = Client(service.address.path, "AF_UNIX", authkey=service.address.authkey)
    planner = SharedPlanner(service.address)
    try:
        rogue.send("hello")
        with pytest.raises(EOFError):
            rogue.recv()
        planner.submit(replace(request("trolley:1"), crane=None))  # type: ignore[arg-type]
        asked = request("trolley:2")
        planner.submit(asked)
        broken, good = answers_to(planner, 2)
        assert broken.request_id == "trolley:1" and broken.accel is None
        assert broken.error.startswith("AttributeError")
        assert good.request_id == "trolley:2" and leftover_deg(asked, good) < 1e-4
        assert service.restarts == 0
    finally:
        rogue.close()
        planner.close()


SITE = """
import pickle, sys, time
from gateway.control.planner_service import PlannerService
service = PlannerService()
service.start()
while not service.ready:
    time.sleep(0.01)
sys.stdout.buffer.write(pickle.dumps((service.address, service.pid)))
sys.stdout.flush()
time.sleep(60)
"""


def ended(pid: int) -> bool:
    """Gone, or a zombie its new parent has yet to reap."""
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] == "Z"
    except FileNotFoundError:
        return True


def test_a_killed_site_leaves_its_cycles_served_until_they_end() -> None:
    """The site process killed (SIGKILL): its cycles run on to stop their cranes, and the
    worker answers them until the last has closed; then it ends, and leaves no directory."""
    repo = Path(__file__).resolve().parents[1]
    site = subprocess.Popen([sys.executable, "-c", SITE], stdout=subprocess.PIPE, cwd=repo)
    assert site.stdout is not None
    try:
        address, worker = pickle.load(site.stdout)
        planner = SharedPlanner(address)
        assert planner.connected
        # One answer first: a cycle the site leaves behind has been served already. The
        # client's handshake can end before the worker has taken the connection into the
        # set it serves, and a site killed in that instant leaves it no cycle to wait for.
        warm = request("trolley:0")
        planner.submit(warm)
        (first,) = answers_to(planner, 1)
        assert first.request_id == "trolley:0"
    finally:
        site.kill()
        site.wait()
    try:
        time.sleep(0.2)
        assert not ended(worker)
        asked = request("trolley:1")
        planner.submit(asked)
        (answer,) = answers_to(planner, 1)
        assert leftover_deg(asked, answer) < 1e-4
    finally:
        planner.close()
    wait_until(lambda: ended(worker), 10.0, "the worker ended with its last cycle")
    assert not Path(address.path).parent.exists()


def test_a_cycle_started_before_the_worker_listens_starts_at_once_and_connects_later() -> None:
    """The site's cranes start while its worker warms up: a client finds no socket yet, is
    built without waiting for one, drops what it is asked meanwhile, and connects (from its
    own thread, about once a second) once the worker listens."""
    service = PlannerService()
    service.start()
    try:
        began = time.perf_counter()
        planner = SharedPlanner(service.address)
        assert time.perf_counter() - began < 0.5
        try:
            assert not planner.connected and not service.ready
            planner.submit(request("trolley:early"))
            wait_until(lambda: service.ready, WARM_UP_S, "the planner service warmed up")
            wait_until(lambda: planner.connected, 3.0, "the client connected by itself")
            asked = request("trolley:1")
            planner.submit(asked)
            (answer,) = answers_to(planner, 1)
            assert answer.request_id == "trolley:1" and leftover_deg(asked, answer) < 1e-4
        finally:
            planner.close()
    finally:
        service.stop()
