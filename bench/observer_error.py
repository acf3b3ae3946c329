"""The sway observer's error against the nonlinear model: model error, input filter, cost.

    python bench/observer_error.py [--quick]

1. Model error. The real pendulum (``gateway.physics.integrate.simulate``, RK4 at 1 ms)
   has a rope 10 % shorter or longer than the length the observer models (the PLC's
   reading); baseline in the same run: the nominal rope. An unshaped move (a_max up to
   v_max, 1 s cruise, a stop at 3 a_max) excites the swing; the observer reads the speed
   quantised to 1 mm/s every 20 ms, open loop and with a swing sensor (hook angle, 0.1 deg
   noise, seeded). Printed 1, 5 and 20 s after the stop: the envelope's error (the
   estimate's swing amplitude against the simulator's, % of the simulator's), the angle's
   (the envelope of the error itself: the real state in the model's modes minus the
   estimate, the largest angle error the two can reach, % of the swing's envelope), the
   uncertainty the observer reports (deg, its bound on that error) and whether it trusts
   itself. The move leaves 2.7 deg (lab rig, 0.31 m) to 3.7 deg (1.3 m), 8.2 deg on the
   industrial example at 8 m.
2. The input filter: a first-order filter on the measured speed (0 = none, the default)
   against the lag it adds, nominal plant.
3. Hoisting: a swing set going at 1.3 m, the hook hoisted to 0.5 m at 0.1 m/s, on the
   simulator's nonlinear plant (rope-rate terms included); baseline in the same run: the
   observer without the hook's angular momentum kept between readings.
4. Cost per update (a micro-benchmark): the observer's open-loop update, with the Kalman
   correction, and a supervisor cycle with the observers' share of it, on the lab rig;
   baseline in the same run: the modal step written with numpy (``ModalPlant.step``).
"""

from __future__ import annotations

import argparse
import math
import random
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from gateway.control.supervisor import Supervisor  # noqa: E402
from gateway.control.sway_observer import SwayObserver  # noqa: E402
from gateway.physics.integrate import simulate  # noqa: E402
from gateway.physics.modal_plant import ModalPlant  # noqa: E402
from gateway.physics.model import DmpModel  # noqa: E402
from gateway.physics.modes import modal_dmp_amplitudes  # noqa: E402
from gateway.physics.params import CraneParams  # noqa: E402
from gateway.plc.signals import AxisInputs, PlcInputs  # noqa: E402
from gateway.profiles import ObserverConfig, load_profile  # noqa: E402
from sim_plant.plant import Plant  # noqa: E402

H = 0.001
CYCLE = 0.020
PER = round(CYCLE / H)
NOISE_DEG = 0.1
AFTER_S = (1.0, 5.0, 20.0)


def move(crane: CraneParams, duration_s: float) -> tuple[np.ndarray, float]:
    """The unshaped move's speed every H, and when its stop ends."""
    t = np.arange(round(duration_s / H) + 1) * H
    up, cruise, down = crane.v_max / crane.a_max, 1.0, crane.v_max / (3 * crane.a_max)
    v = np.clip(crane.a_max * t, 0, crane.v_max)
    braking = t > up + cruise
    v[braking] = np.clip(crane.v_max - 3 * crane.a_max * (t[braking] - up - cruise), 0, None)
    return v, up + cruise + down


def real_swing(crane: CraneParams, l1: float, v: np.ndarray) -> tuple[np.ndarray, ...]:
    """The real pendulum every cycle: hook angle, payload angle, envelope, and the state
    [theta1, theta2, theta1', theta2'] (4, n)."""
    history = simulate(DmpModel.for_lengths(crane, [l1]), v, H)
    th1, th2 = history.theta1[:, 0], history.theta2[:, 0]
    w1, w2 = np.gradient(th1, H)[::PER], np.gradient(th2, H)[::PER]
    th1, th2 = th1[::PER], th2[::PER]
    state = np.vstack([th1, th2, w1, w2])
    envelope = modal_dmp_amplitudes(crane, np.full(th1.size, l1), state)
    return th1, th1 + th2, envelope.sum(axis=1), state


def error_envelope(model: ModalPlant, estimate: tuple[float, ...], real: np.ndarray) -> float:
    """The envelope of the estimate's error (rad): the real state in the model's modes,
    minus the estimate, each mode's error swinging at its own frequency (the quantity
    the observer's uncertainty bounds)."""
    error = model.modal_state(real) - np.array([estimate[:2], estimate[2:]])
    return float(np.hypot(error[:, 0], error[:, 1] / model.omega).sum())


def run_observer(
    crane: CraneParams,
    l1: float,
    v: np.ndarray,
    hook: np.ndarray | None,
    speed_filter_s: float = 0.0,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, list[tuple[float, ...]]]:
    config = ObserverConfig(sensor_noise_deg=NOISE_DEG)
    observer = SwayObserver(crane, config, "speed", speed_filter_s=speed_filter_s)
    rng = random.Random(7)
    rows = []
    for k, speed in enumerate(v[::PER]):
        angle = None if hook is None else hook[k] + math.radians(rng.gauss(0.0, NOISE_DEG))
        reading = AxisInputs(speed_mps=round(speed * 1000) / 1000, swing_angle_rad=angle)
        e = observer.update(k * CYCLE, reading, l1, 0.0)
        rows.append((e.payload_deg, e.amplitude_deg, e.uncertainty_deg, e.trusted, e.state))
    payload, amplitude, uncertainty, trusted = (
        np.array(column) for column in list(zip(*rows, strict=True))[:4]
    )
    return payload, amplitude, uncertainty, trusted, [row[4] for row in rows]


def model_error(quick: bool) -> None:
    lab = load_profile(REPO / "plc_profiles" / "lab-rig-modbus.toml").crane
    industrial = load_profile(REPO / "plc_profiles" / "industrial-example-modbus.toml").crane
    cases = [("lab", lab, 1.3), ("lab", lab, 0.31)]
    if not quick:
        cases += [("lab", lab, 0.77), ("industrial", industrial, 8.0)]
    print(
        "1. Model error: the real rope off the modelled one, unshaped move; errors after the stop"
    )
    print(
        f"{'crane':<10} {'l1 m':>5} {'rope':>6} {'sensor':>6} | "
        + " | ".join(f"{'t+' + format(a, 'g') + ' s':>7} env% ang% unc° tr" for a in AFTER_S)
    )
    for name, crane, l1 in cases:
        for factor in (1.0, 0.9, 1.1):
            v, stopped = move(crane, 30.0)
            hook, _payload, envelope, state = real_swing(crane, l1 * factor, v)
            model = ModalPlant.at(crane, l1)
            for sensed in (False, True):
                est = run_observer(crane, l1, v, hook if sensed else None)
                cells = []
                for after in AFTER_S:
                    k = round((stopped + after) / CYCLE)
                    env = math.degrees(envelope[k])
                    env_error = abs(est[1][k] - env) / env * 100
                    angle_error = math.degrees(error_envelope(model, est[4][k], state[:, k]))
                    cells.append(
                        f"{'':>7} {env_error:>4.0f} {angle_error / env * 100:>4.0f} "
                        f"{est[2][k]:>4.1f} {'y' if est[3][k] else 'n':>2}"
                    )
                label = f"{factor - 1:+.0%}" if factor != 1.0 else "exact"
                print(
                    f"{name:<10} {l1:>5.2f} {label:>6} {'0.1°' if sensed else 'none':>6} | "
                    + " | ".join(cells)
                )


def input_filter() -> None:
    lab = load_profile(REPO / "plc_profiles" / "lab-rig-modbus.toml").crane
    print("\n2. Input filter on the measured speed (nominal plant, 5-25 s after the stop)")
    print(f"{'l1 m':>5} {'filter s':>8} {'envelope err %':>14} {'angle err % of env':>18}")
    for l1 in (0.31, 1.3):
        v, stopped = move(lab, 30.0)
        _hook, payload, envelope, _state = real_swing(lab, l1, v)
        after = slice(round((stopped + 5) / CYCLE), round((stopped + 25) / CYCLE))
        env = np.degrees(envelope[after])
        for tau in (0.0, 0.02, 0.04, 0.1):
            est = run_observer(lab, l1, v, None, tau)
            env_error = np.abs(est[1][after] / env - 1).max() * 100
            angle_error = (np.abs(est[0][after] - np.degrees(payload[after])) / env).max() * 100
            print(f"{l1:>5.2f} {tau:>8.2f} {env_error:>14.2f} {angle_error:>18.2f}")


class _WithoutMomentum(SwayObserver):
    """The baseline: the rope's change only re-evaluates the modes."""

    def _hoisted(self, before: float, after: float) -> None:
        return None


def hoisting() -> None:
    lab = load_profile(REPO / "plc_profiles" / "lab-rig-modbus.toml").crane
    print("\n3. Hoisting 1.3 -> 0.5 m at 0.1 m/s under a swing (nonlinear plant)")
    print(f"{'observer':<34} {'worst envelope err %':>20} {'end: real deg':>13} {'est deg':>8}")
    v, _stopped = move(lab, 25.0)
    for name, kind in (
        ("l1^2 theta1' kept (the observer)", SwayObserver),
        ("modes re-evaluated only (baseline)", _WithoutMomentum),
    ):
        plant = Plant(lab, 1.3)
        observer = kind(lab, ObserverConfig(), "speed")
        worst = 0.0
        for k in range(round(25.0 / CYCLE) + 1):
            rope = max(0.5, 1.3 - 0.1 * max(0.0, k * CYCLE - 4.0))
            for i in range(PER if k else 0):
                speed = float(v[(k - 1) * PER + i + 1])
                plant.step(speed, H, (rope - plant.rope_length_m) / H)
            reading = AxisInputs(speed_mps=round(plant.speed_mps * 1000) / 1000)
            e = observer.update(k * CYCLE, reading, round(plant.rope_length_m, 3), 0.0)
            real = math.degrees(plant.swing_amplitude_rad())
            if k * CYCLE > 4.0:
                worst = max(worst, abs(e.amplitude_deg / real - 1))
        print(f"{name:<34} {worst * 100:>20.1f} {real:>13.2f} {e.amplitude_deg:>8.2f}")


def per_call_us(call, count: int, repeats: int = 5) -> float:
    """The best of ``repeats`` runs (a loaded host only ever adds to a run)."""
    best = math.inf
    for _ in range(repeats):
        start = time.perf_counter()
        for k in range(count):
            call(k)
        best = min(best, (time.perf_counter() - start) / count * 1e6)
    return best


def cost() -> None:
    profile = load_profile(REPO / "plc_profiles" / "lab-rig-modbus.toml")
    crane = profile.crane
    plant = ModalPlant.at(crane, 1.0)
    modal = np.zeros((2, 2))
    count = 20000

    def numpy_step(k: int) -> None:
        nonlocal modal
        modal = plant.step(modal, 0.01 * math.sin(k * 0.01), CYCLE)

    open_loop = SwayObserver(crane, profile.observer, "speed")
    sensed = SwayObserver(crane, profile.observer, "speed")
    readings = [AxisInputs(speed_mps=0.001 * (k % 50)) for k in range(100)]
    with_angle = [AxisInputs(speed_mps=0.001 * (k % 50), swing_angle_rad=1e-3) for k in range(100)]

    supervisor = Supervisor(profile)
    cycle_inputs = [
        PlcInputs(
            estop_ok=True,
            remote_enable=True,
            rope_length_m=1.0,
            plc_heartbeat=k,
            axes={"trolley": AxisInputs(drive_ready=True, speed_mps=0.001 * (k % 50))},
        )
        for k in range(100)
    ]

    def cycle(k: int) -> None:
        supervisor.step(k * CYCLE, cycle_inputs[k % 100])

    def observers_only(k: int) -> None:
        supervisor._observe(k * CYCLE, cycle_inputs[k % 100].axes, 1.0)

    rows = [
        ("ModalPlant.step (numpy, baseline)", per_call_us(numpy_step, count)),
        (
            "observer update, open loop",
            per_call_us(lambda k: open_loop.update(k * CYCLE, readings[k % 100], 1.0, 0.0), count),
        ),
        (
            "observer update, Kalman",
            per_call_us(lambda k: sensed.update(k * CYCLE, with_angle[k % 100], 1.0, 0.0), count),
        ),
        ("supervisor cycle (observer included)", per_call_us(cycle, 5000)),
        ("  of it the observers", per_call_us(observers_only, count)),
    ]
    print("\n4. Cost per call, lab rig, one axis (this host, as loaded now)")
    for name, us in rows:
        print(f"{name:<38} {us:>8.1f} us")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="two rope lengths only")
    args = parser.parse_args()
    print(f"load average {' '.join(f'{x:.1f}' for x in __import__('os').getloadavg())}")
    model_error(args.quick)
    input_filter()
    hoisting()
    cost()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
