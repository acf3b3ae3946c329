"""Steps smaller than v_max (speed-reference changes, short positioning moves): each at the
drive's a_max where the method allows it, never slower than the full step, calm on the
nonlinear model; and the positioning plan's distance. Lab rig, industrial example and
warehouse crane."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from gateway.physics.fitness import window_max_abs
from gateway.physics.integrate import simulate
from gateway.physics.model import DmpModel
from gateway.physics.modes import linear_modes
from gateway.profiles import load_profile
from gateway.shaping.online import OnlineShaper
from gateway.shaping.positioning import PEAK_RESOLUTION, lag, plan_point_to_point
from gateway.shaping.registry import make_shaper

REPO = Path(__file__).resolve().parents[1]
# Whole pulses (lab rig) and cut pulses (the others: two and three blocks per pulse).
CRANES = {
    path.stem: load_profile(path)
    for path in (
        REPO / "plc_profiles" / "lab-rig-modbus.toml",
        REPO / "plc_profiles" / "industrial-example-modbus.toml",
        REPO / "tests" / "profiles" / "warehouse-foreign-modbus.toml",
    )
}
FRACTIONS = (0.25, 0.5, 0.75)


def shaper_of(profile, method: str):
    return make_shaper(method, profile.crane, erl=profile.erl)


def lengths(profile) -> np.ndarray:
    grid = np.asarray(profile.erl.l1)
    return np.sort(np.r_[grid, 0.5 * (grid[1:] + grid[:-1])])


@pytest.mark.parametrize("crane_name", CRANES)
@pytest.mark.parametrize("method", ["erl", "zv-zv", "trapezoid"])
def test_a_smaller_step_is_at_a_max_symmetric_never_slower_nor_behind(crane_name, method) -> None:
    profile = CRANES[crane_name]
    crane, shaper = profile.crane, shaper_of(profile, method)
    for l1 in lengths(profile)[::3]:
        full = shaper.transition(float(l1)).duration
        for fraction in FRACTIONS:
            dv = fraction * crane.v_max
            shape = shaper.transition_for(float(l1), dv)
            peak = shape.peak_acceleration() * dv
            assert peak <= crane.a_max * (1 + 1e-9)
            assert shape.duration <= full + 1e-12
            # never behind the full shape: a step commanded during it cannot overtake it
            grid = np.linspace(0.0, full, 400)
            assert np.all(shape.values(grid) >= shaper.transition(float(l1)).values(grid) - 1e-12)
            if method == "erl":  # no slower than pulses at a_max split on the second mode
                half2 = float(linear_modes(crane, float(l1)).half_periods[0, 1])
                width = dv / (4 * crane.a_max)
                half1 = np.pi * np.sqrt(profile.erl.lookup(float(l1)).l_v / crane.g)
                if width <= half2:
                    assert shape.duration <= half1 + half2 + width + 1e-3
            else:
                assert peak == pytest.approx(crane.a_max, rel=1e-9)
            # symmetric about its middle: a step dv lags a jump by dv * T / 2
            assert lag(shape) == pytest.approx(shape.duration / 2, rel=1e-9)
            assert shaper.duration_for(float(l1), dv) == pytest.approx(shape.duration)


@pytest.mark.parametrize("crane_name", CRANES)
def test_smaller_erl_steps_leave_no_swing_on_the_nonlinear_model(crane_name) -> None:
    profile = CRANES[crane_name]
    crane, shaper = profile.crane, shaper_of(profile, "erl")
    l1 = np.repeat(lengths(profile), len(FRACTIONS))
    dv = np.tile(np.asarray(FRACTIONS) * crane.v_max, len(lengths(profile)))
    shapes = [shaper.transition_for(float(a), float(b)) for a, b in zip(l1, dv, strict=True)]
    ends = np.array([s.duration for s in shapes])
    h = 0.002
    t = np.arange(int(np.ceil((ends.max() + 10.0) / h)) + 1) * h
    velocity = np.stack([b * s.values(t) for s, b in zip(shapes, dv, strict=True)], 1)
    position = np.stack([b * s.displacements(t) for s, b in zip(shapes, dv, strict=True)], 1)
    dmp = simulate(DmpModel.for_lengths(crane, l1), velocity, h, position=position).dmp_angle
    residual = np.degrees([window_max_abs(t, dmp[:, j], ends[j], 10.0) for j in range(len(l1))])
    assert residual.max() <= 0.01, (l1[residual.argmax()], dv[residual.argmax()])


@pytest.mark.parametrize("crane_name", CRANES)
@pytest.mark.parametrize("distance", [0.02, 0.3, 3.0])
def test_a_point_to_point_plan_travels_the_distance_at_the_highest_speed_that_fits(
    crane_name, distance
) -> None:
    profile = CRANES[crane_name]
    crane, shaper = profile.crane, shaper_of(profile, "erl")
    l1 = float(np.mean(profile.erl.l1[:2]))
    move = plan_point_to_point(shaper, l1, distance, crane.v_max)
    online = OnlineShaper(shaper)
    online.command(0.0, move.peak_mps, l1)
    online.command(move.hold_s, 0.0, l1)
    t = np.array([move.duration_s])
    travelled = sum(tr.dv * tr.shape.displacements(t - tr.start)[0] for tr in online.transitions)
    assert travelled == pytest.approx(distance, rel=1e-9)
    assert online.transitions[-1].end == pytest.approx(move.duration_s)
    fits = move.peak_mps * shaper.duration_for(l1, move.peak_mps) <= distance
    assert fits and move.hold_s >= shaper.duration_for(l1, move.peak_mps)  # no overlap
    if move.peak_mps < crane.v_max:  # short: a faster peak would not fit
        faster = move.peak_mps + 2 * PEAK_RESOLUTION * crane.v_max
        assert faster * shaper.duration_for(l1, faster) > distance
