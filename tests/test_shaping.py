"""Shapers: zero residual on the exact single pendulum, online == offline, bounds."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from gateway.physics.erl_table import ErlTable
from gateway.physics.params import CraneParams
from gateway.shaping.methods import ErlShaper
from gateway.shaping.online import OnlineShaper
from gateway.shaping.plan import Command, plan_commands, press_hold_release
from gateway.shaping.registry import MissingTable, make_shaper
from gateway.shaping.shape import Segment, TransitionShape, rectangles

CRANE = CraneParams(
    l_h=0.86, l_p=0.48, m1=0.4, m2=5.5, l1_min=0.31, l1_max=1.30, v_max=0.176, a_max=0.15
)
TABLE = ErlTable(l1=(0.31, 0.8, 1.3), l_v=(1.171, 1.65, 2.133), t_alpha=(0.5867, 0.80, 0.8894))
PAPER_TABLE = ErlTable(
    relation="paper", l1=(0.31, 0.8, 1.3), l_v=(1.1705, 1.68, 2.1823), t_alpha=(1.0851, 1.28, 1.456)
)
ALL_METHODS = ("erl", "erl-paper", "zv-zv", "smoother", "trapezoid", "none")


def shaper(name: str):
    return make_shaper(name, CRANE, erl=TABLE, erl_paper=PAPER_TABLE)


def single_pendulum_residual(shape: TransitionShape, l_v: float, dv: float) -> float:
    """Exact solution of th'' = -(g/l) th + a/l through piecewise-constant acceleration.

    Returns the swing amplitude sqrt(th^2 + (th'/w)^2) after the last velocity change.
    """
    omega = math.sqrt(CRANE.g / l_v)
    edges = sorted(
        {0.0, *(s.t0 for s in shape.segments), *(s.t0 + s.duration for s in shape.segments)}
    )
    theta, rate = 0.0, 0.0
    for start, end in itertools.pairwise(edges):
        accel = dv * shape.acceleration(0.5 * (start + end))
        offset = accel / CRANE.g  # equilibrium angle under this acceleration
        c, s = math.cos(omega * (end - start)), math.sin(omega * (end - start))
        theta, rate = (
            offset + (theta - offset) * c + rate / omega * s,
            -(theta - offset) * omega * s + rate * c,
        )
    return math.hypot(theta, rate / omega)


@pytest.mark.parametrize("l1", [0.31, 0.55, 0.8, 1.0, 1.3])
def test_erl_leaves_no_residual_on_the_equivalent_single_pendulum(l1: float) -> None:
    shape = shaper("erl").transition(l1)
    l_v = TABLE.lookup(l1).l_v
    assert single_pendulum_residual(shape, l_v, CRANE.v_max) < 1e-9
    # ...while the relation as printed, with the same l_v and t_alpha, does not
    # (docs/DESIGN.md section 4)
    unlimited = CRANE.model_copy(update={"a_max": 10.0})
    paper = ErlShaper(unlimited, TABLE, "paper").transition(l1)
    assert single_pendulum_residual(paper, l_v, CRANE.v_max) > 1e-3


@pytest.mark.parametrize("name", ALL_METHODS)
def test_every_shape_rises_monotonically_to_one(name: str) -> None:
    shape = shaper(name).transition(0.9)
    t = np.linspace(-0.5, shape.duration + 0.5, 4001)
    s = shape.values(t)
    assert s[0] == 0.0
    assert s[-1] == pytest.approx(1.0, abs=1e-12)
    assert np.all(np.diff(s) >= -1e-15)


@pytest.mark.parametrize("name", ["erl", "erl-paper", "zv-zv", "smoother", "trapezoid"])
@pytest.mark.parametrize("l1", [0.31, 1.0, 1.3])
def test_shaped_acceleration_respects_the_drive_limit(name: str, l1: float) -> None:
    assert shaper(name).transition(l1).peak_acceleration() * CRANE.v_max <= CRANE.a_max + 1e-12


def test_zv_zv_and_smoother_timings_follow_the_linear_modes() -> None:
    zv = shaper("zv-zv").transition(1.0)
    starts = sorted(seg.t0 for seg in zv.segments)
    assert starts[1:] == pytest.approx([0.21, 1.36, 1.57], abs=0.005)  # Table 3
    assert shaper("smoother").transition(1.0).duration == pytest.approx(5.44, abs=0.01)


def test_erl_refuses_rope_lengths_outside_its_table() -> None:
    with pytest.raises(ValueError, match="outside the ERL table"):
        shaper("erl").transition(1.31)
    with pytest.raises(MissingTable, match="erl solve"):
        make_shaper("erl", CRANE)


def test_erl_refuses_a_table_that_would_exceed_the_drive_limit() -> None:
    fast = ErlTable(l1=(0.3, 1.3), l_v=(1.2, 2.1), t_alpha=(0.3, 0.3))  # v_max/0.6 > a_max
    with pytest.raises(ValueError, match="a_max"):
        make_shaper("erl", CRANE, erl=fast).transition(1.0)


def online_samples(name: str, commands: list[Command], l1: float, t: np.ndarray) -> np.ndarray:
    online = OnlineShaper(shaper(name))
    pending = sorted(commands, key=lambda c: c.t)
    out = np.empty_like(t)
    for i, now in enumerate(t):
        while pending and pending[0].t <= now:
            cmd = pending.pop(0)
            online.command(cmd.t, cmd.v, l1)
        out[i] = online.setpoint(float(now))
    return out


@pytest.mark.parametrize("name", ALL_METHODS)
def test_online_form_equals_offline_plan(name: str) -> None:
    dt = 0.01
    commands = [
        Command(0.0, CRANE.v_max),
        Command(0.7, 0.0),  # release during acceleration
        Command(1.9, CRANE.v_max),  # press again during deceleration
        Command(9.0, 0.0),
    ]
    plan = plan_commands(shaper(name), commands, 0.8, dt)
    online = online_samples(name, commands, 0.8, plan.t)
    assert np.max(np.abs(online - plan.v)) < 1e-12


def test_point_to_point_distance_is_v_max_times_hold() -> None:
    for name in ("erl", "zv-zv", "smoother"):
        plan = press_hold_release(shaper(name), 1.0, CRANE.v_max, 0.9, 0.001)
        assert plan.x[-1] == pytest.approx(CRANE.v_max * 0.9, rel=1e-9)


button_sequences = st.lists(st.tuples(st.floats(0.0, 3.0), st.booleans()), min_size=1, max_size=12)


@settings(max_examples=60, deadline=None)
@given(
    name=st.sampled_from(ALL_METHODS),
    presses=button_sequences,
    l1=st.floats(0.31, 1.3),
    v_level=st.sampled_from([1.0, 0.5]),
)
def test_random_button_sequences_stay_in_bounds_and_end_at_rest(name, presses, l1, v_level) -> None:
    """Press/release at random gaps (two-speed pendant levels too); v in [0, v_max], ends at 0."""
    online = OnlineShaper(shaper(name))
    t, dt = 0.0, 0.02
    v_max = CRANE.v_max
    samples = []
    for gap, pressed in presses:
        end = t + gap
        while t < end:
            samples.append(online.setpoint(t))
            t += dt
        online.command(t, v_level * v_max if pressed else 0.0, l1)
    online.command(t, 0.0, l1)  # operator lets go
    settle = t + 2 * 6.0  # longer than any transition here (smoother: 2T < 6 s)
    while t < settle:
        samples.append(online.setpoint(t))
        t += dt
    samples = np.array(samples)
    assert samples.min() >= -1e-12
    assert samples.max() <= v_max + 1e-12
    assert online.setpoint(t) == pytest.approx(0.0, abs=1e-12)
    assert not online.in_transition(t)


segments_strategy = st.lists(
    st.tuples(
        st.floats(0.0, 3.0),  # start
        st.floats(0.01, 1.5),  # duration
        st.floats(0.0, 2.0),  # a0
        st.floats(0.0, 2.0),  # a1
    ),
    min_size=1,
    max_size=30,
)


@pytest.mark.slow
@settings(max_examples=80, deadline=None)
@given(raw=segments_strategy, jump=st.floats(0.0, 3.0), jump_share=st.floats(0.0, 0.5))
@example(raw=[(2.0, 1.0, 0.0, 0.0), (2.0, 0.01, 0.0, 1.0)], jump=0.0, jump_share=0.0)
def test_shape_evaluation_matches_the_sum_of_its_segments(raw, jump, jump_share) -> None:
    """Overlapping ramps and a jump: the knot table gives what summing segments gives."""
    area = sum(0.5 * (a0 + a1) * d for _, d, a0, a1 in raw)
    if area < 1e-6:
        return
    scale = (1.0 - jump_share) / area
    segments = tuple(Segment(t0, d, a0 * scale, a1 * scale) for t0, d, a0, a1 in raw)
    shape = TransitionShape(segments, ((jump, jump_share),) if jump_share else ())

    def reference(t: float) -> tuple[float, float]:
        s = a = 0.0
        for seg in segments:
            tau = min(max(t - seg.t0, 0.0), seg.duration)
            s += seg.a0 * tau + (seg.a1 - seg.a0) * tau * tau / (2.0 * seg.duration)
            if seg.t0 <= t < seg.t0 + seg.duration:
                a += seg.a0 + (seg.a1 - seg.a0) * (t - seg.t0) / seg.duration
        return s + (jump_share if t > jump else 0.0), a

    probes = [
        -0.5,
        jump,
        *(seg.t0 for seg in segments),
        *(seg.t0 + seg.duration for seg in segments),
    ]
    probes += list(np.linspace(-0.5, shape.duration + 0.5, 301))
    values = shape.values(np.array(probes))
    # s moves at up to the peak acceleration per second: a time a few ulps off at t ~ 2 s
    # (a knot as t0 + d, a probe) is that many ulps times the slope in s. A 0.01 s ramp to
    # 200 /s (a generated case) left 4.3e-12, within 1e-12 per unit of slope.
    tolerance = 1e-12 * max(1.0, max(max(abs(seg.a0), abs(seg.a1)) for seg in segments))
    for t, vectorised in zip(probes, values, strict=True):
        s, a = reference(t)
        assert shape.value(t) == pytest.approx(s, abs=tolerance)
        assert vectorised == pytest.approx(s, abs=tolerance)
        assert shape.acceleration(t) == pytest.approx(a, abs=1e-9)


def test_a_shape_that_brakes_is_evaluated_exactly_and_says_it_is_not_monotone() -> None:
    """1.2 up, then 0.2 down: s overshoots to 1.2 and comes back to 1; the piecewise
    quadratic form and the grid form agree with the integral, and the peak is |a|."""
    shape = rectangles([0.0, 1.0], [1.0, 0.5], [1.2, -0.2])
    assert not shape.monotone and rectangles([0.0], [1.0], [1.0]).monotone
    t = np.linspace(0.0, 2.0, 201)
    expected = np.where(t <= 1.0, 1.2 * t, np.maximum(1.2 - 0.4 * (t - 1.0), 1.0))
    assert np.allclose(shape.values(t), expected, atol=1e-12)
    assert all(abs(shape.value(float(x)) - e) < 1e-12 for x, e in zip(t, expected, strict=True))
    assert shape.peak_acceleration() == pytest.approx(1.2)
