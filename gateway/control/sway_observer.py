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

Open loop the estimate drifts with model error: a frequency off by dw turns the estimated
phase by dw per second against the real one. ``uncertainty`` bounds the error envelope per
mode, growing by dw * amplitude each second plus the input gain's error on each motion, dw
and the gain's error evaluated from the profile's ``[observer] rope_accuracy``. Once the
uncertainty reaches the swing itself (a phase error of about 60 deg, where the error vector
is as long as the swing) a correction acting on the estimate could add swing rather than
remove it: ``trusted`` goes False. Where the PLC has a swing sensor (the hook angle theta1),
a Kalman filter on the four modal states corrects the estimate, with the same model error as
process noise and ``sensor_noise_deg`` as the reading's; the uncertainty is then two standard
deviations of its error.

The step and the Kalman filter are plain floats (a few multiplications and four
trigonometric calls a cycle, about a hundred multiplications with the filter): numpy's
per-call overhead on 2x2 and 4x4 arrays costs more than the arithmetic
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
TRUST_FLOOR_DEG = 0.01  # an uncertainty below this is negligible whatever the swing
MODEL_FLOOR_RAD = 1e-6  # process noise per step that keeps the filter from freezing
# The model's phase drift is deterministic, not the random walk a Kalman filter assumes: at
# its own size per step the filter follows it late (0.19-0.23 deg of error on a 3.7 deg
# swing, 10 % rope error, reporting 0.09). Weighted 16 (4x its spread) the error halves and
# the reported uncertainty covers it (bench/observer_error.py, docs/benchmarks.md).
DRIFT_WEIGHT = 16.0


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
    """The plant at one rope length, with what the observer needs of it as plain floats."""

    plant: ModalPlant
    omega: tuple[float, float]
    gain: tuple[float, float]  # beta / omega^2: the displaced rest angle per m/s^2
    omega_error: tuple[float, float]  # rad/s, from the stated rope accuracy
    gain_error: tuple[float, float]  # relative
    hook: tuple[float, float]  # theta1 per unit modal coordinate
    inverse: tuple[float, float, float, float]  # the shapes' inverse, row-major


def _model(crane: CraneParams, l1: float, accuracy: float) -> _Model:
    plant = ModalPlant.at(crane, l1)
    omega = (float(plant.omega[0]), float(plant.omega[1]))
    gain = (float(plant.beta[0]) / omega[0] ** 2, float(plant.beta[1]) / omega[1] ** 2)
    omega_error, gain_error = [0.0, 0.0], [0.0, 0.0]
    for factor in (1.0 - accuracy, 1.0 + accuracy):
        if accuracy == 0.0:
            break
        off = ModalPlant.at(crane, l1 * factor)
        for i in (0, 1):
            omega_error[i] = max(omega_error[i], abs(float(off.omega[i]) - omega[i]))
            off_gain = float(off.beta[i]) / float(off.omega[i]) ** 2
            gain_error[i] = max(gain_error[i], abs(off_gain / gain[i] - 1.0))
    hook = (float(plant.shapes[0, 0]), float(plant.shapes[0, 1]))
    inverse = np.linalg.inv(plant.shapes)
    return _Model(
        plant,
        omega,
        gain,
        (omega_error[0], omega_error[1]),
        (gain_error[0], gain_error[1]),
        hook,
        (float(inverse[0, 0]), float(inverse[0, 1]), float(inverse[1, 0]), float(inverse[1, 1])),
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
        self._model: _Model | None = None
        self._l1: float | None = None  # the last good rope length
        self._l1_read: float | None = None  # the one the state was last propagated with
        self._t: float | None = None  # the time the state is at (the last reading's)
        self._v: float | None = None  # the speed at that time (filtered)
        self._x = [0.0, 0.0, 0.0, 0.0]  # [eta1, eta1', eta2, eta2']
        self._error = [0.0, 0.0]  # open-loop error envelope per mode, rad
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
        on, its uncertainty grows at the new rate from now."""
        self.config = config
        if self._model is not None:
            self._model = _model(self.crane, self._model.plant.l1, config.rope_accuracy)

    def carry(self, crane: CraneParams) -> None:
        """Another payload on the hook: another pendulum, whose swing starts unknown, from
        rest (the soft-PLC hangs a new payload still)."""
        if crane != self.crane:
            self.crane = crane
            self.reset()

    def reset(self) -> None:
        """No model: the estimate restarts from rest at the next valid rope length."""
        self._model = None
        self._l1 = self._l1_read = None
        self._x = [0.0, 0.0, 0.0, 0.0]
        self._error = [0.0, 0.0]
        self._cov = None
        self.estimate = self._estimate(0.0)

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
        if self._model is None:
            self._model = _model(self.crane, self._l1, self.config.rope_accuracy)
        elif abs(self._l1 - self._model.plant.l1) > REPLAN_REL * self._model.plant.l1:
            self._rebuild(self._l1)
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

    def _propagate(self, accel: float, dt: float) -> None:
        """One exact ZOH step of both modes; the error envelope and covariance with it."""
        model = self._model
        assert model is not None
        x = self._x
        q = [0.0, 0.0]
        for i in (0, 1):
            w = model.omega[i]
            c, s = math.cos(w * dt), math.sin(w * dt)
            forced = model.gain[i] * accel
            eta, deta = x[2 * i] - forced, x[2 * i + 1]
            x[2 * i] = eta * c + deta * s / w + forced
            x[2 * i + 1] = -eta * w * s + deta * c
            amplitude = math.hypot(x[2 * i], x[2 * i + 1] / w)
            drift = model.omega_error[i] * dt * amplitude
            pushed = model.gain_error[i] * abs(forced) * 2.0 * abs(math.sin(0.5 * w * dt))
            self._error[i] = min(self._error[i] + drift + pushed, 2.0 * amplitude + pushed)
            q[i] = DRIFT_WEIGHT * drift * drift + pushed * pushed + MODEL_FLOOR_RAD**2
        if self._cov is not None:
            _predict(self._cov, model, dt, q)

    def _correct(self, angle: float | None) -> bool:
        """The Kalman update with the sensor's hook angle; False without a reading."""
        model = self._model
        if angle is None or not math.isfinite(angle) or model is None:
            return False
        if self._cov is None:
            self._cov = _initial_covariance(model, self._error)
        cov, x = self._cov, self._x
        h0, h2 = model.hook
        ph = [h0 * row[0] + h2 * row[2] for row in cov]  # P H' (= (H P)', P symmetric)
        spread = h0 * ph[0] + h2 * ph[2] + math.radians(self.config.sensor_noise_deg) ** 2
        innovation = angle - (h0 * x[0] + h2 * x[2])
        gain = [v / spread for v in ph]
        for r in range(4):
            x[r] += gain[r] * innovation
        for r in range(4):
            for c in range(r, 4):
                cov[r][c] = cov[c][r] = cov[r][c] - 0.5 * (gain[r] * ph[c] + gain[c] * ph[r])
        return True

    def _hoisted(self, before: float, after: float) -> None:
        """The rope went from ``before`` to ``after`` since the last reading. The rope pulls
        the hook towards the trolley, so the hook's angular momentum about it (l1^2 theta1')
        stays; the payload's own rate is not touched by it. Over a hoist the ratios of the
        readings telescope: the rope encoder's noise does not accumulate."""
        model = self._model
        assert model is not None
        s00, s01 = model.hook
        s10, s11 = model.plant.shapes[1, 0], model.plant.shapes[1, 1]
        i00, i01, i10, i11 = model.inverse
        x = self._x
        hook = s00 * x[1] + s01 * x[3]
        payload = hook + s10 * x[1] + s11 * x[3]
        hook *= (before / after) ** 2
        relative = payload - hook
        x[1] = float(i00 * hook + i01 * relative)
        x[3] = float(i10 * hook + i11 * relative)

    def _rebuild(self, l1: float) -> None:
        """The plant at the new rope length, the physical state carried over."""
        old = self._model
        assert old is not None
        new = _model(self.crane, l1, self.config.rope_accuracy)
        modal = np.array([[self._x[0], self._x[1]], [self._x[2], self._x[3]]])
        carried = new.plant.modal_state(old.plant.angles(modal))
        self._x = [float(carried[0, 0]), float(carried[0, 1]), float(carried[1, 0])]
        self._x.append(float(carried[1, 1]))
        if self._cov is not None:
            shape = np.linalg.solve(new.plant.shapes, old.plant.shapes)  # eta_new per eta_old
            t = np.zeros((4, 4))
            t[np.ix_([0, 2], [0, 2])] = shape
            t[np.ix_([1, 3], [1, 3])] = shape
            self._cov = (t @ np.array(self._cov) @ t.T).tolist()
        self._model = new

    # -- what it means -----------------------------------------------------------------------

    def _estimate(self, ahead_s: float, trusted: bool = True) -> SwayEstimate:
        """The estimate of the state ``ahead_s`` after the last reading (free swing)."""
        model = self._model
        if model is None:
            return SwayEstimate(
                (0.0, 0.0, 0.0, 0.0), None, 0.0, 0.0, 0.0, 0.0, False, self.source, False
            )
        eta1, deta1, eta2, deta2 = self._x
        w1, w2 = model.omega
        if ahead_s > 0.0:
            c1, s1 = math.cos(w1 * ahead_s), math.sin(w1 * ahead_s)
            c2, s2 = math.cos(w2 * ahead_s), math.sin(w2 * ahead_s)
            eta1, deta1 = eta1 * c1 + deta1 * s1 / w1, deta1 * c1 - eta1 * w1 * s1
            eta2, deta2 = eta2 * c2 + deta2 * s2 / w2, deta2 * c2 - eta2 * w2 * s2
        hook = model.hook[0] * eta1 + model.hook[1] * eta2
        payload = eta1 + eta2  # each mode's DMP reading is 1 per unit
        amplitude = math.hypot(eta1, deta1 / w1) + math.hypot(eta2, deta2 / w2)
        if self._cov is not None:
            cov = self._cov
            spread = cov[0][0] + cov[1][1] / w1**2 + cov[2][2] + cov[3][3] / w2**2
            uncertainty = 2.0 * math.sqrt(max(spread, 0.0))
        else:
            uncertainty = self._error[0] + self._error[1]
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


def _initial_covariance(model: _Model, error: list[float]) -> list[list[float]]:
    """The first sensor reading's prior: the open-loop error envelope as a spread (with a
    floor of a tenth of a degree, so that a sensor at rest still converges quickly)."""
    floor = math.radians(0.1)
    diag = []
    for i in (0, 1):
        spread = max(error[i], floor) ** 2
        diag += [spread, spread * model.omega[i] ** 2]
    return [[diag[r] if r == c else 0.0 for c in range(4)] for r in range(4)]
