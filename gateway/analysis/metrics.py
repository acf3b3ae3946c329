"""Measure a press-hold-release move on the nonlinear model, as the paper's tables do.

Definitions (docs/DESIGN.md section 4.7): residual swing = max |theta1 + theta2| (DMP) or
|theta1| (hook) from the moment the velocity stops changing, over the next 10 s; max swing
over the whole run; transition time = first to last change of velocity in one
acceleration or deceleration.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from pydantic import BaseModel

from gateway.physics.fitness import window_max_abs
from gateway.physics.integrate import simulate
from gateway.physics.model import DmpModel
from gateway.physics.params import CraneParams
from gateway.shaping.methods import Shaper
from gateway.shaping.plan import Plan, press_hold_release

RESIDUAL_WINDOW_S = 10.0
SIM_STEP_S = 0.001


class MoveMetrics(BaseModel):
    """One method's press-hold-release cycle at one rope length (angles in degrees)."""

    method: str
    l1: float
    transition_s: float
    operation_s: float
    max_accel: float
    displacement_m: float
    max_dmp_deg: float
    max_hook_deg: float
    cruise_residual_dmp_deg: float
    residual_dmp_deg: float
    residual_hook_deg: float


@dataclass(frozen=True)
class SimulatedMove:
    """The plan and the swing it causes, for plotting."""

    plan: Plan
    theta1: np.ndarray
    dmp: np.ndarray


def plan_cycle(shaper: Shaper, crane: CraneParams, l1: float, cruise_s: float) -> Plan:
    """Press, cruise ``cruise_s`` at v_max, release; run 10 s past the end of the stop."""
    accel_time = shaper.transition(l1).duration
    hold = accel_time + cruise_s
    horizon = hold + shaper.transition(l1).duration + RESIDUAL_WINDOW_S
    return press_hold_release(shaper, l1, crane.v_max, hold, SIM_STEP_S, t_end=horizon)


def simulate_moves(
    crane: CraneParams, plans: list[Plan], lengths: list[float]
) -> list[SimulatedMove]:
    """Integrate every plan (each at its own rope length) in one batch."""
    n = max(len(p.t) for p in plans)
    velocity = np.zeros((n, len(plans)))
    position = np.zeros((n, len(plans)))
    for j, plan in enumerate(plans):
        m = len(plan.t)
        velocity[:m, j] = plan.v
        position[:m, j] = plan.x
        position[m:, j] = plan.x[-1] + plan.v[-1] * SIM_STEP_S * np.arange(1, n - m + 1)
        velocity[m:, j] = plan.v[-1]
    swing = simulate(DmpModel.for_lengths(crane, lengths), velocity, SIM_STEP_S, position=position)
    return [
        SimulatedMove(plan, swing.theta1[: len(plan.t), j], swing.dmp_angle[: len(plan.t), j])
        for j, plan in enumerate(plans)
    ]


def measure(shaper: Shaper, crane: CraneParams, l1: float, move: SimulatedMove) -> MoveMetrics:
    """The paper's figures for one simulated cycle (max_accel is inf for an unshaped step)."""
    plan = move.plan
    (acc_start, acc_end), (dec_start, dec_end) = plan.transitions[0], plan.transitions[-1]
    cruise = dec_start - acc_end
    deg = np.degrees
    return MoveMetrics(
        method=shaper.name,
        l1=l1,
        transition_s=acc_end - acc_start,
        operation_s=dec_end,
        max_accel=shaper.transition(l1).peak_acceleration() * crane.v_max,
        displacement_m=float(plan.x[-1]),
        max_dmp_deg=float(deg(np.abs(move.dmp).max())),
        max_hook_deg=float(deg(np.abs(move.theta1).max())),
        cruise_residual_dmp_deg=float(deg(window_max_abs(plan.t, move.dmp, acc_end, cruise))),
        residual_dmp_deg=float(deg(window_max_abs(plan.t, move.dmp, dec_end, RESIDUAL_WINDOW_S))),
        residual_hook_deg=float(
            deg(window_max_abs(plan.t, move.theta1, dec_end, RESIDUAL_WINDOW_S))
        ),
    )
