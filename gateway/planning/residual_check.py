"""The residual a shaper leaves after one full velocity step, on the nonlinear model.

This is the check a table must pass between its grid points: the PSO only ever saw the
grid points, and interpolating between two optima on different branches of its landscape
leaves tenths of a degree (measured on a 2-8 m crane). The measure is the one of the
paper's tables (docs/DESIGN.md section 4.7): max |theta1 + theta2| over the 10 s after the
velocity stops changing, for a 0 -> v_max step with an ideal drive. It is compared to the
residual of the unshaped step at the same rope length, so one target ratio serves cranes
of any size (3e-4 is 0.001 deg on the lab rig).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from gateway.physics.fitness import window_max_abs
from gateway.physics.integrate import simulate
from gateway.physics.model import DmpModel, FloatArray
from gateway.physics.params import CraneParams
from gateway.shaping.methods import NoShaper, Shaper
from gateway.shaping.shape import TransitionShape

CHECK_STEP_S = 0.002  # RK4 with in-step linear acceleration: pulse edges to O(h^3)
WINDOW_S = 10.0
TARGET_RATIO = 3e-4


@dataclass(frozen=True)
class StepResiduals:
    """Residual DMP swing (rad) after a v_max step, shaped and unshaped, per rope length."""

    l1: FloatArray
    shaped: FloatArray
    unshaped: FloatArray

    @property
    def ratio(self) -> FloatArray:
        return self.shaped / self.unshaped

    def worst(self) -> int:
        return int(np.argmax(self.ratio))


def dense_lengths(grid: FloatArray, between: int) -> FloatArray:
    """The grid points and ``between`` evenly spaced points inside every interval."""
    fractions = np.arange(1, between + 1) / (between + 1)
    inner = grid[:-1, None] + np.diff(grid)[:, None] * fractions[None, :]
    return np.sort(np.concatenate([grid, inner.ravel()]))


def _step_swing(crane: CraneParams, shaper: Shaper, lengths: FloatArray) -> FloatArray:
    """Residual per rope length; inf where the shaper cannot plan the step at all (an
    interpolated point outside the relation's feasible set, say)."""
    shapes: list[TransitionShape | None] = []
    for l1 in lengths:
        try:
            shapes.append(shaper.transition(float(l1)))
        except ValueError:
            shapes.append(None)
    ends = np.array([0.0 if shape is None else shape.duration for shape in shapes])
    n = int(np.ceil((ends.max() + WINDOW_S) / CHECK_STEP_S)) + 1
    t = np.arange(n, dtype=np.float64) * CHECK_STEP_S
    velocity = np.zeros((n, len(lengths)))
    position = np.zeros((n, len(lengths)))
    for j, shape in enumerate(shapes):
        if shape is not None:
            velocity[:, j] = crane.v_max * shape.values(t)
            position[:, j] = crane.v_max * shape.displacements(t)
    model = DmpModel.for_lengths(crane, lengths)
    dmp = simulate(model, velocity, CHECK_STEP_S, position=position).dmp_angle
    return np.array(
        [
            np.inf if shape is None else window_max_abs(t, dmp[:, j], end, WINDOW_S)
            for j, (shape, end) in enumerate(zip(shapes, ends, strict=True))
        ],
        dtype=np.float64,
    )


def step_residuals(
    crane: CraneParams,
    shaper: Shaper,
    lengths: FloatArray,
    unshaped: dict[float, float] | None = None,
) -> StepResiduals:
    """Shaped and unshaped residuals at ``lengths``, integrated in one batch each.

    ``unshaped`` (rope length -> residual, rad) keeps the unshaped step's residuals between
    calls for one crane: it does not depend on the table, and a refinement round checks
    mostly the lengths the previous round did.
    """
    lengths = np.asarray(lengths, dtype=np.float64)
    known = {} if unshaped is None else unshaped
    missing = np.array([x for x in lengths if float(x) not in known])
    if len(missing):
        swing = _step_swing(crane, NoShaper(crane), missing)
        known.update(zip(missing.tolist(), swing.tolist(), strict=True))
    return StepResiduals(
        l1=lengths,
        shaped=_step_swing(crane, shaper, lengths),
        unshaped=np.array([known[float(x)] for x in lengths]),
    )
