"""Robust transitions: checked on the nonlinear model, on plants the LP never saw.

Two cranes: the lab rig of docs/DESIGN.md section 4.7 and the industrial example (ropes 2-8 m, a
6 m / 2000 kg beam on 4.5 m slings). Residual = max |theta1 + theta2| over the 10 s after
the transition, ideal drive, v_max step, integrated by ``simulate`` on perturbed crane
parameters built here, independently of the solver's own plant sample.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import tomlkit
from pydantic import ValidationError
from scipy.integrate import solve_ivp

from gateway.analysis.robust_report import smoother_worst_deg
from gateway.physics.erl_table import RopeLengthOutOfRange
from gateway.physics.integrate import simulate
from gateway.physics.model import DmpModel
from gateway.physics.modes import linear_modes
from gateway.physics.params import CraneParams
from gateway.physics.robust_lp import (
    RobustInfeasible,
    RobustProfile,
    minimum_time,
    robust_lower_bound,
    solve_robust,
)
from gateway.physics.robust_spec import RobustSpec
from gateway.physics.robust_table import RobustTable, solve_robust_table
from gateway.shaping.online import OnlineShaper
from gateway.shaping.plan import Command, OverlappingBrakingShape, plan_commands
from gateway.shaping.robust_shaper import RobustShaper
from gateway.shaping.shape import TransitionShape, rectangles
from tests.robust_support import worst_full_move_deg

LAB = CraneParams(
    l_h=0.86, l_p=0.48, m1=0.4, m2=5.5, l1_min=0.31, l1_max=1.30, v_max=0.176, a_max=0.15
)
INDUSTRIAL = CraneParams(
    l_2=4.5, l_p=6.0, m1=50.0, m2=2000.0, l1_min=2.0, l1_max=8.0, v_max=0.8, a_max=0.3
)
LAB_SPEC = RobustSpec()
# A known beam: its length and rigging within 5 %, its mass still anywhere in 0.5 .. 2x.
# (The default +-25 % on a 6 m beam moves the second mode by -31/+39 %: infeasible within
# two first-mode periods, see test_infeasible_specs_name_the_part_that_is_too_wide.)
INDUSTRIAL_SPEC = RobustSpec(l_p_factor=(0.95, 1.05), l_2_factor=(0.95, 1.05))
FACTORS = ("l1_factor", "m2_factor", "l_p_factor", "l_2_factor")


def perturbed(crane: CraneParams, l1: float, f: dict[str, float]) -> tuple[CraneParams, float]:
    """The crane with its payload scaled as the spec says: l_p scaled keeps l_2 and vice
    versa (l_h follows); the rope length scaled separately."""
    assert crane.l_2 is not None
    varied = CraneParams(
        l_p=crane.l_p * f["l_p_factor"],
        l_2=crane.l_2 * f["l_2_factor"],
        m1=crane.m1,
        m2=crane.m2 * f["m2_factor"],
        l1_min=crane.l1_min,
        l1_max=crane.l1_max,
        v_max=crane.v_max,
        a_max=crane.a_max,
    )
    return varied, l1 * f["l1_factor"]


def random_plants(spec: RobustSpec, count: int, seed: int) -> list[dict[str, float]]:
    rng = np.random.default_rng(seed)
    return [{name: rng.uniform(*getattr(spec, name)) for name in FACTORS} for _ in range(count)]


def sampled_shape(profile: RobustProfile) -> TransitionShape:
    dt = profile.step_s
    busy = np.flatnonzero(profile.accel != 0)
    return rectangles((busy * dt).tolist(), [dt] * len(busy), (profile.accel[busy] * dt).tolist())


def nonlinear_residual_deg(
    crane: CraneParams, l1: float, shape: TransitionShape, h: float
) -> float:
    """max |theta1 + theta2| over 10 s after a v_max step shaped by ``shape``."""
    end = shape.duration
    t = np.arange(math.ceil((end + 10.0) / h) + 1) * h
    swing = simulate(
        DmpModel.for_lengths(crane, [l1]),
        crane.v_max * shape.values(t),
        h,
        position=crane.v_max * shape.displacements(t),
    )
    return math.degrees(float(np.abs(swing.dmp_angle[t >= end, 0]).max()))


def smoother_period(crane: CraneParams, l1: float) -> float:
    return 2.0 * math.pi / float(linear_modes(crane, [l1]).omega1[0])


@pytest.fixture(scope="module")
def lab_profiles() -> dict[float, RobustProfile]:
    return {l1: solve_robust(LAB, l1, LAB_SPEC) for l1 in (0.31, 1.3)}


@pytest.fixture(scope="module")
def industrial_profiles() -> dict[float, RobustProfile]:
    return {l1: solve_robust(INDUSTRIAL, l1, INDUSTRIAL_SPEC) for l1 in (2.0, 8.0)}


# --- the spec -------------------------------------------------------------------------------


def test_spec_refuses_what_it_cannot_mean_and_names_the_field() -> None:
    for bad, field in [
        ({"m2_factor": (0.5, float("inf"))}, "m2_factor"),
        ({"l1_factor": (1.05, 1.1)}, "l1_factor"),  # nominal outside its own set
        ({"l_p_factor": (0.0, 1.2)}, "l_p_factor"),
        ({"tolerance_deg": float("nan")}, "tolerance_deg"),
        ({"hoist_speed_mps": -0.1}, "hoist_speed_mps"),
        ({"step_s": 0.5}, "step_s"),
        ({"colour": "red"}, "colour"),
    ]:
        with pytest.raises(ValidationError, match=field):
            RobustSpec(**bad)
    with pytest.raises(ValidationError, match="nominal_tolerance_deg"):
        RobustSpec(tolerance_deg=0.001, nominal_tolerance_deg=0.01)
    with pytest.raises(ValidationError):
        LAB_SPEC.tolerance_deg = 1.0  # frozen


def test_a_set_whose_rigging_cannot_reach_the_payload_is_refused() -> None:
    spec = RobustSpec(l_2_factor=(0.5, 1.0), l_p_factor=(1.0, 1.9))  # 0.446 m < 0.456 m
    with pytest.raises(ValueError, match=r"l_2_factor.*l_p_factor"):
        solve_robust(LAB, 1.0, spec)


# --- the limits docs/DESIGN.md section 4.8 quotes ---------------------------------------------


@pytest.mark.parametrize(("l1", "expected"), [(0.31, 1.67), (0.77, 1.88), (1.0, 1.97), (1.3, 2.07)])
def test_minimum_time_limit_matches_design_and_leaves_no_swing(l1: float, expected: float) -> None:
    limit = minimum_time(LAB, l1, step_s=0.01)
    assert limit.duration_s == pytest.approx(expected, abs=0.011)  # 10 ms samples
    assert np.all(limit.accel * LAB.v_max <= LAB.a_max * (1 + 1e-9))
    shape = sampled_shape(limit)
    assert nonlinear_residual_deg(LAB, l1, shape, 0.005) < 2e-4


@pytest.mark.parametrize(("l1", "monotone"), [(0.31, 2.62), (0.77, 3.02), (1.0, 3.20), (1.3, 3.42)])
def test_one_error_at_a_time_brakes_to_beat_the_design_durations(
    l1: float, monotone: float
) -> None:
    """docs/DESIGN.md section 4.8's 2.62 .. 3.42 s for the set's axes were measured with
    0 <= a: the LP may brake, and it does wherever that is shorter (2-9 % here)."""
    profile = solve_robust(LAB, l1, RobustSpec(vary="one_at_a_time"))
    assert profile.duration_s < monotone - 0.05
    assert profile.accel.min() < 0.0
    velocity = np.cumsum(profile.accel) * profile.step_s
    assert velocity.min() >= -1e-9 and velocity.max() <= 1.0 + 1e-9


# --- robust profiles on the nonlinear model ------------------------------------------------


def check_profile(crane, spec, l1, profile, h, seed) -> tuple[float, float]:
    assert np.all(np.abs(profile.accel) * crane.v_max <= crane.a_max * (1 + 1e-9))
    velocity = np.cumsum(profile.accel) * profile.step_s  # per unit step, braking allowed
    assert velocity[-1] == pytest.approx(1.0, abs=1e-9)
    assert velocity.min() >= -1e-9 and velocity.max() <= 1.0 + 1e-9
    shape = sampled_shape(profile)
    nominal = nonlinear_residual_deg(crane, l1, shape, h)
    worst = max(
        nonlinear_residual_deg(*perturbed(crane, l1, f), shape, h)
        for f in random_plants(spec, 24, seed)
    )
    assert nominal <= spec.nominal_tolerance_deg
    assert worst <= spec.tolerance_deg
    return nominal, worst


@pytest.mark.slow
@pytest.mark.parametrize("l1", [0.31, 1.3])
def test_lab_rig_profile_meets_the_tolerance_on_random_plants(lab_profiles, l1) -> None:
    check_profile(LAB, LAB_SPEC, l1, lab_profiles[l1], 0.005, seed=int(100 * l1))


@pytest.mark.slow
@pytest.mark.parametrize("l1", [2.0, 8.0])
def test_industrial_profile_meets_the_tolerance_on_random_plants(industrial_profiles, l1) -> None:
    check_profile(INDUSTRIAL, INDUSTRIAL_SPEC, l1, industrial_profiles[l1], 0.01, seed=int(l1))


@pytest.mark.slow
def test_lab_rig_profile_beats_the_smoother_and_is_near_the_sets_own_limit(lab_profiles) -> None:
    """At equal or smaller worst residual: the smoother (2 first-mode periods) leaves more
    than 0.01 deg on this set itself. The set's own limit (braking allowed) is bounded from
    below by the relaxation with circumscribed polygons."""
    profile = lab_profiles[1.3]
    assert smoother_worst_deg(LAB, 1.3, LAB_SPEC) >= LAB_SPEC.tolerance_deg
    assert 2 * smoother_period(LAB, 1.3) / profile.duration_s >= 1.3
    bound = robust_lower_bound(LAB, 1.3, LAB_SPEC)
    assert profile.duration_s <= 1.03 * bound.duration_s
    # the box's limit with braking measured on an independent model (issue 19): 4.02 s
    assert profile.duration_s <= 1.03 * 4.02


@pytest.mark.slow
def test_industrial_profile_beats_the_smoother_at_its_own_worst_residual(
    industrial_profiles,
) -> None:
    l1 = 2.0
    smoother = smoother_worst_deg(INDUSTRIAL, l1, INDUSTRIAL_SPEC)
    assert smoother > INDUSTRIAL_SPEC.tolerance_deg  # 0.021 deg: not robust to this set
    equal = solve_robust(
        INDUSTRIAL, l1, INDUSTRIAL_SPEC.model_copy(update={"tolerance_deg": smoother})
    )
    assert 2 * smoother_period(INDUSTRIAL, l1) / equal.duration_s >= 1.3
    bound = robust_lower_bound(INDUSTRIAL, l1, INDUSTRIAL_SPEC)
    assert industrial_profiles[l1].duration_s <= 1.1 * bound.duration_s


# --- infeasible specs -----------------------------------------------------------------------


@pytest.mark.slow
def test_infeasible_specs_name_the_part_that_is_too_wide() -> None:
    wide_mass = RobustSpec(vary="one_at_a_time", m2_factor=(0.25, 4.0), max_duration_periods=1.1)
    with pytest.raises(RobustInfeasible, match="too wide in m2_factor"):
        solve_robust(LAB, 1.0, wide_mass)
    tiny = RobustSpec(
        vary="one_at_a_time",
        tolerance_deg=1e-5,
        nominal_tolerance_deg=1e-5,
        max_duration_periods=0.8,
    )
    with pytest.raises(RobustInfeasible, match="max_duration_periods"):
        solve_robust(LAB, 1.0, tiny)


# --- hoisting -------------------------------------------------------------------------------


def hoisting_residual_deg(
    crane: CraneParams, l1: float, speed: float, profile: RobustProfile
) -> float:
    """Eqs. (3)-(4) with the rope-rate terms of docs/DESIGN.md section 4.4, hoisting at
    ``speed`` through the transition (solve_ivp, tight tolerances), then 10 s at the rope
    length reached."""
    r, lh, i2, g = crane.mass_ratio, crane.hook_to_dmp, crane.inertia_sq, crane.g
    dt, n = profile.step_s, len(profile.accel)
    accel = crane.v_max * profile.accel

    def rates(t, y):
        th1, th2, w1, w2 = y
        a = accel[min(int(t / dt), n - 1)]
        rope = l1 + speed * t
        c1, s1, c2, s2 = math.cos(th1), math.sin(th1), math.cos(th2), math.sin(th2)
        c12, s12 = math.cos(th1 + th2), math.sin(th1 + th2)
        m11 = rope**2 * (1 + r) + r * (i2 + lh**2) + 2 * r * lh * rope * c2
        m12 = r * (i2 + lh**2) + r * lh * rope * c2
        m21 = i2 + lh**2 + lh * rope * c2
        m22 = i2 + lh**2
        f1 = ((1 + r) * rope * c1 + r * lh * c12) * a + r * lh * rope * s2 * w2 * (w2 + 2 * w1)
        f1 -= (1 + r) * g * rope * s1 + r * g * lh * s12
        f2 = lh * c12 * a - lh * rope * s2 * w1 * w1 - g * lh * s12
        f1 -= 2 * (1 + r) * rope * speed * w1 + 2 * r * lh * c2 * speed * w1  # l1'' = 0
        f2 -= 2 * lh * c2 * speed * w1
        det = m11 * m22 - m12 * m21
        return [w1, w2, (m22 * f1 - m12 * f2) / det, (m11 * f2 - m21 * f1) / det]

    during = solve_ivp(
        rates, (0.0, n * dt), [0.0] * 4, method="DOP853", rtol=1e-10, atol=1e-12, max_step=dt
    )
    h = 0.005
    after = simulate(
        DmpModel.for_lengths(crane, [l1 + speed * n * dt]),
        np.zeros(round(10.0 / h) + 1),
        h,
        initial_state=during.y[:, -1],
    )
    return math.degrees(float(np.abs(after.dmp_angle).max()))


@pytest.mark.slow
def test_hoisting_during_the_transition_stays_within_the_tolerance() -> None:
    spec = RobustSpec(vary="one_at_a_time", hoist_speed_mps=0.05)
    profile = solve_robust(LAB, 1.0, spec)
    still = solve_robust(LAB, 1.0, spec.collapsed("hoist_speed_mps"))
    assert profile.duration_s > still.duration_s  # hoisting is not free
    for speed in (-0.05, 0.02, 0.05):
        assert hoisting_residual_deg(LAB, 1.0, speed, profile) <= spec.tolerance_deg
    # the profile solved without hoisting is not robust to it
    assert hoisting_residual_deg(LAB, 1.0, 0.05, still) > spec.tolerance_deg


# --- the table and the shaper ---------------------------------------------------------------


@pytest.fixture(scope="module")
def lab_table() -> RobustTable:
    return solve_robust_table(LAB, (1.1, 1.3), LAB_SPEC)


@pytest.fixture(scope="module")
def industrial_table() -> RobustTable:
    return solve_robust_table(INDUSTRIAL, (7.5, 8.0), INDUSTRIAL_SPEC)


@pytest.mark.slow
@pytest.mark.parametrize("which", ["lab", "industrial"])
def test_table_blend_between_grid_points_meets_the_tolerance(
    which, lab_table, industrial_table
) -> None:
    crane, spec, table, h = {
        "lab": (LAB, LAB_SPEC, lab_table, 0.005),
        "industrial": (INDUSTRIAL, INDUSTRIAL_SPEC, industrial_table, 0.01),
    }[which]
    shaper = RobustShaper(crane, table)
    for a, b in zip(table.l1, table.l1[1:], strict=False):
        l1 = 0.5 * (a + b)
        shape = shaper.transition(l1)
        assert shape.peak_acceleration() * crane.v_max <= crane.a_max * (1 + 1e-6)
        assert min(table.duration_s) <= shape.duration <= max(table.duration_s) + 1e-9
        assert nonlinear_residual_deg(crane, l1, shape, h) <= spec.nominal_tolerance_deg
        worst = max(
            nonlinear_residual_deg(*perturbed(crane, l1, f), shape, h)
            for f in random_plants(spec, 12, seed=7)
        )
        assert worst <= spec.tolerance_deg


@pytest.mark.slow
@pytest.mark.parametrize("which", ["lab", "industrial"])
def test_a_full_move_leaves_no_more_than_the_nominal_promise(
    which, lab_table, industrial_table
) -> None:
    """Accelerate, cruise, decelerate: two transitions whose leftovers may meet in phase.
    Each is held to half of 0.001 deg on the nominal plant, so the move stays within it,
    at the grid points and between them."""
    crane, table, h = {
        "lab": (LAB, lab_table, 0.005),
        "industrial": (INDUSTRIAL, industrial_table, 0.01),
    }[which]
    shaper = RobustShaper(crane, table)
    for l1 in (table.l1[0], 0.5 * (table.l1[0] + table.l1[1])):
        assert worst_full_move_deg(crane, l1, shaper.transition(l1), h) <= 0.001


@pytest.mark.slow
def test_table_lookup_refuses_outside_and_hits_the_grid_exactly(lab_table) -> None:
    with pytest.raises(RopeLengthOutOfRange):
        lab_table.lookup(1.05)
    with pytest.raises(RopeLengthOutOfRange):
        RobustShaper(LAB, lab_table).transition(1.31)
    at = lab_table.lookup(1.3)
    assert at.duration_s == pytest.approx(lab_table.duration_s[-1])
    assert at.accel == pytest.approx(np.array(lab_table.accel[-1]), rel=1e-6)


@pytest.mark.slow
def test_table_round_trips_through_toml_compactly(lab_table) -> None:
    text = tomlkit.dumps({"robust": lab_table.model_dump(exclude_none=True)})
    again = RobustTable.model_validate(tomlkit.loads(text).unwrap()["robust"])
    assert again == lab_table
    assert len(text) < 13 * sum(len(a) for a in lab_table.accel)  # 7 digits, sign, separator
    with pytest.raises(ValidationError, match="provenance"):
        RobustTable.model_validate({**lab_table.model_dump(), "provenance": "x"})


@pytest.mark.slow
def test_robust_shaper_online_equals_offline_and_rises_to_one(lab_table) -> None:
    """The blend brakes (its shape is not monotone) and stays within 0 .. 1 of the step;
    online, transitions one after another equal the offline plan's, which refuses to sum
    overlapping ones (online they are solved again from the state)."""
    shaper = RobustShaper(LAB, lab_table)
    assert shaper.name == "robust"
    shape = shaper.transition(1.2)
    t = np.linspace(-0.5, shape.duration + 0.5, 2001)
    s = shape.values(t)
    assert s[0] == 0.0 and s[-1] == pytest.approx(1.0, abs=1e-12)
    assert not shape.monotone and np.min(np.diff(s)) < 0  # it brakes where that is shorter
    assert s.min() >= -1e-12 and s.max() <= 1.0 + 1e-12
    with pytest.raises(OverlappingBrakingShape):  # never summed: solved from the state
        plan_commands(shaper, [Command(0.0, LAB.v_max), Command(1.3, 0.0)], 1.2, 0.02)
    apart = shape.duration + 0.1
    commands = [Command(0.0, LAB.v_max), Command(apart, 0.0), Command(2 * apart, LAB.v_max)]
    plan = plan_commands(shaper, commands, 1.2, 0.02, t_end=12.0)
    online = OnlineShaper(shaper)
    pending = list(commands)
    for now, planned in zip(plan.t, plan.v, strict=True):
        while pending and pending[0].t <= now:
            cmd = pending.pop(0)
            online.command(cmd.t, cmd.v, 1.2)
        assert online.setpoint(float(now)) == pytest.approx(planned, abs=1e-12)
