"""Swing per transition, measured from a soft-PLC recording (its CSV, 10 ms rows).

A transition is a stretch in which the trolley speed changes; it ends when the speed has
stopped changing (the paper's definition of when residual swing starts counting) and
stays steady for a second, so the coast between a profile's two pulses is inside it. For
each one: duration, peak DMP swing, and residual DMP and hook swing over the window after
it (until the next transition starts, at most ``window_s``).
"""

from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np
from pydantic import BaseModel

from gateway.plc.signal_names import AxisName

SPEED_STEADY_MPS = 2e-6  # speed change per row below which the trolley counts as steady
STEADY_S = 1.0  # ... for this long: longer than the coast between two pulses of a profile


class TransitionSwing(BaseModel):
    index: int
    label: str
    kind: str  # "accelerate" or "decelerate"
    start_s: float
    end_s: float
    duration_s: float
    max_dmp_deg: float
    residual_dmp_deg: float
    residual_hook_deg: float
    window_s: float


def load_recording(path: str | Path) -> dict[str, np.ndarray]:
    with Path(path).open(newline="") as handle:
        rows = list(csv.DictReader(handle))
    if not rows:
        raise ValueError(f"{path}: the recording is empty")
    return {key: np.array([float(row[key]) for row in rows]) for key in rows[0]}


def find_transitions(t: np.ndarray, speed: np.ndarray) -> list[tuple[int, int]]:
    """(first, last) row indices of each stretch where the speed changes."""
    changing = np.abs(np.diff(speed)) > SPEED_STEADY_MPS
    steady_rows = max(1, round(STEADY_S / float(np.median(np.diff(t)))))
    spans: list[tuple[int, int]] = []
    start = None
    quiet = 0
    for i, moving in enumerate(changing):
        if moving:
            if start is None:
                start = i
            quiet = 0
            last = i + 1
        elif start is not None:
            quiet += 1
            if quiet >= steady_rows:
                spans.append((start, last))
                start = None
    if start is not None:
        spans.append((start, last))
    return spans


def transition_swings(
    recording: dict[str, np.ndarray],
    labels: list[tuple[float, str]],
    window_s: float = 10.0,
    axis: AxisName = "trolley",
) -> list[TransitionSwing]:
    """Measure every transition of ``axis``, in its plane; ``labels`` are (from time,
    label) of what was running."""
    t = recording["t_s"]
    plane = "" if axis == "trolley" else f"{axis}_"
    speed = recording[f"{axis}_speed_mps"]
    theta1, theta2 = recording[f"{plane}theta1_rad"], recording[f"{plane}theta2_rad"]
    dmp = np.degrees(np.abs(theta1 + theta2))
    hook = np.degrees(np.abs(theta1))
    spans = find_transitions(t, speed)
    results = []
    for n, (first, last) in enumerate(spans):
        start, end = t[first], t[last]
        next_start = t[spans[n + 1][0]] if n + 1 < len(spans) else math.inf
        window_end = min(end + window_s, next_start, t[-1])
        after = (t >= end) & (t <= window_end)
        label = next((name for since, name in reversed(labels) if since <= start), "")
        results.append(
            TransitionSwing(
                index=n + 1,
                label=label,
                kind="accelerate" if abs(speed[last]) > abs(speed[first]) else "decelerate",
                start_s=float(start),
                end_s=float(end),
                duration_s=float(end - start),
                max_dmp_deg=float(dmp[(t >= start) & (t <= window_end)].max()),
                residual_dmp_deg=float(dmp[after].max()) if after.any() else math.nan,
                residual_hook_deg=float(hook[after].max()) if after.any() else math.nan,
                window_s=float(window_end - end),
            )
        )
    return results


def format_swings(rows: list[TransitionSwing]) -> str:
    lines = [
        f"{'#':>2} {'method':<10} {'transition':<11} {'start s':>8} {'t_trans s':>9} "
        f"{'max DMP°':>9} {'res DMP°':>9} {'res hook°':>9} {'window s':>8}"
    ]
    for r in rows:
        lines.append(
            f"{r.index:>2} {r.label:<10} {r.kind:<11} {r.start_s:>8.2f} {r.duration_s:>9.3f} "
            f"{r.max_dmp_deg:>9.3f} {r.residual_dmp_deg:>9.4f} {r.residual_hook_deg:>9.4f} "
            f"{r.window_s:>8.1f}"
        )
    return "\n".join(lines)
