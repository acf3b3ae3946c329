"""Solve the ERL table: PSO over (l_v, t_alpha) per rope length on the nonlinear model.

For each hoist length l1 the swarm searches t_alpha in [0.1, T_max] and l_v from l1 up to
a little beyond l1 + l_h (section 3.2 of the paper; see ``search_box`` for why beyond). A particle's
fitness is ITAE (or IAE/ISE/ITSE) of theta1 + theta2 over T = 10 s after a press of the
button with the particle's two-pulse profile, integrated on the full nonlinear model;
profiles that are infeasible (Algorithm 1) or exceed the drive's a_max get the 1e10
penalty. All particles of all rope lengths form one batch, integrated by the compiled
kernel in parallel over the batch.

The landscape has a local minimum for every whole number of second-mode periods in
t_alpha, and a 50 x 50 swarm lands in a longer one now and then (measured: 1-3 of 10
rope lengths, seed-dependent). Neighbouring grid points in different minima make the
interpolated table useless in between, so one particle per swarm starts at the linear
model's answer (``linear_guess``); the PSO still decides on the nonlinear model, and
does so for the paper's relation too, so that the comparison gives the paper's method
the same help.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from gateway.physics import kernels
from gateway.physics.erl_table import ErlTable, Fitness, SecondMode
from gateway.physics.model import DmpModel, FloatArray
from gateway.physics.modes import linear_modes
from gateway.physics.params import CraneParams
from gateway.physics.pso import PENALTY, PsoSettings, minimise
from gateway.physics.two_pulse import (
    PulsePair,
    exact_pulses,
    first_pulse_end,
    mode_null_blocks,
    pair_blocks,
    paper_pulses,
)

Relation = Literal["exact", "paper"]
NEAR_MISS = 0.02  # of a second-mode period, see linear_guess
PAPER_GRID = tuple(round(0.31 + 0.11 * k, 2) for k in range(10))  # 0.31 .. 1.30, 10 points


@dataclass(frozen=True)
class ErlSolveSettings:
    relation: Relation = "exact"
    fitness: Fitness = "itae"
    second_mode: SecondMode = "pulse"
    horizon_s: float = 10.0  # at least; see fitness_horizon
    step_s: float = 0.01
    pso: PsoSettings = field(default_factory=PsoSettings)
    physics_seed: bool = True


def search_box(crane: CraneParams, l1: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Bounds (P, 2) on [t_alpha, l_v] per rope length.

    The paper bounds l_v by l1 + l_h, the distance to the DMP's centre, as if the payload
    were a point mass. A distributed payload swings like a compound pendulum, whose
    equivalent length about the hook is l_h + I^2 / l_h, and the measured first mode
    agrees: on the lab rig at l1 = 0.31 m, g / omega1^2 = 1.1710 m > l1 + l_h = 1.17 m,
    so the paper's box would pin the PSO to its edge there. The upper bound here is
    l1 + l_h + I^2 / l_h (and T_max follows it).
    """
    lh = crane.hook_to_dmp
    l_v_max = l1 + lh + crane.inertia_sq / lh
    t_max = 2.0 * np.pi * np.sqrt(l_v_max / crane.g)
    lower = np.stack([np.full_like(l1, 0.1), l1], axis=1)
    upper = np.stack([t_max, l_v_max], axis=1)
    return lower, upper


def _admissible(
    crane: CraneParams, pulses: PulsePair, starts: FloatArray, widths: FloatArray
) -> NDArray[np.bool_]:
    """Algorithm 1's feasibility, the drive's acceleration limit, and a first pulse that
    ends before the second starts (cut pulses are longer than their on-time; overlapping,
    they would add up to twice the acceleration)."""
    return (
        pulses.feasible
        & (pulses.accel * crane.v_max <= crane.a_max * (1 + 1e-12))
        & (first_pulse_end(starts, widths) <= pulses.start2 * (1 + 1e-12))
    )


def second_mode_period(
    crane: CraneParams, l1: ArrayLike, second_mode: SecondMode
) -> FloatArray | None:
    """The second mode's period each pulse is cut for (``zv``: the pulse then cancels that
    mode whatever its length, see ``two_pulse.mode_null_blocks``), or None (``pulse``: one
    rectangle per pulse, its length left to cancel the mode)."""
    if second_mode == "pulse":
        return None
    lengths = np.atleast_1d(np.asarray(l1, dtype=np.float64))
    return 2.0 * linear_modes(crane, lengths).half_periods[:, 1]


def fitness_horizon(crane: CraneParams, settings: ErlSolveSettings) -> float:
    """How long after the press a particle's fitness integrates: ``horizon_s``, or longer
    where the crane's longest transition would leave the swarm less than a first-mode
    period of the swing it leaves (long ropes: on the 3-20 m gantry of tests/profiles a
    transition lasts up to 8 s; judged over 10 s its table missed the target near 20 m by
    1.5x, over 16 s by 1.06x, over 21 s it holds). The bound on a transition is half the
    first-mode period (the pulses' spacing) plus a pulse of the drive's shortest on-time
    and one second-mode period (``mode_null_blocks``). The lab rig keeps 10 s.
    """
    modes = linear_modes(crane, np.array([crane.l1_max]))
    period1, period2 = 2.0 * np.pi / modes.omega[0]
    longest = 0.5 * period1 + crane.v_max / (2.0 * crane.a_max) + period2
    return max(settings.horizon_s, float(np.ceil(longest + period1)))


def free_swing_tail(crane: CraneParams, l1: FloatArray) -> FloatArray:
    """(P, 8) per rope length: omega1, omega2, each mode's DMP reading (theta1 + theta2 per
    unit modal coordinate) and the rows of the inverse mode-shape matrix, for the kernel's
    free swing after the transition (``kernels.pulse_pair_fitness``)."""
    modes = linear_modes(crane, l1)
    inverse = np.linalg.inv(modes.shapes)
    return np.concatenate(
        [modes.omega, modes.shapes.sum(axis=1), inverse.reshape(len(l1), 4)], axis=1
    )


def particle_fitness(
    crane: CraneParams, l1: FloatArray, settings: ErlSolveSettings
) -> tuple[Callable[[FloatArray], FloatArray], Callable[[FloatArray], NDArray[np.bool_]]]:
    """Objective (P, S, 2) -> (P, S) for rope lengths ``l1`` (P,), and its feasibility test."""
    pulses_for = exact_pulses if settings.relation == "exact" else paper_pulses
    kind = kernels.FITNESS_KINDS.index(settings.fitness)
    h = settings.step_s
    n_steps = round(fitness_horizon(crane, settings) / h)
    period2 = second_mode_period(crane, l1, settings.second_mode)
    tail = free_swing_tail(crane, l1)

    def blocks(x: FloatArray) -> tuple[PulsePair, FloatArray, FloatArray]:
        pulses = pulses_for(x[..., 1], x[..., 0], crane.g)
        per = None if period2 is None else np.broadcast_to(period2[:, None], x.shape[:-1])
        return pulses, *pair_blocks(pulses, per)

    def feasible(x: FloatArray) -> NDArray[np.bool_]:
        return _admissible(crane, *blocks(x))

    def objective(x: FloatArray) -> FloatArray:
        n_problems, n_particles, _ = x.shape
        pulses, starts, widths = blocks(x)
        ok = _admissible(crane, pulses, starts, widths)
        # Infeasible particles get the penalty; they are simulated at rest to keep the batch.
        gain = np.where(ok, pulses.accel * crane.v_max, 0.0).ravel()
        n_blocks = starts.shape[-1]
        model = DmpModel.for_lengths(crane, np.repeat(l1, n_particles))
        fit = kernels.pulse_pair_fitness(
            model.coeffs,
            np.ascontiguousarray(np.where(ok[..., None], starts, 0.0).reshape(-1, n_blocks)),
            np.ascontiguousarray(np.where(ok[..., None], widths, 0.0).reshape(-1, n_blocks)),
            gain,
            np.repeat(tail, n_particles, axis=0),
            h,
            n_steps,
            kind,
        )
        return np.where(ok, fit.reshape(n_problems, n_particles), PENALTY)

    return objective, feasible


def linear_guess(
    crane: CraneParams, l1: FloatArray, relation: Relation, second_mode: SecondMode = "pulse"
) -> FloatArray:
    """[t_alpha, l_v] (P, 2) near the *linear* model's best answer for ``relation``.

    l_v = g / omega1^2 is the single pendulum that swings like the first mode. Exact
    relation: a pulse lasting a whole number k of second-mode periods does not excite the
    second mode; k is the smallest whole number whose k periods keep v_max / (2 t_alpha)
    within a_max, except that where k - 1 periods fall short of the a_max limit by less
    than 2 % of a period, the limit itself is taken (almost as calm, and a whole second-mode
    period shorter).
    Paper relation: its residual vanishes only in the limit alpha -> pi (t_beta -> 0, one
    ramp lasting a whole equivalent period), which Algorithm 1 excludes; the guess sits 1 %
    inside.
    Cut pulses (``zv``): the cut cancels the second mode at any on-time, so the guess is
    the shortest on-time the drive allows, or, where that cut pulse ends later than a
    whole number of periods at least as long, those periods (one block: the lab rig's
    shortest ropes).
    """
    modes = linear_modes(crane, l1)
    l_v = crane.g / modes.omega1**2
    half_period_v = np.pi / modes.omega1
    if relation == "paper":
        return np.stack([0.99 * half_period_v, l_v], axis=1)
    period2 = 2.0 * np.pi / modes.omega2
    t_min = crane.v_max / (2.0 * crane.a_max)
    if second_mode == "zv":
        starts, widths = mode_null_blocks(np.full_like(l_v, t_min), period2)
        whole = np.ceil(t_min / period2 - 1e-9) * period2
        shortest = np.where(whole <= np.max(starts + widths, axis=-1), whole, t_min)
        return np.stack([np.minimum(shortest, half_period_v), l_v], axis=1)
    whole_periods = np.maximum(np.ceil(t_min / period2 - NEAR_MISS), 1.0)
    t_alpha = np.maximum(whole_periods * period2, t_min)
    return np.stack([np.minimum(t_alpha, half_period_v), l_v], axis=1)


def solve_points(
    crane: CraneParams,
    l1: FloatArray,
    settings: ErlSolveSettings,
    seeds: FloatArray | None = None,
    progress: Callable[[int], None] | None = None,
) -> tuple[FloatArray, FloatArray]:
    """PSO optimum [t_alpha, l_v] (P, 2) and its fitness (P,) at rope lengths ``l1``.

    ``seeds`` (P, K, 2) start K particles of each swarm (after the linear guess, which
    is always particle 0 when ``settings.physics_seed``): a refinement point between two
    solved neighbours starts from their optimum, so the new point lands on their branch
    of the landscape instead of wherever its own swarm settles.
    """
    for length in l1:
        crane.check_rope_length(float(length))
    lower, upper = search_box(crane, l1)
    starts = []
    if settings.physics_seed:
        starts.append(linear_guess(crane, l1, settings.relation, settings.second_mode)[:, None])
    if seeds is not None:
        starts.append(seeds)
    objective, feasible = particle_fitness(crane, l1, settings)
    result = minimise(
        objective,
        lower,
        upper,
        settings.pso,
        list(range(len(l1))),
        feasible=feasible,
        seeds=np.concatenate(starts, axis=1) if starts else None,
        progress=progress,
    )
    if np.any(result.best_fitness >= PENALTY):
        bad = [f"{x:.2f}" for x, f in zip(l1, result.best_fitness, strict=True) if f >= PENALTY]
        raise RuntimeError(f"PSO found no feasible profile at l1 = {', '.join(bad)} m")
    return result.best, result.best_fitness


def solve_table(
    crane: CraneParams,
    grid: tuple[float, ...],
    settings: ErlSolveSettings,
    progress: Callable[[int, int], None] | None = None,
) -> ErlTable:
    """The unchecked PSO table on ``grid``; progress(done, total) counts PSO iterations.

    ``gateway.planning.table_solve`` checks it between the grid points and refines it;
    this is the paper's step alone.
    """
    l1 = np.asarray(grid, dtype=np.float64)
    total = settings.pso.iterations
    best, _ = solve_points(
        crane, l1, settings, progress=None if progress is None else (lambda d: progress(d, total))
    )
    return ErlTable(
        source="pso",
        fitness=settings.fitness,
        relation=settings.relation,
        second_mode=settings.second_mode,
        l1=tuple(float(x) for x in l1),
        l_v=tuple(float(x) for x in best[:, 1]),
        t_alpha=tuple(float(x) for x in best[:, 0]),
    )


def equivalent_length_first_mode(omega1: float, g: float) -> float:
    """g / omega1^2: the single pendulum that swings like the first mode."""
    return g / (omega1 * omega1) if omega1 > 0 else math.inf
