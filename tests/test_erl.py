"""PSO and the ERL table: reproducible, physically sensible, refuses what it cannot know."""

from __future__ import annotations

import numpy as np
import pytest

from gateway.physics.erl_solve import ErlSolveSettings, search_box, solve_table
from gateway.physics.erl_table import ErlTable, RopeLengthOutOfRange, paper_table
from gateway.physics.modes import linear_modes
from gateway.physics.params import CraneParams
from gateway.physics.pso import PsoSettings, constriction_factor, minimise

CRANE = CraneParams(
    l_h=0.86, l_p=0.48, m1=0.4, m2=5.5, l1_min=0.31, l1_max=1.30, v_max=0.176, a_max=0.15
)
GRID = (0.9, 1.0, 1.1)


@pytest.fixture(scope="module")
def solved() -> ErlTable:
    return solve_table(CRANE, GRID, ErlSolveSettings())


def test_constriction_factor_is_clerc_kennedys() -> None:
    assert constriction_factor(4.1) == pytest.approx(0.72984, abs=1e-5)
    with pytest.raises(ValueError):
        constriction_factor(4.0)


def test_pso_finds_the_minimum_of_a_known_bowl() -> None:
    target = np.array([[0.3, -0.2], [1.5, 2.0]])

    def bowl(x: np.ndarray) -> np.ndarray:
        return np.sum((x - target[:, None, :]) ** 2, axis=-1)

    result = minimise(bowl, np.full((2, 2), -3.0), np.full((2, 2), 3.0), PsoSettings(), [0, 1])
    assert result.best == pytest.approx(target, abs=2e-3)  # box is 6 wide; 50 iterations
    assert np.all(np.diff(result.history, axis=0) <= 0)  # best-so-far never worsens


@pytest.mark.slow
def test_erl_at_one_metre_lands_on_the_first_mode_equivalent_length(solved) -> None:
    table = solved
    point = table.lookup(1.0)
    assert point.l_v == pytest.approx(1.84, abs=0.01)  # the paper's PSO answer
    first_mode = CRANE.g / linear_modes(CRANE, [1.0]).omega1[0] ** 2
    assert point.l_v == pytest.approx(first_mode, rel=2e-3)
    # t_alpha is a whole number of second-mode periods (it then leaves mode 2 alone)
    period2 = 2 * np.pi / linear_modes(CRANE, [1.0]).omega2[0]
    assert point.t_alpha / period2 == pytest.approx(round(point.t_alpha / period2), abs=0.02)


@pytest.mark.slow
def test_pso_is_reproducible_with_a_seed(solved) -> None:
    table = solved
    assert solve_table(CRANE, GRID, ErlSolveSettings()) == table
    other = solve_table(CRANE, GRID, ErlSolveSettings(pso=PsoSettings(seed=99)))
    assert other != table  # another random stream: another path to (nearly) the same optimum
    assert other.l_v == pytest.approx(table.l_v, abs=0.01)


@pytest.mark.slow
def test_solution_respects_the_drive_limit_and_the_search_box(solved) -> None:
    table = solved
    lower, upper = search_box(CRANE, np.array(GRID))
    for i, (l_v, t_alpha) in enumerate(zip(table.l_v, table.t_alpha, strict=True)):
        assert lower[i, 1] <= l_v <= upper[i, 1]
        assert CRANE.v_max / (2 * t_alpha) <= CRANE.a_max + 1e-12


def test_lookup_interpolates_and_refuses_to_extrapolate() -> None:
    table = ErlTable(l1=(0.5, 1.0), l_v=(1.0, 2.0), t_alpha=(0.6, 0.8))
    assert table.lookup(0.75).l_v == pytest.approx(1.5)
    for bad in (0.49, 1.01, float("nan")):
        with pytest.raises(RopeLengthOutOfRange, match="outside the ERL table"):
            table.lookup(bad)


def test_table_validation_rejects_broken_tables() -> None:
    with pytest.raises(ValueError, match="strictly increasing"):
        ErlTable(l1=(1.0, 0.5), l_v=(1.0, 2.0), t_alpha=(0.6, 0.8))
    with pytest.raises(ValueError, match="same length"):
        ErlTable(l1=(0.5, 1.0), l_v=(1.0,) * 3, t_alpha=(0.6, 0.8))


def test_paper_polynomial_is_available_for_comparison() -> None:
    point = paper_table().lookup(1.0)
    assert point.l_v == pytest.approx(1.8429, abs=1e-3)  # eq. (13) at l1 = 1 m
    assert paper_table().range == pytest.approx((0.31, 1.30))


@pytest.mark.parametrize("fitness", ["itae", "iae", "ise", "itse"])
def test_fused_pso_kernel_equals_simulation_plus_fitness_functions(fitness: str) -> None:
    """The PSO's fused kernel and the general integrator + fitness.py agree: to the
    square of what the pulses leave swinging (the kernel carries the free swing after the
    transition on the linear modes; these particles leave tenths of a degree)."""
    from gateway.physics.erl_solve import particle_fitness
    from gateway.physics.fitness import FITNESS
    from gateway.physics.integrate import simulate
    from gateway.physics.model import DmpModel
    from gateway.physics.two_pulse import exact_pulses, pulse_motion

    settings = ErlSolveSettings(fitness=fitness)
    l1 = np.array([0.4, 1.2])
    x = np.array([[[0.7, 1.3]], [[0.9, 2.05]]])
    objective, _ = particle_fitness(CRANE, l1, settings)
    h = settings.step_s
    t = np.arange(round(settings.horizon_s / h) + 1) * h
    v, pos = pulse_motion(t, exact_pulses(x[:, 0, 1], x[:, 0, 0], CRANE.g), CRANE.v_max)
    swing = simulate(DmpModel.for_lengths(CRANE, l1), v, h, position=pos)
    reference = FITNESS[fitness](swing.t, swing.dmp_angle, h)
    assert objective(x)[:, 0] == pytest.approx(reference, rel=1e-5)


def _left_in_mode(starts: np.ndarray, widths: np.ndarray, omega: float) -> float:
    """|integral of exp(-i omega t)| over the blocks: what a unit-acceleration pulse leaves
    in an undamped mode of frequency omega (its velocity amplitude), in closed form."""
    ends = starts + widths
    return float(abs(np.sum(np.exp(-1j * omega * ends) - np.exp(-1j * omega * starts)) / omega))


@pytest.mark.parametrize("on_over_period", [0.3, 0.8, 1.0, 1.158, 1.7, 2.0, 3.4])
def test_a_cut_pulse_is_on_for_its_on_time_and_leaves_the_mode_at_rest(
    on_over_period: float,
) -> None:
    """The cut of `zv` tables: disjoint blocks at one acceleration, as long on in total as
    the pulse, nothing left in the mode; no longer than the ZV halves (T/2 + on/2, where
    they do not overlap) nor than the next whole number of periods."""
    from gateway.physics.two_pulse import mode_null_blocks

    period = 1.3
    on = on_over_period * period
    starts, widths = mode_null_blocks(on, period)
    used = widths > 0
    starts, widths = starts[used], widths[used]
    assert widths.sum() == pytest.approx(on, rel=1e-12)
    assert np.all(starts[1:] >= starts[:-1] + widths[:-1] - 1e-12)  # in order, disjoint
    assert _left_in_mode(starts, widths, 2 * np.pi / period) <= 1e-12 * on
    length = float(np.max(starts + widths))
    assert length <= np.ceil(on_over_period - 1e-9) * period + 1e-12
    if on <= period:
        assert length == pytest.approx(0.5 * (period + on), rel=1e-12)
    else:  # shorter than halves that do not overlap, an odd number of half periods apart
        apart = (2 * np.ceil((on / period - 1) / 2) + 1) * period / 2
        assert apart >= on / 2 and length < apart + 0.5 * on


def test_the_fused_kernel_drives_cut_pulses_as_the_shaper_builds_them() -> None:
    """Particles of a `zv` solve: the kernel's fitness equals simulate() + fitness.py on
    the TransitionShape of the same cut pulses (industrial example, 2 and 5 m)."""
    from gateway.physics.erl_solve import fitness_horizon, particle_fitness
    from gateway.physics.fitness import FITNESS
    from gateway.physics.integrate import simulate
    from gateway.physics.model import DmpModel
    from gateway.profiles import load_profile
    from gateway.shaping.methods import _pair_shape

    crane = load_profile("plc_profiles/industrial-example-modbus.toml").crane
    settings = ErlSolveSettings(second_mode="zv")
    l1 = np.array([2.0, 5.0])
    x = np.array([[[1.334, 5.9]], [[1.5, 8.7]]])
    objective, _ = particle_fitness(crane, l1, settings)
    h = settings.step_s
    t = np.arange(round(fitness_horizon(crane, settings) / h) + 1) * h
    period2 = 2 * linear_modes(crane, l1).half_periods[:, 1]
    from gateway.physics.two_pulse import exact_pulses

    shapes = [
        _pair_shape(exact_pulses(x[j, 0, 1], x[j, 0, 0], crane.g), float(period2[j]))
        for j in range(2)
    ]
    v = np.stack([crane.v_max * s.values(t) for s in shapes], 1)
    pos = np.stack([crane.v_max * s.displacements(t) for s in shapes], 1)
    swing = simulate(DmpModel.for_lengths(crane, l1), v, h, position=pos)
    assert max(s.peak_acceleration() * crane.v_max for s in shapes) == pytest.approx(
        crane.v_max / (2 * 1.334)
    )
    reference = FITNESS["itae"](swing.t, swing.dmp_angle, h)
    assert objective(x)[:, 0] == pytest.approx(reference, rel=1e-5)


def test_cut_pulse_erl_is_within_a_tenth_of_the_two_mode_limit_on_the_industrial_example() -> None:
    """The shipped industrial table (cut pulses): at 2 / 5 / 8 m the transition reaches
    the drive's a_max, never brakes, takes at most 1.10x the two-mode minimum time (the
    transition LP, braking allowed) and leaves what its table's check promised."""
    from gateway.physics.modal_plant import ModalPlant
    from gateway.physics.transition_lp import TransitionProblem, shortest
    from gateway.planning.residual_check import step_residuals
    from gateway.profiles import load_profile
    from gateway.shaping.methods import ErlShaper

    profile = load_profile("plc_profiles/industrial-example-modbus.toml")
    crane, table = profile.crane, profile.erl
    assert table is not None and table.second_mode == "zv" and table.provenance is not None
    shaper = ErlShaper(crane, table, "exact")
    lengths = np.array([2.0, 5.0, 8.0])
    for l1 in lengths:
        shape = shaper.transition(float(l1))
        assert shape.monotone
        assert shape.peak_acceleration() * crane.v_max == pytest.approx(crane.a_max, rel=1e-3)
        problem = TransitionProblem(
            ModalPlant.at(crane, float(l1)),
            0.01,
            crane.a_max,
            0.0,
            crane.v_max,
            0.0,
            crane.v_max,
            np.zeros((2, 2)),
        )
        assert shape.duration <= 1.10 * shortest(problem, 2000).duration_s
    residuals = step_residuals(crane, shaper, lengths)
    assert residuals.ratio.max() <= table.provenance.check.target_ratio


def test_near_its_optimum_the_kernel_is_the_nonlinear_model_to_rounding() -> None:
    """What the swarm compares at the end: the shipped industrial table's own answer at
    5 m leaves a thousandth of a degree, so the free swing's linear tail is exact to far
    below what separates two particles (same check as above, 1e-9)."""
    from gateway.physics.erl_solve import fitness_horizon, particle_fitness
    from gateway.physics.fitness import FITNESS
    from gateway.physics.integrate import simulate
    from gateway.physics.model import DmpModel
    from gateway.physics.two_pulse import exact_pulses
    from gateway.profiles import load_profile
    from gateway.shaping.methods import _pair_shape

    profile = load_profile("plc_profiles/industrial-example-modbus.toml")
    crane, table = profile.crane, profile.erl
    assert table is not None
    point = table.lookup(5.0)
    settings = ErlSolveSettings(second_mode="zv")
    objective, _ = particle_fitness(crane, np.array([5.0]), settings)
    h = settings.step_s
    t = np.arange(round(fitness_horizon(crane, settings) / h) + 1) * h
    period2 = 2 * float(linear_modes(crane, [5.0]).half_periods[0, 1])  # as the solve has it
    shape = _pair_shape(exact_pulses(point.l_v, point.t_alpha, crane.g), period2)
    v = crane.v_max * shape.values(t)[:, None]
    pos = crane.v_max * shape.displacements(t)[:, None]
    swing = simulate(DmpModel.for_lengths(crane, [5.0]), v, h, position=pos)
    reference = FITNESS["itae"](swing.t, swing.dmp_angle, h)
    x = np.array([[[point.t_alpha, point.l_v]]])
    assert objective(x)[:, 0] == pytest.approx(reference, rel=1e-9)
