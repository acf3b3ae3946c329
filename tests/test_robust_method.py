"""`robust` as a method of the product: solved into a profile like every table, checked,
stale when its set or crane changes, and served by the online shaper and the supervisor
like every other method (releases mid-transition, re-presses, 0 <= v <= v_max)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import tomlkit
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from gateway import cli
from gateway.control.supervisor import Supervisor
from gateway.planning.freshness import StaleTable, check_tables_current
from gateway.profiles import Profile, load_profile
from gateway.shaping.online import OnlineShaper
from gateway.shaping.plan import Command, OverlappingBrakingShape, plan_commands
from gateway.shaping.registry import make_shaper
from tests.image_support import as_map, followed, inputs
from tests.robust_support import worst_full_move_deg

LAB_RIG = Path(__file__).resolve().parents[1] / "plc_profiles" / "lab-rig-modbus.toml"
# A narrow rope range keeps the LP solve of this test short (two grid points).
NARROW = "l1_min = 0.95\nl1_max = 1.05\n"


@pytest.fixture(scope="module")
def robust_profile(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The lab rig's payload 0 on 0.95-1.05 m, method robust, solved by `erl solve`."""
    document = tomlkit.parse(LAB_RIG.read_text(encoding="utf-8"))
    for key in ("erl_paper", "payloads"):
        del document[key]
    text = tomlkit.dumps(document).replace("l1_min = 0.31\nl1_max = 1.30\n", NARROW, 1)
    text = text.replace('method = "erl"', 'method = "robust"', 1)
    path = tmp_path_factory.mktemp("robust") / "rig.toml"
    path.write_text(text, encoding="utf-8")
    argv = ["erl", "solve", "--profile", str(path), "--payload", "0", "--relation", "exact",
            "--grid", "0.95,1.05"]  # fmt: skip
    assert cli.main(argv) == 0
    return path


def profile_of(path: Path) -> Profile:
    return load_profile(path)


@pytest.mark.slow
def test_erl_solve_writes_a_checked_robust_table_with_its_provenance(robust_profile) -> None:
    profile = profile_of(robust_profile)
    assert profile.robust is not None and profile.robust.provenance is not None
    check = profile.robust.provenance.check
    assert check.target_deg == profile.shaping.robust.nominal_tolerance_deg == 0.0005
    assert check.worst_residual_deg <= 0.0005 and check.points >= 6
    assert profile.robust.spec == profile.shaping.robust
    # every transition within the drive's limit, and the method is the profile's
    shaper = make_shaper("robust", profile.crane, **profile.payload(0).tables)
    for l1 in np.linspace(0.95, 1.05, 7):
        shape = shaper.transition(float(l1))
        assert shape.peak_acceleration() * profile.crane.v_max <= profile.crane.a_max * 1.000001
        assert shape.value(shape.duration + 1e-9) == pytest.approx(1.0, abs=1e-9)


@pytest.mark.slow
def test_a_changed_uncertainty_set_makes_the_robust_table_stale(robust_profile) -> None:
    profile = profile_of(robust_profile)
    tighter = profile.shaping.robust.model_copy(update={"tolerance_deg": 0.005})
    changed = profile.model_copy(
        update={"shaping": profile.shaping.model_copy(update={"robust": tighter})}
    )
    with pytest.raises(StaleTable, match=r"^robust: .*tolerance_deg was 0\.01, now 0\.005"):
        check_tables_current(changed)


@pytest.mark.slow
@settings(
    max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(
    times=st.lists(st.floats(0.05, 6.0), min_size=1, max_size=6),
    l1=st.floats(0.95, 1.05),
)
def test_the_online_shaper_serves_robust_like_any_method(robust_profile, times, l1) -> None:
    """Press / release at random moments (mid-transition included): the setpoint stays
    within 0..v_max all along and ends at rest. A robust shape brakes, so a command during
    one is never summed with it: the setpoint folds there and steps with the shape for
    the step alone (the planner then solves the rest from the state: tests of
    ``sway_cancel``). Where every command waits for the transition before it to end, the
    online setpoint is the offline plan of the same commands, which refuses the others."""
    profile = profile_of(robust_profile)
    v_max = profile.crane.v_max
    shaper = make_shaper("robust", profile.crane, **profile.payload(0).tables)
    apart = min(times) >= shaper.transition(l1).duration
    commands, t, target = [], 0.0, 0.0
    for gap in times:
        target = v_max - target
        commands.append(Command(t, target))
        t += gap
    commands.append(Command(t, 0.0))
    online = OnlineShaper(shaper)
    pending = list(commands)
    grid = np.arange(0.0, t + 3.0 * shaper.transition(l1).duration, 0.01)
    v = np.empty(len(grid))
    for k, when in enumerate(grid):
        while pending and pending[0].t <= when + 1e-12:
            online.command(pending[0].t, pending.pop(0).v, l1)
        v[k] = online.setpoint(float(when))
    assert v.min() >= -1e-12 and v.max() <= v_max + 1e-12
    assert v[-1] == pytest.approx(0.0, abs=1e-12)
    if apart:
        plan = plan_commands(shaper, commands, l1, 0.01)
        assert np.allclose(v[: len(plan.v)], plan.v, atol=1e-9)
    else:
        with pytest.raises(OverlappingBrakingShape):
            plan_commands(shaper, commands, l1, 0.01)


@pytest.mark.slow
def test_the_supervisor_moves_with_the_robust_method(robust_profile) -> None:
    sup = Supervisor(profile_of(robust_profile))
    healthy = dict(estop_ok=True, drive_ready=True, remote_enable=True, rope_length_m=1.0)
    speeds = []
    written = None
    for k in range(600):  # press at 0.1 s, release at 6 s, 6 s to come to rest
        pressed = 5 <= k < 300
        speed = followed(("trolley",), written)  # an ideal drive
        written = sup.step(k * 0.02, inputs(plc_heartbeat=k, forward=pressed, **speed, **healthy))
        out = as_map(written)
        speeds.append(out.planned_speed_mps)
    assert sup.status.method == "robust" and max(speeds) == pytest.approx(0.176, abs=1e-9)
    assert speeds[-1] == 0.0 and not sup.moving


@pytest.mark.slow
def test_an_infeasible_set_is_refused_naming_what_is_too_wide(
    robust_profile, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    text = robust_profile.read_text(encoding="utf-8")
    impossible = tmp_path / "tight.toml"
    impossible.write_text(
        text + "\n[shaping.robust]\nmax_duration_periods = 1.3\n",  # the box needs ~1.45
        encoding="utf-8",
    )
    before = impossible.read_bytes()
    argv = ["erl", "solve", "--profile", str(impossible), "--payload", "0", "--relation",
            "exact", "--grid", "0.95,1.05"]  # fmt: skip
    code = cli.main(argv)
    _, err = capsys.readouterr()
    assert (code == 2 and "too wide" in err) or "only a longer" in err, err
    assert impossible.read_bytes() == before


@pytest.mark.parametrize("name", ["lab-rig-modbus.toml", "lab-rig-opcua.toml"])
def test_the_shipped_lab_rig_profiles_run_robust_without_a_solve(
    name: str, capsys: pytest.CaptureFixture[str]
) -> None:
    """Both payloads carry a current robust table (this shape's version, the profile's own
    set), `plan --method robust` runs on it, and a full move through it (accelerate,
    cruise, decelerate) leaves at most 0.001 deg on the nonlinear model."""
    path = LAB_RIG.with_name(name)
    profile = load_profile(path)
    check_tables_current(profile)
    for payload_id in profile.payload_ids:
        payload = profile.payload(payload_id)
        assert payload is not None and payload.table("robust") is not None
    argv = ["plan", "--profile", str(path), "--l1", "1.0", "--method", "robust"]
    assert cli.main(argv) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0] == "t,v" and float(lines[-1].split(",")[1]) == pytest.approx(0.0, abs=1e-9)
    if name != "lab-rig-modbus.toml":
        return  # the same crane and payloads: the physics is checked once
    for payload_id in profile.payload_ids:
        payload = profile.payload(payload_id)
        assert payload is not None
        shaper = make_shaper("robust", payload.crane, **payload.tables)
        for l1 in (0.31, 0.8, 1.3):
            shape = shaper.transition(l1)
            assert worst_full_move_deg(payload.crane, l1, shape, 0.005) <= 0.001
