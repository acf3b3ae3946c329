"""Transition plans refined on the nonlinear model (eqs. 3-4), for the offline tables.

``transition_lp`` nulls the linear modes; at the limit the nonlinear model keeps what its
terms add (0.0012 deg on the industrial example at 2 m). The tables cancel that too; the
online planner does not (far below what the estimate's own error leaves), and its worker
so never imports the nonlinear model's kernels.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from gateway.physics.integrate import simulate
from gateway.physics.modal_plant import ModalPlant
from gateway.physics.model import DmpModel, FloatArray
from gateway.physics.params import CraneParams
from gateway.physics.transition_lp import TransitionPlan, TransitionProblem, solve_steps

NONLINEAR_SUBSTEPS = 4  # RK4 steps per LP step when the nonlinear model checks a plan


def nonlinear_final(
    crane: CraneParams, problem: TransitionProblem, accel: FloatArray
) -> FloatArray:
    """The state the nonlinear model (eqs. 3-4) ends in, in the rows of ``final_rows``."""
    plant, h = problem.plant, problem.dt / NONLINEAR_SUBSTEPS
    v = problem.v0 + np.r_[0.0, np.cumsum(np.repeat(accel, NONLINEAR_SUBSTEPS)) * h]
    start = plant.angles(np.asarray(problem.modal0, dtype=np.float64))
    history = simulate(DmpModel.for_lengths(crane, [plant.l1]), v, h, initial_state=start)
    modal = plant.modal_state(history.final_state[:, 0])
    return np.r_[modal[:, 0], modal[:, 1] / plant.omega]


def refine_nonlinear(
    crane: CraneParams,
    problem: TransitionProblem,
    plan: TransitionPlan,
    base: FloatArray | None = None,
    rounds: int = 3,
) -> TransitionPlan:
    """The plan's length, solved again until the nonlinear model ends at rest too.

    At the limit the nonlinear model keeps what its terms add to the linear one (0.0012 deg
    on the industrial example, 2 m); that leftover changes little with a small change of
    the accelerations, so a few rounds of "cancel what the last plan left over" (a
    constant on the LP's right-hand side) remove it. A round that finds no solution, or
    leaves more, ends the refinement with the best plan so far.
    """
    n, best = len(plan.accel), plan
    left = plant_swing(problem.plant, nonlinear_final(crane, problem, plan.accel))
    for _ in range(rounds):
        linear = problem.plant.final_rows(problem.dt * np.arange(n + 1, dtype=np.float64))
        reached = linear @ best.accel + problem.plant.free_final(
            np.asarray(problem.modal0, dtype=np.float64), problem.dt * n
        )
        # what the nonlinear terms add, cancelled by asking the linear rows for its negative
        offset = reached - nonlinear_final(crane, problem, best.accel)
        accel = solve_steps(replace(problem, final_offset=offset), n, base)
        if accel is None:
            break
        now = plant_swing(problem.plant, nonlinear_final(crane, problem, accel))
        if now >= left:
            break
        left = now
        best = TransitionPlan(problem.dt, problem.v0, accel, now, best.lps + 1)
    return best


def plant_swing(plant: ModalPlant, rows: FloatArray) -> float:
    """|mode 1| + |mode 2| of the DMP swing for a state in the rows of ``final_rows``."""
    return float(np.hypot(rows[:2], rows[2:]).sum())
