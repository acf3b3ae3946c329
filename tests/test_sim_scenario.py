"""Scenario files: valid ones load, invalid ones are refused with the file and line named."""

from __future__ import annotations

from pathlib import Path

import pytest

from sim_plant.commands import TimedHoistCommand
from sim_plant.scenario import ScenarioError, load_scenario, parse_scenario
from sim_plant.softplc import SoftPlc
from tests.sim_support import REPO, lab_rig

GOOD = """\
name = "demo"
[[action]]
t = 0.5
do = "press_forward"
[[action]]
t = 2
do = "hoist"
length_m = 0.6
"""


def test_a_valid_scenario_loads_in_order() -> None:
    scenario = parse_scenario(GOOD, "demo.toml", lab_rig())
    assert [a.do for a in scenario.action] == ["press_forward", "hoist"]
    assert isinstance(scenario.action[1], TimedHoistCommand)
    assert scenario.action[1].length_m == 0.6


@pytest.mark.parametrize("path", sorted((REPO / "scenarios").glob("*.toml")), ids=lambda p: p.name)
def test_shipped_scenarios_are_valid(path: Path) -> None:
    scenario = load_scenario(path, lab_rig())
    assert scenario.action[-1].do == "end"


def test_scenario_actions_run_at_their_time_and_end_stops() -> None:
    text = '[[action]]\nt = 0.25\ndo = "press_forward"\n[[action]]\nt = 0.5\ndo = "end"\n'
    sim = SoftPlc(lab_rig(), scenario=parse_scenario(text, "s.toml"))
    sim.step(0.249)
    assert not sim.image.inputs.axes["trolley"].forward
    sim.step(0.002)
    assert sim.image.inputs.axes["trolley"].forward
    sim.step(5.0)
    assert sim.finished and sim.time_s == pytest.approx(0.5)


BAD = [
    (
        "unknown action",
        '[[action]]\nt = 1\ndo = "press_forward"\n\n[[action]]\nt = 2\ndo = "jump"\n',
        7,
        "'jump'",
    ),
    ("missing time", '[[action]]\ndo = "estop"\n', 1, "'t' is missing"),
    ("missing do", "name = 'x'\n[[action]]\nt = 3\n", 2, "'do' is missing"),
    (
        "negative time",
        '[[action]]\nt = 1\ndo = "estop"\n[[action]]\nt = -2\ndo = "reset"\n',
        5,
        "t",
    ),
    ("not a number", '[[action]]\nt = "soon"\ndo = "estop"\n', 2, "valid number"),
    (
        "time goes back",
        '[[action]]\nt = 5\ndo = "estop"\n[[action]]\n# later\nt = 2\ndo = "reset"\n',
        6,
        "before the previous",
    ),
    (
        "hoist out of range",
        '[[action]]\nt = 5\ndo = "hoist"\n  length_m = 3.0\n',
        4,
        "outside the crane's range",
    ),
    ("hoist without length", '[[action]]\nt = 5\ndo = "hoist"\n', 1, "'length_m' is missing"),
    ("unknown key", '[[action]]\nt = 5\ndo = "estop"\nspeed = 1\n', 4, "speed"),
    ("unknown top-level key", 'name = "a"\nauthor = "b"\n[[action]]\nt=1\ndo="end"\n', 2, "author"),
    ("after end", '[[action]]\nt = 5\ndo = "end"\n[[action]]\nt = 6\ndo = "estop"\n', 6, "'end'"),
    ("inline array", 'action = [{ t = 1, do = "estop" }]\n', 1, "[[action]]"),
    ("TOML syntax", '[[action]]\nt = \ndo = "estop"\n', 2, "line 2"),
]


@pytest.mark.parametrize("text, line, words", [b[1:] for b in BAD], ids=[b[0] for b in BAD])
def test_an_invalid_scenario_is_refused_naming_the_line(
    tmp_path: Path, text: str, line: int, words: str
) -> None:
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(ScenarioError) as error:
        load_scenario(path, lab_rig())
    message = str(error.value)
    assert message.startswith(f"{path}:{line}:") or f"at line {line}" in message, message
    assert words in message


def test_a_missing_scenario_file_is_refused(tmp_path: Path) -> None:
    with pytest.raises(ScenarioError, match="cannot read"):
        load_scenario(tmp_path / "nope.toml")
