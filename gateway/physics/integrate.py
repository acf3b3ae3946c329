"""Fixed-step RK4 over a batch, driven by trolley velocity and position samples.

The input is the trolley motion on the time grid, not acceleration samples. Within each
step the acceleration is taken as the straight line that matches the step's exact
velocity change and its exact displacement (zeroth and first moments of the true
acceleration), and RK4 samples that line at its stages. An acceleration that jumps
between grid points, as every pulse profile's does, then acts at the right moment: its
effective timing error drops from O(h) to O(h^3), which matters when the swing left
behind is to be measured to 1e-3 deg. Without positions, the step's mean acceleration is
used alone.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from gateway.physics.model import DmpModel, FloatArray


@dataclass(frozen=True)
class SwingHistory:
    """Angles on the time grid, shape (n_steps + 1, N)."""

    t: FloatArray
    theta1: FloatArray
    theta2: FloatArray
    final_state: FloatArray

    @property
    def dmp_angle(self) -> FloatArray:
        """Absolute DMP angle theta1 + theta2."""
        return self.theta1 + self.theta2


def stage_accelerations(
    velocity: FloatArray, h: float, position: FloatArray | None = None
) -> tuple[FloatArray, FloatArray]:
    """Per step: acceleration at the step's mid-point and its slope times h/2."""
    dv = np.diff(velocity, axis=0)
    mean = dv / h
    if position is None:
        return mean, np.zeros_like(mean)
    dx = np.diff(position, axis=0)
    v_avg = 0.5 * (velocity[1:] + velocity[:-1])
    # a(tau) = mean + slope (tau - h/2); first moment: slope h^3/12 = h (v0+v1)/2 - dx
    half_spread = 6.0 * (h * v_avg - dx) / (h * h)
    return mean, half_spread


def simulate(
    model: DmpModel,
    velocity: FloatArray,
    h: float,
    initial_state: FloatArray | None = None,
    position: FloatArray | None = None,
) -> SwingHistory:
    """Integrate the batch through the trolley motion samples (shape (n+1,) or (n+1, N)).

    A 1-D velocity (and position) drives every column alike; a 2-D one gives each column
    its own profile.
    """
    v = np.asarray(velocity, dtype=np.float64)
    mid, spread = stage_accelerations(v, h, position)
    shape = (mid.shape[0], model.size)
    mid = np.ascontiguousarray(np.broadcast_to(mid.reshape(mid.shape[0], -1), shape))
    spread = np.ascontiguousarray(np.broadcast_to(spread.reshape(shape[0], -1), shape))
    state = (
        np.zeros((4, model.size))
        if initial_state is None
        else np.array(initial_state, dtype=np.float64).reshape(4, model.size)
    )
    theta1 = np.empty((shape[0] + 1, model.size))
    theta2 = np.empty((shape[0] + 1, model.size))
    from gateway.physics import kernels  # numba (40 MB): only where a model is integrated

    kernels.rk4_batch(model.coeffs, mid, spread, h, state, theta1, theta2)
    return SwingHistory(
        t=np.arange(shape[0] + 1) * h, theta1=theta1, theta2=theta2, final_state=state
    )
