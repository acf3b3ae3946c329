"""`crane-gateway io jog` against crane-sim over loopback, the user's answers scripted on stdin.

crane-sim serves the lab rig (its own process, the plant's physics behind the soft-PLC,
port 0, printed). The jog, confirmed for each direction, must move the trolley both ways
and pass every check; with a profile whose `hz_per_mps` is not the drive's, the same jog
must fail the Hz per m/s check and name the figures.
"""

from __future__ import annotations

import io
import re
from collections.abc import Iterator
from pathlib import Path

import pytest

from gateway import cli
from gateway.demo.runner import demo_profile, point_at
from gateway.demo.simulator import SimulatorProcess

pytestmark = [pytest.mark.hil]


@pytest.fixture
def sim(tmp_path: Path) -> Iterator[tuple[SimulatorProcess, Path]]:
    profile = demo_profile("modbus", tmp_path, 0)
    process = SimulatorProcess(profile, tmp_path / "recording.csv", modbus_port=0)
    process.start()
    try:
        assert process.modbus_port
        print(f"crane-sim on 127.0.0.1:{process.modbus_port}")
        point_at(profile, "modbus", process.modbus_port)
        yield process, profile
    finally:
        process.close()


def _jog(
    profile: Path, answers: str, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> tuple[int, str]:
    monkeypatch.setattr("sys.stdin", io.StringIO(answers))
    capsys.readouterr()  # what was printed before is not this jog's
    status = cli.main(["io", "jog", "--profile", str(profile), "--seconds", "1.5"])
    out = capsys.readouterr().out
    print(out)  # shown with a failure
    return status, out


def test_a_confirmed_jog_each_way_passes_and_a_wrong_scaling_is_named(
    sim: tuple[SimulatorProcess, Path],
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> None:
    process, profile = sim
    start = float(process.state()["inputs"]["trolley_position_m"])
    status, out = _jog(profile, "y\ny\n", monkeypatch, capsys)
    assert status == 0, out
    for direction in ("forward", "reverse"):
        for check in ("direction", "speed feedback sign", "position feedback", "Hz per m/s"):
            assert f"{direction}: {check}: ok" in out
    assert "io jog: every check passed" in out
    assert abs(float(process.state()["inputs"]["trolley_position_m"]) - start) < 0.02

    # The gateway believes 100 Hz per m/s; the drive runs 166.7 (50 Hz = 0.30 m/s).
    wrong = tmp_path / "wrong.toml"
    text = profile.read_text(encoding="utf-8")
    wrong.write_text(
        re.sub(r"(?m)^hz_per_mps = .*$", "hz_per_mps = 100.0", text, count=1), encoding="utf-8"
    )
    status, out = _jog(wrong, "y\nn\n", monkeypatch, capsys)
    assert status == 2, out
    line = next(line for line in out.splitlines() if line.startswith("forward: Hz per m/s"))
    assert "FAILED" in line and "the profile's hz_per_mps 100.00" in line, line
    per = float(re.search(r": ([\d.]+) Hz per m/s,", line)[1])  # type: ignore[index]
    assert per == pytest.approx(50 / 0.3, rel=0.1)
    assert "forward: direction: ok" in out and "reverse: skipped" in out
