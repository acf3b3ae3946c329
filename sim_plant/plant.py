"""The plant: trolley, hoist and the hanging DMP, stepped at the simulator's fixed step.

The swing obeys eqs. (3)-(4) of `gateway.physics.model`, written here again in plain Python
floats, plus the rope-rate terms of a hook rope whose length l1(t) the hoist prescribes.
The numpy model costs ~80 us per RK4 step on one column, which at 1 kHz would eat a tenth
of a core before the protocol servers run and cap `--speed` near 10; the scalar form costs
a few microseconds. `tests/test_sim_plant.py` checks it against `DmpModel.derivative` on
random states (rope at rest) so the two cannot drift apart; `tests/test_sim_hoisting.py`
checks the rope-rate terms against the energy balance and the adiabatic invariant.

A plant at rest (``Plant.at_rest``) given zero speeds is not integrated: the equilibrium
is exact, so the skipped step would have left every state as it was.

Both inputs are speeds at the end of the step, changing linearly within it: the trolley
acceleration is the mean over the step of the drive's speed output (the convention of
`gateway.physics.integrate.simulate`), and the rope acceleration l1'' likewise, so l1 is
a quadratic in time inside each step and RK4 sees l1, l1' and l1'' at every stage. Trolley
position and rope length on the step grid are exact.

Rope-rate terms (Lagrange with l1 = l1(t); docs/DESIGN.md section 4.4): the right-hand side of
eq. (3) loses 2 (1 + R) l1 l1' theta1' + R q and that of eq. (4) loses q, with
q = l_h (2 cos(theta2) l1' theta1' - sin(theta2) l1''). The first is the Coriolis term of a
lengthening rope; q is what the payload sees of the hook's motion along the rope (speed and
acceleration) at the angle theta2 between the two ropes. The hook's own l1'' acts along its
rope and exerts no torque on theta1, so no sin(theta1) l1'' term appears.

Geometry (from the model's own energy function; angles positive when the load lags, i.e.
hangs behind a trolley accelerating in +x): hook x = x - l1 sin(theta1), DMP centre
x = hook x - l_h sin(theta1 + theta2).

A crane with several travel axes has one of these plants per axis, each in its vertical
plane (`sim_plant.softplc`): the "trolley" of the bridge's plant is the bridge, its crane
the payload seen in that plane.

The payload can be changed (``carry``): the same hook, ropes and trolley with another
payload's geometry and mass, hanging still. When that is allowed is the rigging's business
(`sim_plant.rigging`); the plant only says how much its load swings.
"""

from __future__ import annotations

import math
import random
from dataclasses import dataclass

import numpy as np

from gateway.physics.modal_plant import ModalPlant
from gateway.physics.modes import modal_dmp_amplitudes
from gateway.physics.params import CraneParams
from sim_plant.config import EncoderConfig


@dataclass(frozen=True, slots=True)
class SwingConstants:
    """The rope-length-free constants of eqs. (3)-(4) (names as in `DmpModel`)."""

    l_h: float
    g: float
    r: float
    one_r: float  # 1 + R
    a12: float  # R (I^2 + l_h^2)
    m22: float  # I^2 + l_h^2

    @classmethod
    def for_crane(cls, params: CraneParams) -> SwingConstants:
        r, i2, lh = params.mass_ratio, params.inertia_sq, params.hook_to_dmp
        return cls(l_h=lh, g=params.g, r=r, one_r=1 + r, a12=r * (i2 + lh * lh), m22=i2 + lh * lh)


def swing_derivative(
    c: SwingConstants,
    th1: float,
    th2: float,
    w1: float,
    w2: float,
    accel: float,
    l1: float,
    rope_speed: float,
    rope_accel: float,
) -> tuple[float, float]:
    """Angular accelerations (theta1'', theta2'') at rope length l1, l1' and l1''.

    With l1' = l1'' = 0 this is DmpModel.derivative; the rope-rate terms are the module's.
    """
    s1, c1 = math.sin(th1), math.cos(th1)
    s2, c2 = math.sin(th2), math.cos(th2)
    s12 = s1 * c2 + c1 * s2
    c12 = c1 * c2 - s1 * s2
    r, lh, g, one_r = c.r, c.l_h, c.g, c.one_r
    lh_l1 = lh * l1
    lh_l1_c2 = lh_l1 * c2
    lh_l1_s2 = lh_l1 * s2
    m11 = one_r * l1 * l1 + c.a12 + 2 * r * lh_l1_c2
    m12 = c.a12 + r * lh_l1_c2
    m21 = c.m22 + lh_l1_c2
    lh_c12 = lh * c12
    g_lh_s12 = g * lh * s12
    q = lh * (2 * c2 * rope_speed * w1 - s2 * rope_accel)
    rhs1 = (
        (one_r * l1 * c1 + r * lh_c12) * accel
        + r * lh_l1_s2 * w2 * (w2 + 2 * w1)
        - one_r * l1 * (g * s1 + 2 * rope_speed * w1)
        - r * (g_lh_s12 + q)
    )
    rhs2 = lh_c12 * accel - lh_l1_s2 * w1 * w1 - g_lh_s12 - q
    inv_det = 1.0 / (m11 * c.m22 - m12 * m21)
    return (c.m22 * rhs1 - m12 * rhs2) * inv_det, (m11 * rhs2 - m21 * rhs1) * inv_det


class Plant:
    """Trolley position and speed, rope length and speed, and the swing [theta1, theta2, w1, w2]."""

    def __init__(self, params: CraneParams, rope_length_m: float, position_m: float = 0.0) -> None:
        params.check_rope_length(rope_length_m)
        self.params = params
        self.position_m = position_m
        self.speed_mps = 0.0
        self.rope_length_m = rope_length_m
        self.rope_speed_mps = 0.0
        self.theta1 = 0.0
        self.theta2 = 0.0
        self.omega1 = 0.0
        self.omega2 = 0.0
        self._constants = SwingConstants.for_crane(params)

    @property
    def hook_x_m(self) -> float:
        return self.position_m - self.rope_length_m * math.sin(self.theta1)

    @property
    def dmp_x_m(self) -> float:
        return self.hook_x_m - self.params.hook_to_dmp * math.sin(self.theta1 + self.theta2)

    def step(self, trolley_speed_mps: float, h: float, rope_speed_mps: float = 0.0) -> None:
        """Advance by ``h`` while trolley and rope speed change linearly to the given values."""
        if self.at_rest and trolley_speed_mps == 0.0 and rope_speed_mps == 0.0:
            return  # and stays at rest: every term of the step below is 0
        accel = (trolley_speed_mps - self.speed_mps) / h
        c = self._constants
        th1, th2, w1, w2 = self.theta1, self.theta2, self.omega1, self.omega2
        half = 0.5 * h
        # The rope's l1, l1' at the stage times 0, h/2, h of constant l1'' = rope_accel.
        l0, v0 = self.rope_length_m, self.rope_speed_mps
        rope_accel = (rope_speed_mps - v0) / h
        l_mid, v_mid = l0 + half * (v0 + 0.25 * h * rope_accel), 0.5 * (v0 + rope_speed_mps)
        l_end = l0 + half * (v0 + rope_speed_mps)
        # Classic RK4; stage k evaluates the accelerations (a_k, b_k) at angular speeds w*_k.
        a1, b1 = swing_derivative(c, th1, th2, w1, w2, accel, l0, v0, rope_accel)
        w1_2, w2_2 = w1 + half * a1, w2 + half * b1
        a2, b2 = swing_derivative(
            c, th1 + half * w1, th2 + half * w2, w1_2, w2_2, accel, l_mid, v_mid, rope_accel
        )
        w1_3, w2_3 = w1 + half * a2, w2 + half * b2
        a3, b3 = swing_derivative(
            c, th1 + half * w1_2, th2 + half * w2_2, w1_3, w2_3, accel, l_mid, v_mid, rope_accel
        )
        w1_4, w2_4 = w1 + h * a3, w2 + h * b3
        a4, b4 = swing_derivative(
            c, th1 + h * w1_3, th2 + h * w2_3, w1_4, w2_4, accel, l_end, rope_speed_mps, rope_accel
        )
        sixth = h / 6.0
        self.theta1 = th1 + sixth * (w1 + 2.0 * (w1_2 + w1_3) + w1_4)
        self.theta2 = th2 + sixth * (w2 + 2.0 * (w2_2 + w2_3) + w2_4)
        self.omega1 = w1 + sixth * (a1 + 2.0 * (a2 + a3) + a4)
        self.omega2 = w2 + sixth * (b1 + 2.0 * (b2 + b3) + b4)
        self.position_m += half * (self.speed_mps + trolley_speed_mps)
        self.speed_mps = trolley_speed_mps
        self.rope_length_m = l_end
        self.rope_speed_mps = rope_speed_mps

    @property
    def at_rest(self) -> bool:
        """Trolley and rope still, the load hanging still in the vertical: the equilibrium
        of eqs. (3)-(4). With no trolley acceleration and a still rope the derivatives there
        are exactly 0 (each term carries an angle's sine, an angular speed, the trolley's
        acceleration or the rope's speed or acceleration), so a step would change nothing
        and is skipped: an idle crane's plant costs nothing. A load swinging under a still
        trolley is not at rest and integrates as ever."""
        return (
            self.speed_mps == 0.0
            and self.rope_speed_mps == 0.0
            and self.theta1 == 0.0
            and self.theta2 == 0.0
            and self.omega1 == 0.0
            and self.omega2 == 0.0
        )

    def swing_amplitude_rad(self) -> float:
        """The most the DMP angle theta1 + theta2 can reach from here without trolley motion.

        The sum of both linear modes' amplitudes (``modal_dmp_amplitudes``): the bound the
        free swing reaches when the two modes come into phase. Exact enough for the small
        swings it is asked about; it costs about 0.1 ms, so it is not for every step.
        """
        state = np.array([[self.theta1], [self.theta2], [self.omega1], [self.omega2]])
        return float(modal_dmp_amplitudes(self.params, [self.rope_length_m], state).sum())

    def swing_first_mode(self, amplitude_rad: float) -> None:
        """Swing in the first linear mode with this DMP amplitude, through the vertical
        now (the angles zero, the rates at their peak): sway the gateway did not cause."""
        plant = ModalPlant.at(self.params, self.rope_length_m)
        modal = np.zeros((2, 2))
        modal[0, 1] = amplitude_rad * plant.omega[0]
        _, _, self.omega1, self.omega2 = plant.angles(modal)
        self.theta1 = self.theta2 = 0.0

    def carry(self, params: CraneParams) -> None:
        """Hang another payload on the hook (same ropes, trolley and rope length), still."""
        params.check_rope_length(self.rope_length_m)
        self.params = params
        self._constants = SwingConstants.for_crane(params)
        self.theta1 = self.theta2 = self.omega1 = self.omega2 = 0.0


class RopeEncoder:
    """The hoist's rope-length encoder: true length + offset + white noise, quantised."""

    def __init__(self, config: EncoderConfig) -> None:
        self.config = config
        self._random = random.Random(config.seed)

    def read(self, rope_length_m: float) -> float:
        c = self.config
        noise = self._random.gauss(0.0, c.noise_m) if c.noise_m > 0 else 0.0
        return round((rope_length_m + c.offset_m + noise) / c.resolution_m) * c.resolution_m
