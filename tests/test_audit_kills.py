"""The audit log under kill -9: a real `crane-gateway run` killed during saves, again and again.

Each round starts the gateway (its PLC link points at a loopback port nobody serves: the
cycle runs with its link down, enough to take a change at rest), sends it one profile
change after another, each with a value of its own (``control.hoist_speed_max_mps``, first
in the body, so the intent's clipped prefix holds it), refused ones among them (422 in the
body, 401 at the door), and kills the API process with SIGKILL at a random moment among
them. Three gateways, each with its own folder, go through their rounds side by side:
a start mostly waits (for the cycle process), and 30 in a row took 7 minutes here. Then it
counts, from the files alone and the answers that arrived:

- a *landed change* is a value the profile file held: each answered 200, and the one the
  file holds after the kill (the request in flight may have been saved unanswered);
- an *audited change* is one whose intent line, with that value, is in the audit file;
- every answer that did arrive (200 or a refusal such as 503 while the cycle starts) has
  its outcome line under the id it was answered with (``X-Request-Id``).

The suite kills 12 times (``CRANE_AUDIT_KILLS``, a multiple of the lanes, sets it: 30 is
the acceptance run, about 90 s on an idle 2-core host): each start costs a cycle process,
and the suite's wall-clock tests share the host with this one.

0 unaudited of each is what the audit promises (``gateway/audit.py``): the intent is
written before the change can land, so a kill between them leaves an intent without an
outcome, never a change without an intent.
"""

from __future__ import annotations

import asyncio
import contextlib
import itertools
import os
import random
import signal
import sys
import time
from collections.abc import AsyncIterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import httpx
import pytest
import tomlkit

from gateway.api.audit_door import REQUEST_ID_HEADER
from gateway.audit import AuditRecord, read_audit
from gateway.cli_commands.run_command import TOKEN_ENV, TOKEN_FILE_ENV
from gateway.service import GatewayService
from tests.api_support import AUTH, TOKEN, profile_copy, running_app
from tests.call_counting import FileWrites, writes_of
from tests.fault_matrix_table import ROWS_KEY, Row
from tests.sim_support import port_nobody_serves

# KILLS starts of a real gateway and its cycle process; the whole test is bounded by its
# timeout, each round by ROUND_LIMIT_S.
pytestmark = [pytest.mark.slow, pytest.mark.timeout(900)]

KILLS = int(os.environ.get("CRANE_AUDIT_KILLS", "12"))
LANES = 3  # gateways started and killed side by side (a start mostly waits)
KILL_WITHIN_S = 0.4  # the kill comes this long at most after the first saved change
ROUND_LIMIT_S = 60.0  # one start, its saves and its kill (a start took 7-14 s here)
FIELD = "hoist_speed_max_mps"
ID_HEADER = REQUEST_ID_HEADER.decode()


@dataclass
class Tally:
    landed: set[float] = field(default_factory=set)
    answered: list[tuple[str, int]] = field(default_factory=list)  # (request id, status)
    value: float = 0.30

    def next_value(self) -> float:
        self.value = round(self.value + 0.001, 3)
        return self.value


def saved_value(profile: Path) -> float:
    document = tomlkit.parse(profile.read_text(encoding="utf-8"))
    control: Any = document["control"]
    return float(control[FIELD])


@contextlib.asynccontextmanager
async def gateway(profile: Path, token_file: Path, audit: Path) -> AsyncIterator[tuple[int, str]]:
    """A `crane-gateway run` in a session of its own: its pid and its API's URL. Whatever
    of its process group outlives it is killed after the block."""
    env = {k: v for k, v in os.environ.items() if k != TOKEN_ENV}
    process = await asyncio.create_subprocess_exec(
        *(sys.executable, "-m", "gateway.cli", "run", "--profile", str(profile)),
        *("--api", "127.0.0.1:0", "--audit-log", str(audit)),
        env={**env, TOKEN_FILE_ENV: str(token_file)},
        stdout=asyncio.subprocess.PIPE,
        stderr=asyncio.subprocess.DEVNULL,
        start_new_session=True,
    )
    assert process.stdout is not None
    try:
        banner = (await asyncio.wait_for(process.stdout.readline(), 30)).decode()
        assert "API on " in banner, banner
        yield process.pid, banner.split("API on ")[1].split("/api/v1")[0]
    finally:
        if process.returncode is None:
            process.kill()
        await process.wait()
        await _reap_group(process.pid)


async def _reap_group(pgid: int) -> None:
    """The gateway's cycle process notices its parent gone and stops; what is left after
    a few seconds (of this test's own process group) is killed."""
    deadline = time.monotonic() + 5
    while time.monotonic() < deadline:
        try:
            os.killpg(pgid, 0)
        except ProcessLookupError:
            return
        await asyncio.sleep(0.05)
    with contextlib.suppress(ProcessLookupError):
        os.killpg(pgid, signal.SIGKILL)


async def save_until_killed(url: str, pid: int, tally: Tally, rng: random.Random) -> None:
    """Profile changes back to back, every third one refused in the body (a value out of
    bounds: 422) and every third at the door (a wrong token: 401); SIGKILL to the API
    process at a random moment after the first change is saved. Returns once the
    connection is gone."""
    killed = False
    wrong = {"Authorization": "Bearer " + "w" * 40}
    async with httpx.AsyncClient(base_url=url, timeout=10) as client:
        control = (await client.get("/api/v1/config")).json()["control"]
        for attempt in itertools.count():
            kind = ("save", "invalid", "door")[attempt % 3] if killed else "save"
            value = tally.next_value() + (100.0 if kind == "invalid" else 0.0)
            body = {FIELD: value, **{k: v for k, v in control.items() if k != FIELD}}
            headers = wrong if kind == "door" else AUTH
            try:
                answer = await client.put("/api/v1/config/control", json=body, headers=headers)
            except httpx.TransportError:
                assert killed, "the gateway went away before it was killed"
                return
            tally.answered.append((answer.headers[ID_HEADER], answer.status_code))
            expected = {"save": (200, 503), "invalid": (422,), "door": (401,)}[kind]
            assert answer.status_code in expected, answer.text
            if answer.status_code == 200:
                tally.landed.add(value)
                if not killed:
                    killed = True
                    delay = rng.uniform(0, KILL_WITHIN_S)
                    asyncio.get_running_loop().call_later(delay, os.kill, pid, signal.SIGKILL)
            elif answer.status_code == 503:  # the cycle process is still starting
                await asyncio.sleep(0.05)


def intents_by_value(records: list[AuditRecord]) -> set[float]:
    """The values whose change an intent line announces (the body's first field)."""
    prefix = f'{{"{FIELD}":'
    values = set()
    for record in records:
        if record.outcome == "intent" and isinstance(record.new, str):
            text = record.new
            if text.startswith(prefix):
                values.add(float(text[len(prefix) :].split(",")[0]))
    return values


@dataclass
class Lane:
    """One gateway's folder (profile, token, audit file), started and killed in turn."""

    folder: Path
    port: int
    tally: Tally = field(default_factory=Tally)
    unanswered_saved: int = 0

    @property
    def audit(self) -> Path:
        return self.folder / "audit.jsonl"

    async def run(self, rounds: int, rng: random.Random) -> None:
        self.folder.mkdir()
        token_file = self.folder / "token"
        token_file.write_text(TOKEN, encoding="utf-8")
        profile = profile_copy(self.folder, self.port)
        for _ in range(rounds):
            async with (
                asyncio.timeout(ROUND_LIMIT_S),
                gateway(profile, token_file, self.audit) as (pid, url),
            ):
                await save_until_killed(url, pid, self.tally, rng)
            on_file = saved_value(profile)
            if on_file not in self.tally.landed:
                self.unanswered_saved += 1  # the request in flight was saved, unanswered
                self.tally.landed.add(on_file)


async def test_kills_during_saves_leave_no_change_and_no_refusal_unaudited(
    tmp_path: Path, pytestconfig: pytest.Config
) -> None:
    started = time.monotonic()
    with port_nobody_serves() as port:
        lanes = [Lane(tmp_path / f"lane{n}", port) for n in range(LANES)]
        for n, lane in enumerate(lanes):
            lane.tally.value = 0.3 + n  # each lane's values its own
        await asyncio.gather(
            *(lane.run(KILLS // LANES, random.Random(17 + n)) for n, lane in enumerate(lanes))
        )
    took = time.monotonic() - started
    landed = unaudited_changes = answered = unaudited_answers = refusals = open_intents = 0
    unanswered_saved = 0
    for lane in lanes:
        records = read_audit(lane.audit)
        missing = lane.tally.landed - intents_by_value(records)
        outcomes = {(r.request, r.status) for r in records if r.outcome != "intent"}
        lost = [a for a in lane.tally.answered if a not in outcomes]
        intents = {r.request for r in records if r.outcome == "intent"}
        concluded = {r.request for r in records if r.outcome == "done"}
        assert concluded <= intents, "a change's outcome always follows its intent"
        assert all(value < 100 for value in lane.tally.landed), "a refused change never lands"
        landed += len(lane.tally.landed)
        unaudited_changes += len(missing)
        answered += len(lane.tally.answered)
        unaudited_answers += len(lost)
        refusals += sum(1 for _, status in lane.tally.answered if status != 200)
        open_intents += len(intents - {r.request for r in records if r.outcome != "intent"})
        unanswered_saved += lane.unanswered_saved
    print(
        f"\n{KILLS} kills ({LANES} gateways at a time) in {took:.0f} s: {landed} changes "
        f"landed ({unanswered_saved} saved but unanswered), {unaudited_changes} unaudited; "
        f"{refusals} refusals answered, {unaudited_answers} of {answered} answers unaudited; "
        f"{open_intents} intents without an outcome"
    )
    assert unaudited_changes == 0 and unaudited_answers == 0
    assert open_intents <= KILLS, "only a request in flight at a kill is left open"
    assert landed >= KILLS and refusals >= KILLS, "each round saved and refused"
    pytestconfig.stash.setdefault(ROWS_KEY, []).append(
        Row(
            case=f"6: kill -9 of the API during saves x{KILLS}",
            transport="http",
            expected="0 changes, 0 refusals unaudited",
            observed=(
                f"{landed} landed, {unaudited_changes} unaudited; "
                f"{refusals} refused, {unaudited_answers} unaudited"
            ),
            time_to_fault_ms=None,
            bound_ms=None,
            safe_outputs=None,
            recovered=True,
        )
    )


class AuditAtRename(FileWrites):
    """The audit file as it was at each rename onto the profile (its commit point)."""

    def __init__(self, profile: Path, audit: Path) -> None:
        super().__init__(profile)
        self.audit = audit
        self.at_rename: list[str] = []

    def seen(self, event: str, args: tuple[Any, ...]) -> None:
        super().seen(event, args)
        if event == "os.rename" and str(args[1]) == self.path:
            exists = self.audit.exists()
            self.at_rename.append(self.audit.read_text(encoding="utf-8") if exists else "")


async def test_the_intent_is_in_the_audit_file_when_the_profile_is_renamed(
    tmp_path: Path,
) -> None:
    """The order the kills rely on, seen at the one instant it matters: the kills land in
    the window between the rename and the answer rarely (1 in 30 here)."""
    audit = tmp_path / "audit.jsonl"
    with port_nobody_serves() as port:
        service = GatewayService(profile_copy(tmp_path, port))
        await asyncio.to_thread(service.start)
        try:
            async with running_app(service, TOKEN, tmp_path, audit_file=audit) as (_, client):
                watched = AuditAtRename(service.profile_path, audit)
                with writes_of(service.profile_path, watched):
                    answer = await client.put(
                        "/api/v1/config/shaping", json={"method": "zv-zv"}, headers=AUTH
                    )
        finally:
            await asyncio.to_thread(service.stop)
    assert answer.status_code == 200, answer.text
    [at_rename] = watched.at_rename
    request = answer.headers[ID_HEADER]
    lines = [AuditRecord.model_validate_json(line) for line in at_rename.splitlines()]
    assert [(r.request, r.outcome) for r in lines] == [(request, "intent")]
    assert [r.outcome for r in read_audit(audit)] == ["intent", "done"]
