"""The two linear modes of one crane at one rope length, as oscillators driven by the trolley.

Linearised, M q'' + K q = B a (q = [theta1, theta2], a the trolley's acceleration; +B
matches the nonlinear model). With S the mode shapes (columns, in [theta1, theta2]) and
q = S eta, each modal coordinate is one undamped oscillator eta_j'' + omega_j^2 eta_j =
beta_j a, beta = S^-1 M^-1 B. The hook angle, the payload's angle and the DMP's swing are
fixed sums of the modal coordinates.

The sway observer propagates these oscillators from the motion the trolley made, and the
transition LP (``transition_lp``) cancels their state: both read one object, so the
estimate and the plan that acts on it share their modal basis and sign.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from gateway.physics.model import DmpModel, FloatArray
from gateway.physics.modes import linear_matrices
from gateway.physics.params import CraneParams


@dataclass(frozen=True)
class ModalPlant:
    """omega (2,) rad/s ascending, shapes (2, 2) columns = modes in [theta1, theta2],
    beta (2,) the modal input gains (rad per m/s^2 times omega^2)."""

    l1: float
    omega: FloatArray
    shapes: FloatArray
    beta: FloatArray

    @classmethod
    def at(cls, crane: CraneParams, l1: float) -> ModalPlant:
        mass, stiffness, inputs = (m[0] for m in linear_matrices(DmpModel.for_lengths(crane, [l1])))
        eigvals, eigvecs = np.linalg.eig(np.linalg.solve(mass, stiffness))
        order = np.argsort(eigvals.real)
        omega = np.sqrt(eigvals.real[order])
        shapes = eigvecs.real[:, order]
        # Scale each mode so that its DMP reading (theta1 + theta2) is +1 per unit eta:
        # a modal coordinate is then the DMP swing that mode contributes, in radians.
        dmp = shapes.sum(axis=0)
        if np.any(np.abs(dmp) < 1e-9 * np.abs(shapes).max(axis=0)):
            raise ValueError(f"a mode at l1 = {l1} m does not move the payload: degenerate crane")
        shapes = shapes / dmp
        beta = np.linalg.solve(shapes, np.linalg.solve(mass, inputs))
        return cls(float(l1), omega, shapes, beta)

    def modal_state(self, angles: FloatArray) -> FloatArray:
        """[theta1, theta2, dtheta1, dtheta2] -> modal state (2, 2): rows mode, [eta, eta']."""
        eta = np.linalg.solve(self.shapes, np.asarray(angles[:2], dtype=np.float64))
        deta = np.linalg.solve(self.shapes, np.asarray(angles[2:4], dtype=np.float64))
        return np.stack([eta, deta], axis=1)

    def angles(self, modal: FloatArray) -> FloatArray:
        """Modal state (2, 2) -> [theta1, theta2, dtheta1, dtheta2] (rad, rad/s)."""
        return np.concatenate([self.shapes @ modal[:, 0], self.shapes @ modal[:, 1]])

    def amplitudes(self, modal: FloatArray) -> FloatArray:
        """Each mode's DMP swing amplitude (2,), rad: the envelope of its oscillation."""
        return np.hypot(modal[:, 0], modal[:, 1] / self.omega)

    def swing_amplitude(self, modal: FloatArray) -> float:
        """The largest DMP angle the free swing reaches once the modes drift into phase."""
        return float(self.amplitudes(modal).sum())

    def free(self, modal: FloatArray, t: float) -> FloatArray:
        """The state after ``t`` seconds with the trolley not accelerating."""
        c, s = np.cos(self.omega * t), np.sin(self.omega * t)
        eta, deta = modal[:, 0], modal[:, 1]
        return np.stack([eta * c + deta * s / self.omega, -eta * self.omega * s + deta * c], axis=1)

    def step(self, modal: FloatArray, accel: float, dt: float) -> FloatArray:
        """Exact zero-order-hold step: constant trolley acceleration ``accel`` for ``dt``."""
        forced = self.beta * accel / self.omega**2  # the displaced rest position
        shifted = modal.copy()
        shifted[:, 0] -= forced
        after = self.free(shifted, dt)
        after[:, 0] += forced
        return after

    def period_s(self, mode: int = 0) -> float:
        return 2.0 * math.pi / float(self.omega[mode])

    def final_rows(self, edges: FloatArray) -> FloatArray:
        """How piecewise-constant accelerations between ``edges`` move the state at the
        end (edges[-1]): rows (4, n) for [eta_1, eta_2, eta_1' / w_1, eta_2' / w_2], the
        velocity rows scaled to angles so that all four weigh alike."""
        end = edges[-1]
        w = self.omega[:, None]
        before, after = w * (end - edges[:-1]), w * (end - edges[1:])
        eta = self.beta[:, None] / w**2 * (np.cos(after) - np.cos(before))
        deta = self.beta[:, None] / w**2 * (np.sin(before) - np.sin(after))
        return np.vstack([eta, deta])

    def free_final(self, modal: FloatArray, duration: float) -> FloatArray:
        """The free response at ``duration`` in the rows of ``final_rows`` (4,)."""
        after = self.free(modal, duration)
        return np.r_[after[:, 0], after[:, 1] / self.omega]
