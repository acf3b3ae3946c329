"""The jog's verdicts from the inputs read during a jog (gateway.plc.jog_checks)."""

from __future__ import annotations

from gateway.plc.jog_checks import JogSample, jog_verdicts

HZ_PER_MPS = 166.67


def _jog(
    speed: float, position_rate: float, drive_hz: float | None = None, seconds: float = 2.0
) -> list[JogSample]:
    """A jog at ``speed`` fed back while the position changes at ``position_rate``, the
    drive reporting ``drive_hz`` (by default what the profile's scaling says)."""
    steps = 100
    return [
        JogSample(
            t_s=i * seconds / steps,
            speed_mps=speed,
            position_m=1.0 + position_rate * i * seconds / steps,
            drive_frequency_hz=abs(speed) * HZ_PER_MPS if drive_hz is None else drive_hz,
        )
        for i in range(steps + 1)
    ]


def _failed(samples: list[JogSample], sign: int, hz: float) -> list[str]:
    return [v.check for v in jog_verdicts(samples, sign, hz, HZ_PER_MPS) if not v.ok]


def test_a_jog_that_does_what_it_was_told_passes_every_check() -> None:
    verdicts = jog_verdicts(_jog(-0.03, -0.03), -1, 0.03 * HZ_PER_MPS, HZ_PER_MPS)
    assert [v.check for v in verdicts] == [
        "direction",
        "speed feedback sign",
        "position feedback",
        "Hz per m/s",
        "drive frequency per m/s",
    ]
    assert all(v.ok for v in verdicts)


def test_each_wiring_mistake_fails_its_own_check() -> None:
    hz = 0.03 * HZ_PER_MPS
    # the drive turns the wrong way: position and speed both go down on "forward"
    assert _failed(_jog(-0.03, -0.03), 1, hz) == ["direction", "speed feedback sign"]
    # the speed feedback's sign is inverted in the PLC
    assert _failed(_jog(-0.03, 0.03), 1, hz) == ["speed feedback sign", "position feedback"]
    # the position is scaled in mm where the map says m
    assert _failed(_jog(0.03, 30.0), 1, hz) == ["position feedback"]
    # the profile's hz_per_mps is not the drive's: the drive runs the commanded frequency,
    # the trolley 60 % of the speed asked
    assert _failed(_jog(0.018, 0.018, hz), 1, hz) == ["Hz per m/s", "drive frequency per m/s"]


def test_a_trolley_that_does_not_move_fails_rather_than_divides_by_zero() -> None:
    verdicts = jog_verdicts(_jog(0.0, 0.0), 1, 5.0, HZ_PER_MPS)
    assert not any(v.ok for v in verdicts)
    assert jog_verdicts([], 1, 5.0, HZ_PER_MPS)[0].detail == "no inputs read during the jog"
