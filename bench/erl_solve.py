"""ERL table solve time, against a plain per-particle scalar RK4 measured in the same run.

The solve: 10 rope lengths (the paper's grid), 50 particles x 50 iterations, ITAE over
T = 10 s on the nonlinear model, RK4 at 10 ms; 51 swarm evaluations of 500 particles.
The baseline integrates the same particles with the same stage accelerations in plain
Python floats over the whole 10 s, one particle at a time; it is timed on a sample of
particles and scaled to the full solve's particle count (the cost per particle is the same
for every particle). The kernel carries the free swing after the transition on the
linear modes, so its fitness differs from the baseline's by the square of what a particle
leaves swinging (the sample's random particles leave tenths of a degree); the agreement
is printed.

Then the whole `erl solve` of payload 0's `erl` table as a user runs it, PSO plus the
check between the grid points plus any refinement, on five cranes over their own ranges:
the lab rig, the industrial example, the warehouse crane, and the mill crane and gantry
of tests/profiles, with the time by stage (PSO, refinement swarms, checks) and the work
(million particle-steps of the fitness horizon). The baseline in the same run is the
same solve with whole pulses tried before cut ones (the previous order).

Targets (docs/DESIGN.md section 8): PSO solve under 5 s and at least 50x faster than the
baseline; solve plus check within 10 s per table on every crane, the checked residual
<= 1.5e-4 of the unshaped step's everywhere (a press and its release: 3e-4).

    python bench/erl_solve.py [--sample 40] [--checked-only]
"""

from __future__ import annotations

import argparse
import math
import os
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any

import numpy as np

from gateway.physics.erl_solve import (
    PAPER_GRID,
    ErlSolveSettings,
    fitness_horizon,
    particle_fitness,
    solve_table,
)
from gateway.physics.erl_table import ErlTable, SecondMode
from gateway.physics.integrate import stage_accelerations
from gateway.physics.params import CraneParams
from gateway.physics.two_pulse import exact_pulses, pulse_motion
from gateway.planning import table_solve
from gateway.planning.solve_tables import crane_grid
from gateway.planning.table_solve import TableSolveSettings, solve_checked_table
from gateway.profiles import load_profile

CHECKED_CRANES = (
    "plc_profiles/lab-rig-modbus.toml",
    "plc_profiles/industrial-example-modbus.toml",
    "tests/profiles/warehouse-foreign-modbus.toml",
    "tests/profiles/mill-crane-modbus.toml",
    "tests/profiles/gantry-modbus.toml",
)
STAGES = {"solve_table": "pso", "solve_points": "refine", "step_residuals": "check"}
CHECKED_TARGET_S = 10.0


def scalar_itae(crane: CraneParams, l1: float, mid, spread, h: float) -> float:
    """ITAE of theta1 + theta2 for one particle: textbook RK4 on Python floats."""
    r, lh, g, i2 = crane.mass_ratio, crane.hook_to_dmp, crane.g, crane.inertia_sq

    def rates(t1, t2, w1, w2, a):
        s1, c1, s2, c2 = math.sin(t1), math.cos(t1), math.sin(t2), math.cos(t2)
        s12, c12 = math.sin(t1 + t2), math.cos(t1 + t2)
        m11 = l1 * l1 * (1 + r) + r * (i2 + lh * lh) + 2 * r * lh * l1 * c2
        m12 = r * (i2 + lh * lh) + r * lh * l1 * c2
        m21 = i2 + lh * lh + lh * l1 * c2
        m22 = i2 + lh * lh
        rhs1 = (
            ((1 + r) * l1 * c1 + r * lh * c12) * a
            + r * lh * l1 * s2 * w2 * (w2 + 2 * w1)
            - (1 + r) * g * l1 * s1
            - r * g * lh * s12
        )
        rhs2 = lh * c12 * a - lh * l1 * s2 * w1 * w1 - g * lh * s12
        det = m11 * m22 - m12 * m21
        return (m22 * rhs1 - m12 * rhs2) / det, (m11 * rhs2 - m21 * rhs1) / det

    t1 = t2 = w1 = w2 = 0.0
    total = 0.0
    for k in range(len(mid)):
        am, a0, a1 = mid[k], mid[k] - spread[k], mid[k] + spread[k]
        p1, q1 = rates(t1, t2, w1, w2, a0)
        p2, q2 = rates(t1 + h / 2 * w1, t2 + h / 2 * w2, w1 + h / 2 * p1, w2 + h / 2 * q1, am)
        w1b, w2b = w1 + h / 2 * p1, w2 + h / 2 * q1
        w1c, w2c = w1 + h / 2 * p2, w2 + h / 2 * q2
        p3, q3 = rates(t1 + h / 2 * w1b, t2 + h / 2 * w2b, w1c, w2c, am)
        w1d, w2d = w1 + h * p3, w2 + h * q3
        p4, q4 = rates(t1 + h * w1c, t2 + h * w2c, w1d, w2d, a1)
        t1 += h / 6 * (w1 + 2 * (w1b + w1c) + w1d)
        t2 += h / 6 * (w2 + 2 * (w2b + w2c) + w2d)
        w1 += h / 6 * (p1 + 2 * (p2 + p3) + p4)
        w2 += h / 6 * (q1 + 2 * (q2 + q3) + q4)
        weight = 0.5 if k == len(mid) - 1 else 1.0
        total += weight * (k + 1) * h * abs(t1 + t2) * h
    return total


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--profile", default="plc_profiles/lab-rig-modbus.toml")
    parser.add_argument("--sample", type=int, default=40, help="particles for the baseline")
    parser.add_argument(
        "--checked-only", action="store_true", help="only the solve + check of every crane"
    )
    args = parser.parse_args()
    if args.checked_only:
        return 0 if checked_solves() else 1
    crane = load_profile(args.profile).crane
    settings = ErlSolveSettings()

    started = time.perf_counter()
    solve_table(crane, PAPER_GRID, settings)  # first call: loads or compiles the kernel
    first = time.perf_counter() - started
    runs = []
    for _ in range(3):
        started = time.perf_counter()
        table = solve_table(crane, PAPER_GRID, settings)
        runs.append(time.perf_counter() - started)
    solve_s = min(runs)
    evaluations = (settings.pso.iterations + 1) * settings.pso.particles * len(PAPER_GRID)

    rng = np.random.default_rng(1)
    l1 = rng.choice(PAPER_GRID, args.sample)
    t_alpha = rng.uniform(0.6, 1.0, args.sample)
    l_v = l1 + rng.uniform(0.7, 0.9, args.sample)
    h = settings.step_s
    t = np.arange(round(settings.horizon_s / h) + 1) * h
    velocity, position = pulse_motion(t, exact_pulses(l_v, t_alpha, crane.g), crane.v_max)
    mid, spread = stage_accelerations(velocity, h, position)
    started = time.perf_counter()
    scalar = [
        scalar_itae(crane, float(l1[j]), mid[:, j].tolist(), spread[:, j].tolist(), h)
        for j in range(args.sample)
    ]
    per_particle = (time.perf_counter() - started) / args.sample
    objective, _ = particle_fitness(crane, l1, settings)
    x = np.stack([t_alpha, l_v], axis=1)[:, None, :]
    kernel = objective(x)[:, 0]
    agreement = float(np.max(np.abs(kernel - np.array(scalar)) / np.abs(kernel)))
    baseline_s = per_particle * evaluations
    speedup = baseline_s / solve_s

    print(
        f"ERL table solve: {len(PAPER_GRID)} rope lengths, {settings.pso.particles} particles x "
        f"{settings.pso.iterations} iterations, T = {settings.horizon_s:g} s, h = {h * 1e3:g} ms"
    )
    print(f"{evaluations} particle simulations of {len(t) - 1} RK4 steps each\n")
    print(f"{'implementation':<44} {'solve s':>9} {'us/particle-step':>17} {'speed-up':>9}")
    print(
        f"{'plain scalar RK4, one particle at a time':<44} {baseline_s:>9.1f} "
        f"{per_particle / (len(t) - 1) * 1e6:>17.3f} {1.0:>9.1f}"
    )
    print(
        f"{'compiled batch kernel (best of 3)':<44} {solve_s:>9.2f} "
        f"{solve_s / evaluations / (len(t) - 1) * 1e6:>17.3f} {speedup:>9.1f}"
    )
    print(f"{'  first call of the process (kernel load)':<44} {first:>9.2f}")
    print(
        f"\nbaseline timed on {args.sample} particles, scaled x{evaluations / args.sample:.0f}; "
        f"its ITAE agrees with the kernel's to {agreement:.1e} (relative)"
    )
    met = solve_s < 5.0 and speedup >= 50
    print(
        f"target: solve < 5 s and >= 50x: {'MET' if met else 'NOT MET'} "
        f"({solve_s:.2f} s, {speedup:.0f}x)"
    )
    print(f"l_v at l1 = 0.97 / 1.08 m: {table.l_v[6]:.4f} / {table.l_v[7]:.4f} m")
    return 0 if (met and checked_solves()) else 1


@dataclass
class SolveTimes:
    """Where one checked solve spent its time (wall clock, s)."""

    pso: float = 0.0
    refine: float = 0.0
    check: float = 0.0
    particle_steps: int = 0


@contextmanager
def timed_stages(times: SolveTimes) -> Iterator[None]:
    """Time ``table_solve``'s three stages by wrapping the functions it calls."""
    originals = {name: getattr(table_solve, name) for name in STAGES}

    def wrap(name: str, stage: str) -> Callable[..., Any]:
        def timed(*args: Any, **kwargs: Any) -> Any:
            started = time.perf_counter()
            try:
                return originals[name](*args, **kwargs)
            finally:
                setattr(times, stage, getattr(times, stage) + time.perf_counter() - started)
                if stage != "check":
                    settings = args[2]
                    n_steps = round(fitness_horizon(args[0], settings) / settings.step_s)
                    lengths = len(args[1])
                    swarm = settings.pso.particles * (settings.pso.iterations + 1)
                    times.particle_steps += lengths * swarm * n_steps

        return timed

    for name, stage in STAGES.items():
        setattr(table_solve, name, wrap(name, stage))
    try:
        yield
    finally:
        for name, original in originals.items():
            setattr(table_solve, name, original)


def one_solve(
    crane: CraneParams, second_modes: tuple[SecondMode, ...]
) -> tuple[float, SolveTimes, ErlTable]:
    times = SolveTimes()
    with timed_stages(times):
        started = time.perf_counter()
        table = solve_checked_table(
            crane, 0, crane_grid(crane, None), TableSolveSettings(), second_modes=second_modes
        )
        elapsed = time.perf_counter() - started
    return elapsed, times, table


def checked_solves() -> bool:
    """`erl solve` of payload 0's `erl` table, with its check, on each crane over its range;
    the baseline is the same solve with whole pulses tried first (the previous default)."""
    print(
        f"\n{'solve + check (`erl`, payload 0)':<34} {'total s':>8} {'PSO s':>6} {'refine':>6} "
        f"{'check':>6} {'M steps':>8} {'points':>6} {'cut':>4} {'ratio':>9}  "
        f"{'baseline s':>10} {'points':>6} {'cut':>4}"
    )
    all_met = True
    for path in CHECKED_CRANES:
        profile = load_profile(path)
        crane = profile.crane
        elapsed, times, table = one_solve(crane, ("zv", "pulse"))
        base_s, _, base = one_solve(crane, ("pulse", "zv"))
        assert table.provenance is not None
        check = table.provenance.check
        met = elapsed <= CHECKED_TARGET_S and check.worst_ratio <= check.target_ratio
        all_met &= met
        label = f"{profile.name.removesuffix('-modbus')} [{crane.l1_min:g}, {crane.l1_max:g}] m"
        print(
            f"{label:<34} {elapsed:>8.2f} {times.pso:>6.2f} {times.refine:>6.2f} "
            f"{times.check:>6.2f} {times.particle_steps / 1e6:>8.1f} {len(table.l1):>6} "
            f"{table.second_mode == 'zv'!s:>4} {check.worst_ratio:>9.2e}  {base_s:>10.2f} "
            f"{len(base.l1):>6} {base.second_mode == 'zv'!s:>4}  {'MET' if met else 'NOT MET'}"
        )
    print(
        f"target: solve + check <= {CHECKED_TARGET_S:g} s per table, worst ratio <= "
        f"{TableSolveSettings().step_ratio:.1e} (each step) on every crane; load average "
        f"{os.getloadavg()[0]:.1f} at the end"
    )
    return all_met


if __name__ == "__main__":
    raise SystemExit(main())
