"""What a slower control cycle does to the shaped move: residual swing against cycle_s.

A PLC that answers once per scan may need a cycle of 0.1-0.5 s (``gateway.plc.timing``),
above today's cap of 0.2 s. The shaped velocity profile is sampled once a cycle and held
(the drive gets a new setpoint each cycle), so a long cycle turns the shaper's pulses into
coarse steps. This bench runs the same press-cruise-release in the virtual rig (the cycle
against the soft-PLC's plant, in virtual time: the figures are the model's, no host's) for
each cycle, the timings around it scaled with it, and prints the residual DMP swing after
the acceleration and after the stop. Baseline: the profile's own cycle, in the same run.

    python bench/cycle_shaping.py [--profile P] [--cycles 0.02,0.05,0.1,0.2,0.25,0.3,0.5]
"""

from __future__ import annotations

import argparse
import asyncio
import tempfile
from pathlib import Path

from gateway.codes import GatewayState
from gateway.demo.swing_report import load_recording, transition_swings
from gateway.profiles import ControlConfig, Profile, load_profile
from sim_plant.virtual_rig import VirtualRig

CRUISE_S = 3.0
SETTLE_S = 8.0


def at_cycle(profile: Profile, cycle_s: float) -> Profile:
    """``profile`` with ``cycle_s`` and the timings that must follow it scaled with it
    (``model_construct``: beyond today's cap on purpose)."""
    control = ControlConfig.model_construct(
        **{
            **profile.control.model_dump(),
            "cycle_s": cycle_s,
            "request_timeout_s": cycle_s / 2,
            "plc_heartbeat_timeout_s": max(0.2, 3 * cycle_s),
            "link_loss_s": max(0.15, 3 * cycle_s),
            "plc_watchdog_s": max(0.3, 5 * cycle_s),
        }
    )
    simulator = dict(profile.simulator)
    simulator["plc"] = {**simulator.get("plc", {}), "watchdog_s": max(0.3, 5 * cycle_s)}
    return profile.model_copy(update={"control": control, "simulator": simulator})


async def move(profile: Profile, directory: Path) -> tuple[float, float]:
    """Residual DMP swing (deg) after the acceleration and after the stop."""
    record = directory / "recording.csv"
    async with VirtualRig(profile, record=record) as rig:
        await rig.run_until(lambda: rig.status.state is GatewayState.IDLE, 5, "idle")
        await rig.run_for(0.5)
        pressed = rig.time_s
        rig.press("forward")
        await rig.run_until(lambda: rig.status.state is GatewayState.CRUISING, 20, "cruising")
        await rig.run_for(CRUISE_S)
        rig.release("forward")
        await rig.run_for(SETTLE_S + 4.0)
        assert rig.recorder is not None
        rig.recorder.flush()
        recording = load_recording(record)
    rows = transition_swings(recording, [(pressed, "erl")], window_s=SETTLE_S)
    accel = max((r.residual_dmp_deg for r in rows if r.kind == "accelerate"), default=-1.0)
    stop = max((r.residual_dmp_deg for r in rows if r.kind == "decelerate"), default=-1.0)
    return accel, stop


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--profile", default="tests/profiles/warehouse-foreign-modbus.toml")
    parser.add_argument("--cycles", default="0.02,0.05,0.1,0.2,0.25,0.3,0.5")
    args = parser.parse_args()
    profile = load_profile(args.profile)
    cycles = [profile.control.cycle_s] + [float(c) for c in args.cycles.split(",")]
    print(f"profile {profile.name}: press, cruise {CRUISE_S:g} s, release; settle {SETTLE_S:g} s")
    print(f"{'cycle_s':>8}  {'accel residual deg':>18}  {'stop residual deg':>17}")
    for index, cycle_s in enumerate(cycles):
        with tempfile.TemporaryDirectory() as directory:
            accel, stop = asyncio.run(move(at_cycle(profile, cycle_s), Path(directory)))
        label = " (baseline: the profile's)" if index == 0 else ""
        print(f"{cycle_s:>8g}  {accel:>18.5f}  {stop:>17.5f}{label}")


if __name__ == "__main__":
    main()
