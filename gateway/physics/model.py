"""The nonlinear DMP model, eqs. (3)-(4) of the paper in acceleration-input mode.

The trolley acceleration is the input (an inverter-driven trolley follows its speed
setpoint), so the trolley mass and friction drop out. Angles are positive when the load
lags behind a positively accelerating trolley (the paper's signs, checked against our own
Lagrangian; see docs/DESIGN.md section 4.7).

A model holds the coefficients of the equations for a batch of hoist rope lengths, one
column per particle or rope length; the equations themselves are evaluated in
``kernels.py`` in compiled loops over the batch.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from gateway.physics.coefficients import COEFFS
from gateway.physics.params import CraneParams

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class DmpModel:
    """Coefficients of eqs. (3)-(4) for rope lengths ``l1`` (shape (N,)).

    Mass matrix entries M_ij = a_ij + c_ij cos(theta2) (M22 constant); see ``coefficients.COEFFS``.
    ``l_h``, ``g`` and ``mass_ratio`` hold one value per column, so that one batch can
    integrate different cranes side by side (``for_plants``: a plan on perturbed plants).
    """

    l1: FloatArray
    l_h: FloatArray
    g: FloatArray
    mass_ratio: FloatArray
    coeffs: FloatArray  # (N, len(COEFFS))

    @classmethod
    def for_lengths(cls, params: CraneParams, l1: ArrayLike) -> DmpModel:
        """One crane at every rope length of ``l1``."""
        lengths = np.atleast_1d(np.asarray(l1, dtype=np.float64))
        ones = np.ones_like(lengths)
        r, i2, lh, g = (ones * value for value in _physical(params))
        return cls._build(lengths, r, i2, lh, g)

    @classmethod
    def for_plants(cls, plants: Sequence[CraneParams], l1: ArrayLike) -> DmpModel:
        """Column j is crane ``plants[j]`` at rope length ``l1[j]``."""
        lengths = np.atleast_1d(np.asarray(l1, dtype=np.float64))
        if len(plants) != lengths.shape[0]:
            raise ValueError(f"{len(plants)} cranes for {lengths.shape[0]} rope lengths")
        r, i2, lh, g = np.array([_physical(p) for p in plants], dtype=np.float64).T
        return cls._build(lengths, r, i2, lh, g)

    @classmethod
    def _build(
        cls, l1: FloatArray, r: FloatArray, i2: FloatArray, lh: FloatArray, g: FloatArray
    ) -> DmpModel:
        columns = {
            "a11": l1**2 * (1 + r) + r * (i2 + lh**2),
            "c11": 2 * r * lh * l1,
            "a12": r * (i2 + lh**2),
            "c12": r * lh * l1,
            "a21": i2 + lh**2,
            "c21": lh * l1,
            "m22": i2 + lh**2,
            "b1": (1 + r) * l1,
            "k1": (1 + r) * g * l1,
            "r_lh": r * lh,
            "lh": lh,
            "g_lh": g * lh,
            "rg_lh": r * g * lh,
        }
        coeffs = np.ascontiguousarray(np.stack([columns[k] for k in COEFFS], axis=1))
        return cls(l1=l1, l_h=lh, g=g, mass_ratio=r, coeffs=coeffs)

    @property
    def size(self) -> int:
        return int(self.l1.shape[0])

    def coefficient(self, name: str) -> FloatArray:
        return self.coeffs[:, COEFFS.index(name)]

    def derivative(self, state: FloatArray, accel: ArrayLike) -> FloatArray:
        """d/dt of state = [theta1, theta2, dtheta1, dtheta2] (shape (4, N))."""
        state = np.asarray(state, dtype=np.float64)
        from gateway.physics import kernels  # numba: only where the model is integrated

        accel_cols = np.broadcast_to(np.asarray(accel, dtype=np.float64), (self.size,))
        rates = kernels.batch_rates(
            np.ascontiguousarray(state[:2]),
            np.ascontiguousarray(state[2:]),
            np.ascontiguousarray(accel_cols),
            self.coeffs,
        )
        return np.concatenate([state[2:], rates])

    def energy(self, state: FloatArray) -> FloatArray:
        """Mechanical energy per unit hook mass with the trolley at rest (J/kg).

        Written from the positions of hook and DMP, independently of eqs. (3)-(4), so that
        conservation of this quantity checks the equations of motion.
        """
        th1, th2, w1, w2 = state
        r, lh, g, l1 = self.mass_ratio, self.l_h, self.g, self.l1
        i2 = self.coefficient("m22") - lh**2
        w12 = w1 + w2
        kinetic = 0.5 * l1**2 * w1**2 + 0.5 * r * (
            l1**2 * w1**2 + lh**2 * w12**2 + 2 * l1 * lh * w1 * w12 * np.cos(th2) + i2 * w12**2
        )
        potential = -g * l1 * np.cos(th1) - r * g * (l1 * np.cos(th1) + lh * np.cos(th1 + th2))
        return kinetic + potential


def _physical(params: CraneParams) -> tuple[float, float, float, float]:
    """R, I^2, l_h and g: the crane's parameters that enter the equations of motion."""
    return params.mass_ratio, params.inertia_sq, params.hook_to_dmp, params.g
