"""The first checks a commissioning engineer makes on a jog, from what the PLC reported.

A jog at creep speed in one direction says, from the inputs read during it: whether the
trolley went the way it was told (the position moved in the commanded direction), whether
the speed feedback has the right sign, whether the drive's frequency per m/s matches the
profile's ``hz_per_mps`` (the commanded frequency over the speed fed back, and, where the map
carries ``drive_frequency_hz``, the drive's own), and whether the speed and the position
feedback agree (a position scaled wrongly moves at another speed than the one reported).
Only the steady part counts: the second half of the jog, after the drive's ramp.
"""

from __future__ import annotations

import statistics
from collections.abc import Sequence

from pydantic import BaseModel, ConfigDict

TOLERANCE = 0.10  # relative: a drive's slip and an encoder's resolution stay well inside
STILL_MPS = 1e-3  # slower than this is no movement at creep speed


class JogSample(BaseModel):
    model_config = ConfigDict(frozen=True)

    t_s: float
    speed_mps: float
    position_m: float
    drive_frequency_hz: float | None = None


class Verdict(BaseModel):
    model_config = ConfigDict(frozen=True)

    check: str
    ok: bool
    detail: str

    def line(self, direction: str) -> str:
        return f"{direction}: {self.check}: {'ok' if self.ok else 'FAILED'} ({self.detail})"


def _within(measured: float, expected: float) -> bool:
    return abs(measured - expected) <= TOLERANCE * abs(expected)


def jog_verdicts(
    samples: Sequence[JogSample], sign: int, commanded_hz: float, hz_per_mps: float
) -> list[Verdict]:
    """Verdicts on a jog in direction ``sign`` (+1 forward, -1 reverse) at ``commanded_hz``
    (the setpoint's magnitude) from its ``samples`` (time-ordered, at least two)."""
    if len(samples) < 2:
        return [Verdict(check="feedback", ok=False, detail="no inputs read during the jog")]
    steady = [s for s in samples if s.t_s >= (samples[0].t_s + samples[-1].t_s) / 2]
    steady = steady if len(steady) >= 2 else list(samples[-2:])
    moved = samples[-1].position_m - samples[0].position_m
    speed = statistics.fmean(s.speed_mps for s in steady)
    span = steady[-1].t_s - steady[0].t_s
    slope = (steady[-1].position_m - steady[0].position_m) / span if span > 0 else 0.0
    want = "+" if sign > 0 else "-"
    verdicts = [
        Verdict(
            check="direction",
            ok=moved * sign > 0 and abs(slope) > STILL_MPS,
            detail=f"position moved {moved:+.4f} m, expected {want}",
        ),
        Verdict(
            check="speed feedback sign",
            ok=speed * sign > 0 and abs(speed) > STILL_MPS,
            detail=f"speed read {speed:+.4f} m/s, expected {want}",
        ),
        Verdict(
            check="position feedback",
            ok=abs(speed) > STILL_MPS and _within(slope, speed),
            detail=f"position changes at {slope:+.4f} m/s, speed feedback {speed:+.4f} m/s",
        ),
    ]
    if abs(speed) > STILL_MPS:
        per = commanded_hz / abs(speed)
        verdicts.append(
            Verdict(
                check="Hz per m/s",
                ok=_within(per, hz_per_mps),
                detail=f"{commanded_hz:.2f} Hz commanded for {abs(speed):.4f} m/s: "
                f"{per:.2f} Hz per m/s, the profile's hz_per_mps {hz_per_mps:.2f}",
            )
        )
    else:
        verdicts.append(Verdict(check="Hz per m/s", ok=False, detail="the trolley did not move"))
    drive = [abs(s.drive_frequency_hz) for s in steady if s.drive_frequency_hz is not None]
    if drive and abs(speed) > STILL_MPS:
        per = statistics.fmean(drive) / abs(speed)
        verdicts.append(
            Verdict(
                check="drive frequency per m/s",
                ok=_within(per, hz_per_mps),
                detail=f"the drive reports {statistics.fmean(drive):.2f} Hz at "
                f"{abs(speed):.4f} m/s: {per:.2f} Hz per m/s",
            )
        )
    return verdicts
