"""The sway observer: each axis's two swing modes, propagated from the motion the trolley made.

A real crane has no swing sensor as a rule, but the swing follows from the trolley's motion:
linearised, each mode is an undamped oscillator driven by the trolley's acceleration
(``gateway.physics.modal_plant``). Each cycle the observer steps both oscillators exactly
in discrete time (zero-order hold) over the time since the last reading, with the
acceleration the trolley really made in that time:

- the measured speed where the map carries it: (v_k - v_{k-1}) / dt is the mean
  acceleration between the two readings, and the speed read now reflects the motion up to
  the read, so the step ends at the reading's time. Differencing a speed quantised to
  1 mm/s every 20 ms is noisy per cycle (0.05 m/s^2 a count) but the noise does not
  accumulate: the quantisation error telescopes to the error of the last reading, a
  velocity error of half a count, whose swing is far below 0.01 deg. A filter on the speed
  only adds lag (a phase error); ``bench/observer_error.py`` measures both, and the input
  stays unfiltered;
- else the drive's actual frequency (signed, as the drive reports it) over its Hz per m/s:
  it leads the trolley by the motor's speed lag;
- else the setpoint's acceleration (``source`` "setpoint" says so): the plan, not the motion.

Hoisting moves the modes: when the rope length has moved by more than ``REPLAN_REL`` of
itself since the plant was evaluated, the plant is evaluated again and the physical state
(the angles and their rates) carried over, not the modal coordinates, which mean another
thing at another length. An implausible rope reading keeps the last good length; before the
first good one (and after a payload change: another pendulum) there is no model and the
estimate restarts from rest (``known`` False).

Hoisting also pumps the swing (the rope pulls the hook radially, so the hook's angular
momentum about the trolley, l1^2 theta1', is kept while l1 changes): applied between
readings, the ratios of the rope readings telescope and the encoder's noise does not
accumulate.

Open loop the estimate drifts with model error: a frequency off by dw turns the estimated
phase by dw per second against the real one, and the motion excites a mode by a gain and
in a shape that are off as well. ``uncertainty`` is that spread itself: two more sets of
modes, at the rope length times 1 -+ ``[observer] rope_accuracy``, propagated from the same
motion, and the envelope of their difference from the estimate (in the estimate's modes,
each mode's difference swinging at its frequency) the uncertainty. Once it reaches the
swing itself (a phase error of about 60 deg, where the error is as long as the swing) a
correction acting on the estimate could add swing rather than remove it: ``trusted`` goes
False. Where the PLC has a swing sensor (the hook angle theta1), a Kalman filter on the
four modal states corrects the estimate, with the bracket's growth in each step as process
noise and ``sensor_noise_deg`` as the reading's; the uncertainty is then two standard
deviations of its covariance (which takes the model's systematic drift for noise, and so
reads lower than the error a rope 10 % off leaves: docs/DESIGN.md section 4.10).

The steps and the Kalman filter are plain floats (a few multiplications and four
trigonometric calls per set of modes a cycle, about a hundred more with the filter):
``ModalPlant.step`` in numpy takes longer for one set than this update for all three
(``bench/observer_error.py``). numpy serves only where the plant is evaluated again. No
I/O and no clock: every call takes the cycle's time.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from gateway.control.drive_watch import map_carries
from gateway.control.sway_state import SwaySource, SwayState
from gateway.physics.modal_plant import ModalPlant
from gateway.physics.model import FloatArray
from gateway.physics.params import CraneParams
from gateway.plc.signal_names import AxisName
from gateway.plc.signals import AxisInputs
from gateway.profiles import ObserverConfig, Profile

REPLAN_REL = 0.005  # rope moved by this much of itself: evaluate the modes again
DEGENERATE = 1e-9  # a rope accuracy below this brackets nothing: no spread to propagate
TRUST_FLOOR_DEG = 0.01  # an uncertainty below this is negligible whatever the swing
MODEL_FLOOR_RAD = 1e-6  # process noise per step that keeps the filter from freezing


@dataclass(frozen=True)
class SwayEstimate:
    """One axis's estimate at one cycle: the modal state and what it means."""

    state: tuple[float, float, float, float]  # [eta1, eta1', eta2, eta2'] (rad, rad/s)
    plant: ModalPlant | None  # None: no model yet (no valid rope length)
    hook_deg: float
    payload_deg: float
    amplitude_deg: float
    uncertainty_deg: float
    trusted: bool
    source: SwaySource
    sensor: bool

    @property
    def known(self) -> bool:
        return self.plant is not None

    @property
    def modal(self) -> FloatArray:
        """The modal state (2, 2) at ``plant``'s l1: rows mode, [eta, eta'] (rad, rad/s),
        as ``ModalPlant`` and the transition LP take it."""
        eta1, deta1, eta2, deta2 = self.state
        return np.array([[eta1, deta1], [eta2, deta2]])

    def view(self) -> SwayState:
        return SwayState(
            hook_deg=self.hook_deg,
            payload_deg=self.payload_deg,
            amplitude_deg=self.amplitude_deg,
            uncertainty_deg=self.uncertainty_deg,
            trusted=self.trusted,
            source=self.source,
            sensor=self.sensor,
            known=self.known,
        )


@dataclass(frozen=True)
class _Model:
    """The plant at one rope length, with what the steps need of it as plain floats."""

    plant: ModalPlant
    omega: tuple[float, float]
    gain: tuple[float, float]  # beta / omega^2: the displaced rest angle per m/s^2
    shapes: tuple[float, float, float, float]  # row-major: theta1, theta2 per unit eta
    inverse: tuple[float, float, float, float]  # the shapes' inverse, row-major

    @classmethod
    def at(cls, crane: CraneParams, l1: float) -> _Model:
        plant = ModalPlant.at(crane, l1)
        omega = (float(plant.omega[0]), float(plant.omega[1]))
        gain = (float(plant.beta[0]) / omega[0] ** 2, float(plant.beta[1]) / omega[1] ** 2)
        (s00, s01), (s10, s11) = plant.shapes.tolist()
        (i00, i01), (i10, i11) = np.linalg.inv(plant.shapes).tolist()
        return cls(plant, omega, gain, (s00, s01, s10, s11), (i00, i01, i10, i11))

    def angles(self, x: list[float]) -> tuple[float, float, float, float]:
        """[eta1, eta1', eta2, eta2'] -> [theta1, theta2, theta1', theta2']."""
        s00, s01, s10, s11 = self.shapes
        return (
            s00 * x[0] + s01 * x[2],
            s10 * x[0] + s11 * x[2],
            s00 * x[1] + s01 * x[3],
            s10 * x[1] + s11 * x[3],
        )

    def modal(self, q: tuple[float, float, float, float]) -> list[float]:
        """[theta1, theta2, theta1', theta2'] -> [eta1, eta1', eta2, eta2']."""
        i00, i01, i10, i11 = self.inverse
        return [
            i00 * q[0] + i01 * q[1],
            i00 * q[2] + i01 * q[3],
            i10 * q[0] + i11 * q[1],
            i10 * q[2] + i11 * q[3],
        ]


class _Modes:
    """One set of the two modes, at the rope length read times ``factor``."""

    def __init__(self, crane: CraneParams, l1: float, factor: float) -> None:
        self.crane, self.factor = crane, factor
        self.model = _Model.at(crane, l1 * factor)
        self.x = [0.0, 0.0, 0.0, 0.0]  # [eta1, eta1', eta2, eta2']

    def follow(self, l1: float) -> None:
        """Evaluate the modes again once the rope moved, the physical state carried over."""
        length = l1 * self.factor
        if abs(length - self.model.plant.l1) > REPLAN_REL * self.model.plant.l1:
            angles = self.model.angles(self.x)
            self.model = _Model.at(self.crane, length)
            self.x = self.model.modal(angles)

    def step(self, accel: float, dt: float) -> None:
        """One exact ZOH step of both modes."""
        model, x = self.model, self.x
        for i in (0, 1):
            w = model.omega[i]
            c, s = math.cos(w * dt), math.sin(w * dt)
            forced = model.gain[i] * accel
            eta, deta = x[2 * i] - forced, x[2 * i + 1]
            x[2 * i] = eta * c + deta * s / w + forced
            x[2 * i + 1] = -eta * w * s + deta * c

    def hoisted(self, before: float, after: float) -> None:
        """The rope went from ``before`` to ``after``: the hook's angular momentum about the
        trolley (l1^2 theta1') stays; the payload's own rate is not touched by it."""
        th1, th2, hook, payload = self.model.angles(self.x)
        payload += hook
        hook *= (before / after) ** 2
        self.x = self.model.modal((th1, th2, hook, payload - hook))

    def amplitudes(self) -> tuple[float, float]:
        x, (w1, w2) = self.x, self.model.omega
        return math.hypot(x[0], x[1] / w1), math.hypot(x[2], x[3] / w2)

    def spread(self, other: _Modes) -> tuple[float, float]:
        """The envelope of ``other``'s difference from these modes, per mode of these (rad,
        each mode's difference swinging at its frequency)."""
        there = self.model.modal(other.model.angles(other.x))
        x, (w1, w2) = self.x, self.model.omega
        return (
            math.hypot(there[0] - x[0], (there[1] - x[1]) / w1),
            math.hypot(there[2] - x[2], (there[3] - x[3]) / w2),
        )


class SwayObserver:
    """One axis's observer; ``update`` once per cycle in every mode (see the module doc)."""

    def __init__(
        self,
        crane: CraneParams,
        config: ObserverConfig,
        source: SwaySource,
        hz_per_mps: float = 1.0,
        speed_filter_s: float = 0.0,
    ) -> None:
        """``source``: which motion signal the map carries; ``speed_filter_s``: a first-order
        filter on the speed (0: none; the bench's trade-off)."""
        self.crane = crane
        self.config = config
        self.source: SwaySource = source
        self.hz_per_mps = hz_per_mps
        self.speed_filter_s = speed_filter_s
        self._modes: _Modes | None = None  # the estimate's
        self._bracket: list[_Modes] = []  # at the rope length -+ the stated accuracy
        self._l1: float | None = None  # the last good rope length
        self._l1_read: float | None = None  # the one the state was last propagated with
        self._t: float | None = None  # the time the state is at (the last reading's)
        self._v: float | None = None  # the speed at that time (filtered)
        self._cov: list[list[float]] | None = None  # 4x4 Kalman covariance, with a sensor
        self._sensor = False
        self.estimate = self._estimate(0.0)

    @classmethod
    def for_axis(cls, profile: Profile, axis: AxisName, crane: CraneParams) -> SwayObserver:
        """``axis``'s observer on ``crane`` (its plane's), from the motion its map carries."""
        source: SwaySource = "setpoint"
        if map_carries(profile, axis, "speed_mps"):
            source = "speed"
        elif map_carries(profile, axis, "drive_frequency_hz"):
            source = "frequency"
        hz_per_mps = profile.axis(axis).inverter.hz_per_mps
        return cls(crane, profile.observer, source, hz_per_mps)

    def retune(self, config: ObserverConfig) -> None:
        """Another stated model accuracy (a profile change at rest): the swing followed goes
        on, its spread starts again from the estimate."""
        self.config = config
        if self._modes is not None:
            self._bracket = self._bracket_of(self._modes)

    def carry(self, crane: CraneParams) -> None:
        """Another payload on the hook: another pendulum, whose swing starts unknown, from
        rest (the soft-PLC hangs a new payload still)."""
        if crane != self.crane:
            self.crane = crane
            self.reset()

    def reset(self) -> None:
        """No model: the estimate restarts from rest at the next valid rope length."""
        self._modes = None
        self._bracket = []
        self._l1 = self._l1_read = None
        self._cov = None
        self.estimate = self._estimate(0.0)

    def _bracket_of(self, modes: _Modes) -> list[_Modes]:
        """The sets at the rope -+ the stated accuracy, starting from ``modes``' swing."""
        accuracy = self.config.rope_accuracy
        if accuracy < DEGENERATE:
            return []
        bracket = []
        for factor in (1.0 - accuracy, 1.0 + accuracy):
            other = _Modes(self.crane, modes.model.plant.l1, factor)
            other.x = other.model.modal(modes.model.angles(modes.x))
            bracket.append(other)
        return bracket

    # -- the cycle ---------------------------------------------------------------------------

    def update(
        self, now: float, inputs: AxisInputs | None, l1: float, commanded_accel: float
    ) -> SwayEstimate:
        """This cycle's reading (None: the read failed), the rope length read (NaN when
        implausible) and the setpoint's acceleration over the last cycle."""
        if math.isfinite(l1) and l1 > 0.0:
            self._l1 = l1
        if self._l1 is None:
            self._t = now
            self._v = None
            return self.estimate
        if self._modes is None:
            self._modes = _Modes(self.crane, self._l1, 1.0)
            self._bracket = self._bracket_of(self._modes)
        else:
            self._follow(self._l1)
        if inputs is None:
            # No reading: the state stays at the last one's time; the next reading's speed
            # change spans the gap. Meanwhile the swing shown is the free one from there.
            dt = 0.0 if self._t is None else now - self._t
            self.estimate = self._estimate(dt, trusted=False)
            return self.estimate
        accel, dt = self._input(now, inputs, commanded_accel)
        if dt > 0.0:
            self._propagate(accel, dt)
        if self._l1_read is not None and self._l1 != self._l1_read:
            self._hoisted(self._l1_read, self._l1)
        self._l1_read = self._l1
        self._sensor = self._correct(inputs.swing_angle_rad)
        self.estimate = self._estimate(0.0)
        return self.estimate

    def _input(self, now: float, inputs: AxisInputs, commanded_accel: float) -> tuple[float, float]:
        """The mean acceleration since the last reading, and the time since."""
        last_t, self._t = self._t, now
        if self.source == "setpoint":
            return commanded_accel, 0.0 if last_t is None else now - last_t
        if self.source == "speed":
            speed = inputs.speed_mps
        else:
            speed = inputs.drive_frequency_hz / self.hz_per_mps
        if not math.isfinite(speed):
            speed = self._v if self._v is not None else 0.0
        last_v = self._v
        if last_t is None or last_v is None:
            self._v = speed
            return 0.0, 0.0
        dt = now - last_t
        if self.speed_filter_s > 0.0 and dt > 0.0:
            speed = last_v + (speed - last_v) * (1.0 - math.exp(-dt / self.speed_filter_s))
        self._v = speed
        return ((speed - last_v) / dt if dt > 0.0 else 0.0), dt

    def _follow(self, l1: float) -> None:
        modes = self._modes
        assert modes is not None
        before = modes.model
        modes.follow(l1)
        for other in self._bracket:
            other.follow(l1)
        if self._cov is not None and modes.model is not before:
            shape = np.linalg.solve(modes.model.plant.shapes, before.plant.shapes)
            t = np.zeros((4, 4))
            t[np.ix_([0, 2], [0, 2])] = shape  # eta_new per eta_old, and the same for rates
            t[np.ix_([1, 3], [1, 3])] = shape
            self._cov = (t @ np.array(self._cov) @ t.T).tolist()

    def _hoisted(self, before: float, after: float) -> None:
        assert self._modes is not None
        for modes in (self._modes, *self._bracket):
            modes.hoisted(before, after)

    def _propagate(self, accel: float, dt: float) -> None:
        """One step of every set of modes, and of the covariance with a sensor."""
        modes = self._modes
        assert modes is not None
        modes.step(accel, dt)
        for other in self._bracket:
            other.step(accel, dt)
        if self._cov is not None:
            # the process noise: how far the model's error moves the state in one step,
            # per mode (the bracket starts each step from the corrected estimate)
            grown = [modes.spread(other) for other in self._bracket] or [(0.0, 0.0)]
            q = [max(g[i] for g in grown) ** 2 + MODEL_FLOOR_RAD**2 for i in (0, 1)]
            _predict(self._cov, modes.model, dt, q)

    def _correct(self, angle: float | None) -> bool:
        """The Kalman update with the sensor's hook angle; False without a reading."""
        modes = self._modes
        if angle is None or not math.isfinite(angle) or modes is None:
            return False
        if self._cov is None:
            self._cov = _initial_covariance(modes, self._spreads())
        cov, x = self._cov, modes.x
        h0, h2 = modes.model.shapes[0], modes.model.shapes[1]
        ph = [h0 * row[0] + h2 * row[2] for row in cov]  # P H' (= (H P)', P symmetric)
        spread = h0 * ph[0] + h2 * ph[2] + math.radians(self.config.sensor_noise_deg) ** 2
        innovation = angle - (h0 * x[0] + h2 * x[2])
        gain = [v / spread for v in ph]
        for r in range(4):
            x[r] += gain[r] * innovation
        for r in range(4):
            for c in range(r, 4):
                cov[r][c] = cov[c][r] = cov[r][c] - 0.5 * (gain[r] * ph[c] + gain[c] * ph[r])
        # the bracket starts again from the corrected swing: should the sensor stop, the
        # spread grows from here
        angles = modes.model.angles(x)
        for other in self._bracket:
            other.x = other.model.modal(angles)
        return True

    def _spreads(self) -> tuple[float, float]:
        """The open-loop uncertainty per mode: the bracket's largest envelope off the
        estimate."""
        modes = self._modes
        assert modes is not None
        spreads = [modes.spread(other) for other in self._bracket] or [(0.0, 0.0)]
        return max(s[0] for s in spreads), max(s[1] for s in spreads)

    # -- what it means -----------------------------------------------------------------------

    def _estimate(self, ahead_s: float, trusted: bool = True) -> SwayEstimate:
        """The estimate of the state ``ahead_s`` after the last reading (free swing)."""
        modes = self._modes
        if modes is None:
            return SwayEstimate(
                (0.0, 0.0, 0.0, 0.0), None, 0.0, 0.0, 0.0, 0.0, False, self.source, False
            )
        model = modes.model
        eta1, deta1, eta2, deta2 = modes.x
        w1, w2 = model.omega
        if ahead_s > 0.0:
            c1, s1 = math.cos(w1 * ahead_s), math.sin(w1 * ahead_s)
            c2, s2 = math.cos(w2 * ahead_s), math.sin(w2 * ahead_s)
            eta1, deta1 = eta1 * c1 + deta1 * s1 / w1, deta1 * c1 - eta1 * w1 * s1
            eta2, deta2 = eta2 * c2 + deta2 * s2 / w2, deta2 * c2 - eta2 * w2 * s2
        hook = model.shapes[0] * eta1 + model.shapes[1] * eta2
        payload = eta1 + eta2  # each mode's DMP reading is 1 per unit
        amplitude = math.hypot(eta1, deta1 / w1) + math.hypot(eta2, deta2 / w2)
        if self._cov is not None:
            cov = self._cov
            spread = cov[0][0] + cov[1][1] / w1**2 + cov[2][2] + cov[3][3] / w2**2
            uncertainty = 2.0 * math.sqrt(max(spread, 0.0))
        else:
            uncertainty = sum(self._spreads())
        amplitude_deg, uncertainty_deg = math.degrees(amplitude), math.degrees(uncertainty)
        trusted = trusted and uncertainty_deg <= max(amplitude_deg, TRUST_FLOOR_DEG)
        return SwayEstimate(
            (eta1, deta1, eta2, deta2),
            model.plant,
            math.degrees(hook),
            math.degrees(payload),
            amplitude_deg,
            uncertainty_deg,
            trusted,
            self.source,
            self._sensor,
        )


def _predict(cov: list[list[float]], model: _Model, dt: float, q: list[float]) -> None:
    """P <- F P F' + Q in place, F the two modes' exact step (block diagonal: each row
    and column pair of a mode turned by its 2x2 block), in plain floats."""
    blocks = []
    for i in (0, 1):
        w = model.omega[i]
        c, s = math.cos(w * dt), math.sin(w * dt)
        blocks.append((2 * i, c, s / w, -w * s))
    for at, c, s_w, ws in blocks:  # F P: rows
        top, bottom = cov[at], cov[at + 1]
        cov[at] = [c * a + s_w * b for a, b in zip(top, bottom, strict=True)]
        cov[at + 1] = [ws * a + c * b for a, b in zip(top, bottom, strict=True)]
    for row in cov:  # (F P) F': columns
        for at, c, s_w, ws in blocks:
            a, b = row[at], row[at + 1]
            row[at], row[at + 1] = c * a + s_w * b, ws * a + c * b
    for i in (0, 1):
        w = model.omega[i]
        cov[2 * i][2 * i] += q[i]
        cov[2 * i + 1][2 * i + 1] += q[i] * w * w


def _initial_covariance(modes: _Modes, spreads: tuple[float, float]) -> list[list[float]]:
    """The first sensor reading's prior: the open-loop spread per mode (a tenth of a
    degree at least, so that a sensor at rest still converges quickly)."""
    floor = math.radians(0.1)
    diag = []
    for i in (0, 1):
        variance = max(spreads[i], floor) ** 2
        diag += [variance, variance * modes.model.omega[i] ** 2]
    return [[diag[r] if r == c else 0.0 for c in range(4)] for r in range(4)]
