"""A plant at rest is not integrated (``Plant.at_rest``); everything else still is.

The skip is checked against the step it skips (the same plant with the check defeated
ends bit for bit where the skipping one does) and against what the equations say at the
equilibrium's edge: a trolley starting, a rope starting and a load swinging under a still
trolley all move off it, by the first-order amounts the equations give.
"""

from __future__ import annotations

import pytest

from sim_plant.plant import Plant
from tests.sim_support import lab_rig

H = 0.001
ROPE_M = 1.0


class _AlwaysIntegrated(Plant):
    """The plant with its at-rest check defeated: every step integrates."""

    @property
    def at_rest(self) -> bool:
        return False


def _state(plant: Plant) -> tuple[float, ...]:
    return (
        plant.position_m,
        plant.speed_mps,
        plant.rope_length_m,
        plant.rope_speed_mps,
        plant.theta1,
        plant.theta2,
        plant.omega1,
        plant.omega2,
    )


def test_an_idle_plant_ends_exactly_where_the_integrated_one_does() -> None:
    skipping = Plant(lab_rig(), ROPE_M, position_m=0.25)
    integrated = _AlwaysIntegrated(lab_rig(), ROPE_M, position_m=0.25)
    assert skipping.at_rest
    for _ in range(5000):
        skipping.step(0.0, H, 0.0)
        integrated.step(0.0, H, 0.0)
    assert _state(skipping) == _state(integrated) == (0.25, 0.0, ROPE_M, 0.0, 0.0, 0.0, 0.0, 0.0)


def test_a_starting_trolley_leaves_rest() -> None:
    """Speed ramping 0 -> v over one step: x = v h / 2, and the load starts to lag
    (theta1 > 0: positive angles lag a trolley accelerating in +x)."""
    plant = Plant(lab_rig(), ROPE_M)
    plant.step(0.01, H, 0.0)
    assert plant.position_m == pytest.approx(0.01 * H / 2, rel=1e-12)
    assert plant.omega1 > 0.0 and plant.theta1 > 0.0
    assert not plant.at_rest


def test_a_starting_rope_moves_but_swings_nothing() -> None:
    """Hoisting at the vertical: l1 = l0 + v h / 2 over the ramping step, and no torque
    on either angle (every swing term carries a sine, an angular speed or the trolley's
    acceleration, all zero there)."""
    plant = Plant(lab_rig(), ROPE_M)
    plant.step(0.0, H, -0.1)
    assert plant.rope_length_m == pytest.approx(ROPE_M - 0.1 * H / 2, rel=1e-12)
    assert (plant.theta1, plant.theta2, plant.omega1, plant.omega2) == (0.0, 0.0, 0.0, 0.0)
    assert not plant.at_rest


def test_a_load_swinging_under_a_still_trolley_keeps_integrating() -> None:
    """Through the vertical with angular speed w and a still trolley: theta1 = w h to
    first order (the angular acceleration is O(theta), so O(w h^2) here)."""
    plant = Plant(lab_rig(), ROPE_M)
    plant.omega1 = 1e-3
    assert not plant.at_rest
    plant.step(0.0, H, 0.0)
    assert plant.theta1 == pytest.approx(1e-3 * H, rel=1e-3)
    assert plant.position_m == 0.0 and plant.rope_length_m == ROPE_M
