"""The audit log under kill -9: a real `crane-gateway run` killed during saves, 30 times.

Each round starts the gateway (its PLC link points at a loopback port nobody serves: the
cycle runs with its link down, enough to take a change at rest), sends it one profile
change after another, each with a value of its own (``control.hoist_speed_max_mps``, first
in the body, so the intent's clipped prefix holds it), and kills the API process with
SIGKILL at a random moment among them. Then it counts, from the files alone and the answers
that arrived:

- a *landed change* is a value the profile file held: each answered 200, and the one the
  file holds after the kill (the request in flight may have been saved unanswered);
- an *audited change* is one whose intent line, with that value, is in the audit file;
- every answer that did arrive (200 or a refusal such as 503 while the cycle starts) has
  its outcome line under the id it was answered with (``X-Request-Id``).

0 unaudited of each is what the audit promises (``gateway/audit.py``): the intent is
written before the change can land, so a kill between them leaves an intent without an
outcome, never a change without an intent.
"""

from __future__ import annotations

import asyncio
import contextlib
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
from tests.api_support import AUTH, TOKEN, profile_copy
from tests.fault_matrix_table import ROWS_KEY, Row
from tests.sim_support import port_nobody_serves

# 30 starts of a real gateway and its cycle process: 3.5 min on a quiet 2-core host, 6 under
# a load of 7; the whole test is bounded by its timeout, each round by ROUND_LIMIT_S.
pytestmark = [pytest.mark.slow, pytest.mark.timeout(900)]

KILLS = 30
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
    """Profile changes back to back; SIGKILL to the API process at a random moment after
    the first one is saved. Returns once the connection is gone."""
    killed = False
    async with httpx.AsyncClient(base_url=url, timeout=10) as client:
        control = (await client.get("/api/v1/config")).json()["control"]
        while True:
            value = tally.next_value()
            body = {FIELD: value, **{k: v for k, v in control.items() if k != FIELD}}
            try:
                answer = await client.put("/api/v1/config/control", json=body, headers=AUTH)
            except httpx.TransportError:
                assert killed, "the gateway went away before it was killed"
                return
            tally.answered.append((answer.headers[ID_HEADER], answer.status_code))
            if answer.status_code == 200:
                tally.landed.add(value)
                if not killed:
                    killed = True
                    delay = rng.uniform(0, KILL_WITHIN_S)
                    asyncio.get_running_loop().call_later(delay, os.kill, pid, signal.SIGKILL)
            elif answer.status_code == 503:  # the cycle process is still starting
                await asyncio.sleep(0.05)
            else:
                raise AssertionError(f"{answer.status_code}: {answer.text}")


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


async def test_30_kills_during_saves_leave_no_change_and_no_refusal_unaudited(
    tmp_path: Path, pytestconfig: pytest.Config
) -> None:
    token_file = tmp_path / "token"
    token_file.write_text(TOKEN, encoding="utf-8")
    audit = tmp_path / "audit.jsonl"
    rng = random.Random(17)
    tally = Tally()
    unanswered_saved = 0
    started = time.monotonic()
    with port_nobody_serves() as port:
        profile = profile_copy(tmp_path, port)
        for _ in range(KILLS):
            async with (
                asyncio.timeout(ROUND_LIMIT_S),
                gateway(profile, token_file, audit) as (
                    pid,
                    url,
                ),
            ):
                await save_until_killed(url, pid, tally, rng)
            on_file = saved_value(profile)
            if on_file not in tally.landed:
                unanswered_saved += 1  # the request in flight was saved, its answer lost
                tally.landed.add(on_file)
    took = time.monotonic() - started
    records = read_audit(audit)
    unaudited_changes = tally.landed - intents_by_value(records)
    outcomes = {(r.request, r.status) for r in records if r.outcome != "intent"}
    unaudited_answers = [a for a in tally.answered if a not in outcomes]
    refusals = [a for a in tally.answered if a[1] != 200]
    intents = {r.request for r in records if r.outcome == "intent"}
    concluded = {r.request for r in records if r.outcome != "intent"}
    print(
        f"\n{KILLS} kills in {took:.0f} s: {len(tally.landed)} changes landed "
        f"({unanswered_saved} saved but unanswered), {len(unaudited_changes)} unaudited; "
        f"{len(refusals)} refusals answered, {len(unaudited_answers)} unaudited; "
        f"{len(intents - concluded)} intents without an outcome"
    )
    assert not unaudited_changes, sorted(unaudited_changes)
    assert not unaudited_answers, unaudited_answers
    assert concluded <= intents, "an outcome of a change always follows its intent"
    assert len(intents - concluded) <= KILLS, "only a request in flight at a kill is open"
    assert len(tally.landed) > KILLS, "at least one saved change per round"
    pytestconfig.stash.setdefault(ROWS_KEY, []).append(
        Row(
            case=f"6: kill -9 of the API during saves x{KILLS}",
            transport="http",
            expected="0 changes, 0 refusals unaudited",
            observed=(
                f"{len(tally.landed)} landed, {len(unaudited_changes)} unaudited; "
                f"{len(refusals)} refused, {len(unaudited_answers)} unaudited"
            ),
            time_to_fault_ms=None,
            bound_ms=None,
            safe_outputs=None,
            recovered=True,
        )
    )
