"""Write the example recording ``baornn_torch/data/recordings/needle_driving.csv``: the tool tip driving a
needle through four stitches, as a motion-capture log of a teleoperated instrument would give it.

The motion, in the port's frame (offsets from P_rcm, mm; z up, out of the body): each stitch is an arc of
8 mm radius about an axis along y, 100 mm below the port, the tip sweeping from 75° on one side of straight
down to 75° on the other in 1.5 s; between stitches the tip lifts 3 mm and moves 6 mm along the axis to the
next stitch's start in 1.0 s. Each segment follows a minimum-jerk profile (at rest at its ends), so the
motion is smooth. Sampled at 30 Hz, with N(0, (0.02 mm)²) measurement noise per axis (seeded), written
as ``t_s,x_mm,y_mm,z_mm`` with a header.

Run ``python scripts/make_recording.py`` to write it again (the same file: the noise is seeded).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

OUT = Path(__file__).resolve().parent.parent / "baornn_torch" / "data" / "recordings" / "needle_driving.csv"
RATE = 30.0  # Hz
RADIUS, DEPTH, SWEEP = 8.0, 100.0, math.radians(75)  # mm, mm, rad each side of straight down
LIFT, PITCH = 3.0, 6.0  # mm
STITCH_S, TRANSFER_S, STITCHES = 1.5, 1.0, 4
NOISE = 0.02  # mm


def minimum_jerk(s: np.ndarray) -> np.ndarray:
    """10 s³ − 15 s⁴ + 6 s⁵: from 0 to 1 with zero velocity and acceleration at both ends."""
    return s**3 * (10 - 15 * s + 6 * s * s)


def arc(y: float, phase: np.ndarray) -> np.ndarray:
    """Points of the stitch at y for needle angles ``phase`` (0: straight down)."""
    return np.stack([RADIUS * np.sin(phase), np.full_like(phase, y), -DEPTH - RADIUS * np.cos(phase)], axis=-1)


def tip(t: np.ndarray) -> np.ndarray:
    """The noiseless tip path (N, 3) [mm] at times ``t`` (N,) [s]."""
    period = STITCH_S + TRANSFER_S
    out = np.zeros((len(t), 3))
    for i, time in enumerate(t):
        k = min(int(time // period), STITCHES - 1)
        local = time - k * period
        y = (k - (STITCHES - 1) / 2) * PITCH
        if local <= STITCH_S or k == STITCHES - 1:
            s = min(local / STITCH_S, 1.0)
            out[i] = arc(y, np.array([-SWEEP + 2 * SWEEP * minimum_jerk(np.array(s))]))[0]
        else:
            s = (local - STITCH_S) / TRANSFER_S
            start, end = arc(y, np.array([SWEEP]))[0], arc(y + PITCH, np.array([-SWEEP]))[0]
            out[i] = start + (end - start) * minimum_jerk(np.array(s)) + np.array([0.0, 0.0, LIFT * math.sin(math.pi * s)])
    return out


def main() -> Path:
    duration = STITCHES * STITCH_S + (STITCHES - 1) * TRANSFER_S
    t = np.arange(round(duration * RATE) + 1) / RATE
    points = tip(t) + np.random.default_rng(2026).normal(0.0, NOISE, size=(len(t), 3))
    OUT.parent.mkdir(parents=True, exist_ok=True)
    lines = ["t_s,x_mm,y_mm,z_mm"] + [f"{time:.6f},{x:.4f},{y:.4f},{z:.4f}" for time, (x, y, z) in zip(t, points, strict=True)]
    OUT.write_text("\n".join(lines) + "\n")
    return OUT


if __name__ == "__main__":
    print(main())
