"""GET /api/v1/io against a running gateway and the soft-PLC: every mapped input and
output, raw and scaled, its quality and last change, from what the cycle reads and writes.

The soft-PLC is crane-sim in its own process on a loopback port it binds (api_support);
an operator's press on its pendant must show in the gateway's view of the inputs, the
gateway's answer (run) in its outputs, and a PLC gone must turn every row stale.
"""

from __future__ import annotations

import asyncio
import time
from collections.abc import AsyncIterator, Awaitable, Callable
from pathlib import Path
from typing import Any

import pytest

from gateway.control.io_image import io_tags
from tests.api_support import Rig, rig

pytestmark = [pytest.mark.hil]


@pytest.fixture
async def gw(tmp_path: Path) -> AsyncIterator[Rig]:
    async with rig(tmp_path) as running:
        print(f"soft-PLC on 127.0.0.1:{running.plc.port}")
        yield running


async def poll(check: Callable[[], Awaitable[bool]], within: float, what: str) -> None:
    """Until ``check`` holds (each try a GET of its own), at most ``within`` seconds."""
    deadline = time.monotonic() + within
    while not await check():
        assert time.monotonic() < deadline, f"no {what} within {within} s"
        await asyncio.sleep(0.05)


async def io_rows(gw: Rig) -> dict[tuple[str, str], dict[str, Any]]:
    answer = await gw.client.get("/api/v1/io")
    assert answer.status_code == 200, answer.text
    return {(row["direction"], row["signal"]): row for row in answer.json()["tags"]}


async def test_every_tag_is_listed_live_with_raw_value_and_quality(gw: Rig) -> None:
    rows = await io_rows(gw)
    tags = io_tags(gw.service.profile)
    assert len(rows) == len(tags) and len(tags) > 20
    assert {row["quality"] for row in rows.values()} == {"good"}, rows
    rope = rows["input", "rope_length_m"]
    tag = next(t for t in tags if t.signal == "rope_length_m")
    # The wire value is the register's integer, the value that integer scaled.
    assert isinstance(rope["raw"], int)
    assert rope["value"] == pytest.approx(rope["raw"] * tag.scale + tag.offset)
    assert rope["value"] == pytest.approx(gw.plc.state()["inputs"]["rope_length_m"], abs=0.01)
    assert rows["input", "forward"]["value"] is False
    # The gateway's heartbeat changes every cycle: its last change is within a few cycles.
    beat = rows["output", "heartbeat"]
    assert beat["last_change_s"] is not None and beat["last_change_s"] < 0.2, beat


async def test_a_press_shows_in_the_inputs_and_the_answer_in_the_outputs(gw: Rig) -> None:
    before = await io_rows(gw)
    assert before["output", "run"]["value"] is False
    await asyncio.to_thread(gw.plc.operate, "press_forward")
    seen: dict[tuple[str, str], dict[str, Any]] = {}

    async def pressed_and_running() -> bool:
        seen.update(await io_rows(gw))
        return seen["input", "forward"]["value"] is True and seen["output", "run"]["value"] is True

    await poll(pressed_and_running, 5, "forward read and run written")
    forward = seen["input", "forward"]
    assert forward["raw"] == 1 and forward["last_change_s"] < 5
    await asyncio.to_thread(gw.plc.operate, "release_forward")


async def test_a_plc_gone_turns_every_row_stale_keeping_the_last_values(gw: Rig) -> None:
    last = await io_rows(gw)
    await asyncio.to_thread(gw.plc.halt)

    async def stale() -> bool:
        rows = await io_rows(gw)
        return all(row["quality"] == "stale" for row in rows.values())

    await poll(stale, 5, "every row stale")
    rows = await io_rows(gw)
    assert rows["input", "estop_ok"]["value"] == last["input", "estop_ok"]["value"]
    assert all(row["why"].startswith("PLC link ") for row in rows.values()), rows
