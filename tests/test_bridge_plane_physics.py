"""The bridge plane of the two-axis lab rig: a near-point-mass double pendulum.

Across the trolley the lab beam is 0.05 m wide, so in the bridge's plane it hangs as nearly
a point mass m2 on the hook's l_h = 0.86 m below the hook m1. The plane's crane
(``Profile.payload(0, "bridge")``, ``gateway.payloads.plane_crane``) keeps l_h, m1 and m2
and has l_p = 0.05 m, so its inertia I^2 = l_p^2 / 12 = 0.0002 m^2 against l_h^2 = 0.74 m^2.

Analytic reference: the point-mass double pendulum (masses m1, m2 on lengths l1, l_h), whose
linear eigenfrequencies solve m1 l1 l_h w^4 - (m1 + m2) g (l1 + l_h) w^2 + (m1 + m2) g^2 = 0.
The distributed mass adds m2 I^2 to the mass matrix on the payload's absolute angle
(dM = diag(0, m2 I^2) in absolute angles) and leaves the stiffness alone. Since
0 <= dM <= eps M with eps = m2 I^2 (M^-1)_22 = (I^2 / l_h^2) (m1 + m2) / m1 (the largest
eigenvalue of M^-1 dM), the min-max theorem bounds every frequency between the point
mass's w and w / sqrt(1 + eps): about 0.2 % here.
"""

from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np
import pytest

from gateway.physics.model import DmpModel
from gateway.physics.modes import linear_modes
from gateway.physics.params import CraneParams
from gateway.profiles import load_profile
from sim_plant.config import sim_config_from_profile
from sim_plant.recorder import Recorder
from sim_plant.softplc import SoftPlc
from tests.sim_support import REPO

TWO_AXIS = REPO / "plc_profiles" / "lab-rig-2axis-modbus.toml"
L1 = 1.0  # the soft-PLC's initial rope length
FREE_SWING_S = 30.0
RECORD_S = 0.002


def bridge_plane() -> CraneParams:
    payload = load_profile(TWO_AXIS).payload(0, "bridge")
    assert payload is not None
    return payload.crane


def point_mass_omegas(m1: float, m2: float, l1: float, l2: float, g: float) -> tuple[float, float]:
    """The point-mass double pendulum's two linear eigenfrequencies (rad/s), ascending."""
    total = m1 + m2
    a, b, c = m1 * l1 * l2, total * g * (l1 + l2), total * g * g
    root = math.sqrt(b * b - 4 * a * c)
    return math.sqrt((b - root) / (2 * a)), math.sqrt((b + root) / (2 * a))


def inertia_bound(crane: CraneParams) -> float:
    """eps of the module docstring: the frequencies lie in [w / sqrt(1 + eps), w]."""
    return crane.inertia_sq / crane.hook_to_dmp**2 * (crane.m1 + crane.m2) / crane.m1


def test_the_bridge_plane_is_the_lab_payload_across_the_trolley() -> None:
    crane = bridge_plane()
    assert (crane.l_p, crane.hook_to_dmp, crane.m1, crane.m2) == (0.05, 0.86, 0.4, 5.5)
    assert crane.inertia_sq == pytest.approx(0.0002, abs=1e-5)
    assert crane.hook_to_dmp**2 == pytest.approx(0.74, abs=0.001)


@pytest.mark.parametrize("l1", [0.31, 0.6, 1.0, 1.3])
def test_plane_crane_modes_match_the_point_mass_double_pendulum(l1: float) -> None:
    crane = bridge_plane()
    modes = linear_modes(crane, [l1]).omega[0]
    point = point_mass_omegas(crane.m1, crane.m2, l1, crane.hook_to_dmp, crane.g)
    eps = inertia_bound(crane)
    assert 0.003 < eps < 0.005  # the bound is small, and not vacuous
    for got, analytic in zip(modes, point, strict=True):
        assert analytic / math.sqrt(1 + eps) <= got <= analytic * (1 + 1e-12)
    # The bound is one the inertia really uses: without it the modes are the point mass's.
    tiny = crane.model_copy(update={"l_p": 1e-6})
    assert linear_modes(tiny, [l1]).omega[0] == pytest.approx(point, rel=1e-10)
    assert modes[0] < point[0] * (1 - 1e-5)


def free_swing(tmp_path: Path, mode: int, amplitude_rad: float = 0.001) -> tuple[SoftPlc, Path]:
    """The two-axis soft-PLC, its bridge plane started in linear mode ``mode`` (its larger
    angle at ``amplitude_rad``: small, as the frequency shifts with its square: 0.005 rad
    moves the second mode by 9e-5, 0.001 rad by 4e-6),
    swinging freely (no gateway: both drives at rest) and recorded."""
    profile = load_profile(TWO_AXIS)
    config = sim_config_from_profile(profile).model_copy(update={"record_period_s": RECORD_S})
    path = tmp_path / f"mode{mode}.csv"
    sim = SoftPlc.from_profile(profile, config, recorder=Recorder(path, axes=profile.axis_names))
    plane = sim.axes["bridge"].plant
    shape = linear_modes(plane.params, [L1]).shapes[0][:, mode]
    plane.theta1, plane.theta2 = amplitude_rad * shape / np.abs(shape).max()
    sim.step(FREE_SWING_S)
    assert sim.recorder is not None
    sim.recorder.close()
    return sim, path


def columns(path: Path, *names: str) -> list[np.ndarray]:
    """The recorded columns, without the row the soft-PLC recorded at t = 0 before the
    test set the swing going."""
    with path.open(newline="") as file:
        rows = list(csv.DictReader(file))
    return [np.array([float(row[name]) for row in rows[1:]]) for name in names]


def zero_crossing_omega(t: np.ndarray, x: np.ndarray) -> float:
    """The angular frequency of the crossings of zero (linear interpolation between samples,
    a least-squares line through crossing time against crossing number)."""
    sign = np.signbit(x)
    index = np.nonzero(sign[1:] != sign[:-1])[0]
    crossings = t[index] - x[index] * (t[index + 1] - t[index]) / (x[index + 1] - x[index])
    half_period = np.polyfit(np.arange(len(crossings)), crossings, 1)[0]
    return math.pi / half_period


@pytest.mark.slow
@pytest.mark.parametrize("mode", [0, 1])
def test_the_soft_plcs_free_bridge_swing_oscillates_at_the_modes(tmp_path: Path, mode: int) -> None:
    sim, path = free_swing(tmp_path, mode)
    t, theta1, trolley = columns(path, "t_s", "bridge_theta1_rad", "theta1_rad")
    assert len(t) == round(FREE_SWING_S / RECORD_S)  # after the row at t = 0
    measured = zero_crossing_omega(t, theta1)
    crane = bridge_plane()
    modal = linear_modes(crane, [L1]).omega[0][mode]
    analytic = point_mass_omegas(crane.m1, crane.m2, L1, crane.hook_to_dmp, crane.g)[mode]
    print(
        f"mode {mode + 1}: measured {measured:.6f} rad/s, linear modes {modal:.6f}, "
        f"point mass {analytic:.6f} (bound {analytic / math.sqrt(1 + inertia_bound(crane)):.6f})"
    )
    assert measured == pytest.approx(modal, rel=1e-5)  # 5e-6 measured: the amplitude
    assert analytic / math.sqrt(1 + inertia_bound(crane)) <= measured <= analytic
    assert np.all(trolley == 0.0)  # the trolley's plane is not touched
    assert sim.plant.theta1 == sim.plant.theta2 == 0.0


@pytest.mark.slow
def test_the_free_bridge_swing_keeps_its_energy(tmp_path: Path) -> None:
    """Energy from the model's own energy function (written from positions, not from the
    equations of motion), at rope length l1, over 30 s of a mixed, larger swing."""
    profile = load_profile(TWO_AXIS)
    sim = SoftPlc.from_profile(profile, sim_config_from_profile(profile))
    plane = sim.axes["bridge"].plant
    plane.theta1, plane.theta2, plane.omega2 = 0.08, -0.05, 0.3
    model = DmpModel.for_lengths(plane.params, L1)

    def energy() -> float:
        state = np.array([[plane.theta1], [plane.theta2], [plane.omega1], [plane.omega2]])
        return float(model.energy(state)[0])

    at_rest = float(model.energy(np.zeros((4, 1)))[0])
    start = energy()
    peak = 0.0
    for _ in range(30):
        sim.step(1.0)
        peak = max(peak, abs(energy() - start))
    assert plane.speed_mps == 0.0 and plane.rope_length_m == L1
    assert peak < 1e-7 * (start - at_rest)
