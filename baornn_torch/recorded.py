"""Recorded tip paths: a file of points in time (a teleoperation log, a motion-capture track, a planner's
output) as a :class:`~baornn_torch.trajectories.Trajectory`.

:func:`read_recording` reads the file and checks it (each problem one line naming the file, the row and
the value); :class:`Recorded` resamples it onto the run's clock with a natural cubic spline (C², so the
velocity and acceleration the servo is asked for stay continuous), after an optional zero-phase low-pass
filter, and extends it past its ends along its end tangents (a lead-in runs into its first point in
motion, as it does into the circle).

Formats: ``.csv`` and ``.txt`` tables (comma, semicolon, tab or space separated; a header row of names
or none; ``#`` comments), ``.npy`` (a 2-D array) and ``.npz`` (one 2-D array, or ``points`` (N, 3) and
``time`` (N,)).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from .errors import ConfigError, require
from .kinematics import resolve_path
from .trajectories import Trajectory

FORMATS = (".csv", ".txt", ".npy", ".npz")
UNITS = {"m": 1.0, "mm": 1e-3}
FRAMES = ("port", "base")


@dataclass
class Recording:
    """A recording as read: ``times`` (N,) [s] from its first sample, ``points`` (N, 3) [m] as offsets from
    P_rcm (the frame applied), and where it came from."""

    times: np.ndarray
    points: np.ndarray
    source: str

    @property
    def duration(self) -> float:
        """Seconds from the first sample to the last."""
        return float(self.times[-1])


def _table(path: Path) -> tuple[np.ndarray, list[str] | None]:
    """The numbers of a CSV or whitespace table (N, C) and its header's names (None without one)."""
    rows, header, width = [], None, None
    for number, line in enumerate(path.read_text().splitlines(), start=1):
        text = line.split("#", 1)[0].strip()
        if not text:
            continue
        separator = next((s for s in (",", ";", "\t") if s in text), None)
        fields = [f.strip() for f in (text.split(separator) if separator else text.split())]
        try:
            values = [float(f) for f in fields]
        except ValueError:
            if header is None and not rows:
                header = fields
                width = len(fields)
                continue
            bad = next(f for f in fields if not _is_number(f))
            raise ConfigError(f"trajectory.path {path.name}: line {number}: {bad!r} is not a number") from None
        if width is None:
            width = len(values)
        require(
            len(values) == width,
            ConfigError,
            f"trajectory.path {path.name}: line {number} has {len(values)} column(s), the lines before it {width}",
        )
        rows.append(values)
    require(rows, ConfigError, f"trajectory.path {path.name} has no rows of numbers")
    return np.array(rows, dtype=float), header


def _is_number(text: str) -> bool:
    try:
        float(text)
        return True
    except ValueError:
        return False


def _arrays(path: Path) -> tuple[np.ndarray, list[str] | None, np.ndarray | None]:
    """(the file's numbers (N, C), its column names or None, a separate time array or None)."""
    suffix = path.suffix.lower()
    if suffix in (".csv", ".txt"):
        table, header = _table(path)
        return table, header, None
    try:
        loaded = np.load(path, allow_pickle=False)
    except Exception as exc:
        raise ConfigError(f"trajectory.path {path.name} is not a readable {suffix} file: {str(exc).splitlines()[0]}") from None
    if suffix == ".npy":
        return np.atleast_2d(np.asarray(loaded, dtype=float)), None, None
    keys = list(loaded.keys())
    if "points" in keys:
        time = np.asarray(loaded["time"], dtype=float) if "time" in keys else None
        return np.asarray(loaded["points"], dtype=float), None, time
    require(
        len(keys) == 1,
        ConfigError,
        f"trajectory.path {path.name} holds arrays {', '.join(keys)}: give one 2-D array, or 'points' (N, 3) and optionally 'time' (N,)",
    )
    return np.atleast_2d(np.asarray(loaded[keys[0]], dtype=float)), None, None


def _column(path: Path, entry, header, width: int, role: str) -> int:
    """The 0-based index of ``entry`` (a number, or a header name) among ``width`` columns."""
    if isinstance(entry, str) and not entry.lstrip("-").isdigit():
        require(
            header is not None and entry in header,
            ConfigError,
            f"trajectory.path {path.name}: no column named {entry!r} for {role}"
            + (f"; its columns are {', '.join(header)}" if header else " (the file has no header row)"),
        )
        return header.index(entry)
    index = int(entry)
    require(
        0 <= index < width,
        ConfigError,
        f"trajectory.columns: column {index} for {role} is out of range: {path.name} has columns 0..{width - 1}",
    )
    return index


def read_recording(
    path,
    columns=None,
    time_column=None,
    rate: float | None = None,
    units: str = "m",
    frame: str = "port",
    rotation=None,
    offset=None,
    rcm_point=None,
) -> Recording:
    """Read and check the recording at ``path``.

    Args:
        path: ``.csv`` / ``.txt`` (a header row or none), ``.npy`` or ``.npz``.
        columns: the x, y, z columns (0-based indices, or header names); default: a 3-column file's, or
            a 4-column file's last three with time first.
        time_column: the time column [s] (index or name), or None with ``rate``.
        rate: samples per second where the file has no time column.
        units: ``m`` or ``mm`` (the points; time is always in seconds).
        frame: ``port`` (offsets from P_rcm, as the built-in paths are given) or ``base`` (points in the
            robot's base frame; needs ``rcm_point``).
        rotation, offset: a 3×3 rotation and a shift [m] applied to the points first (p ↦ R p + offset),
            to place a recording taken in another frame.

    Raises:
        ConfigError: one line naming the file and the row or value: a missing file, an unknown format, a
            column out of range, NaN or inf, time that does not increase, fewer than 4 points, a rate or
            unit or frame that is not allowed.
    """
    require(path is not None, ConfigError, "trajectory=file needs trajectory.path=<file> (.csv, .txt, .npy or .npz)")
    file = resolve_path(path)
    require(file.is_file(), ConfigError, f"trajectory.path not found: {str(path)!r} (looked at {file})")
    require(
        file.suffix.lower() in FORMATS,
        ConfigError,
        f"trajectory.path {file.name}: unknown format {file.suffix!r}; one of {', '.join(FORMATS)}",
    )
    require(units in UNITS, ConfigError, f"trajectory.units must be one of {list(UNITS)}, got {units!r}")
    require(frame in FRAMES, ConfigError, f"trajectory.frame must be one of {list(FRAMES)}, got {frame!r}")
    table, header, times = _arrays(file)
    require(table.ndim == 2, ConfigError, f"trajectory.path {file.name}: expected a 2-D array of rows, got shape {table.shape}")
    width = table.shape[1]
    if columns is None:
        if width == 3:
            columns = [0, 1, 2]
        elif width == 4 and times is None and time_column is None:
            time_column, columns = 0, [1, 2, 3]
        elif width == 4 and time_column is not None:  # the three columns beside the time
            taken = _column(file, time_column, header, width, "time")
            columns = [i for i in range(4) if i != taken]
        else:
            raise ConfigError(
                f"trajectory.path {file.name} has {width} columns: give trajectory.columns=[x, y, z] (indices from 0, or header names)"
                " and trajectory.time_column, or trajectory.rate"
            )
    require(len(columns) == 3, ConfigError, f"trajectory.columns must name 3 columns (x, y, z), got {list(columns)}")
    xyz = [_column(file, entry, header, width, axis) for entry, axis in zip(columns, "xyz", strict=True)]
    points = table[:, xyz]
    if time_column is not None:
        require(times is None, ConfigError, f"trajectory.time_column: {file.name} has a separate 'time' array; give one or the other")
        times = table[:, _column(file, time_column, header, width, "time")]
    n = points.shape[0]
    require(n >= 4, ConfigError, f"trajectory.path {file.name} has {n} point(s): a cubic path needs at least 4")
    bad = np.flatnonzero(~np.isfinite(points).all(-1))
    if bad.size:  # rows counted from 1, the header not counted
        raise ConfigError(f"trajectory.path {file.name}: row {int(bad[0]) + 1} is not finite: {points[bad[0]].tolist()}")
    if times is None:
        require(
            rate is not None and math.isfinite(rate) and rate > 0,
            ConfigError,
            f"trajectory.path {file.name} has no time column: give trajectory.rate=<Hz> (got {rate!r}) or trajectory.time_column",
        )
        times = np.arange(n) / float(rate)
    else:
        require(
            rate is None,
            ConfigError,
            f"trajectory.rate={rate!r} and a time column: {file.name}'s times say the rate; give one or the other",
        )
        require(times.shape == (n,), ConfigError, f"trajectory.path {file.name}: {times.shape[0]} times for {n} points")
        bad = np.flatnonzero(~np.isfinite(times))
        if bad.size:
            raise ConfigError(f"trajectory.path {file.name}: row {int(bad[0]) + 1}'s time is not finite: {float(times[bad[0]])!r}")
        back = np.flatnonzero(np.diff(times) <= 0)
        if back.size:
            raise ConfigError(
                f"trajectory.path {file.name}: time does not increase at row {int(back[0]) + 2}: "
                f"{float(times[back[0] + 1])!r} s after {float(times[back[0]])!r} s"
            )
        times = times - times[0]
    points = points * UNITS[units]
    if rotation is not None:
        matrix = np.asarray(rotation, dtype=float)
        require(
            matrix.shape == (3, 3) and np.allclose(matrix @ matrix.T, np.eye(3), atol=1e-6) and np.linalg.det(matrix) > 0,
            ConfigError,
            f"trajectory.rotation must be a 3×3 rotation matrix (orthonormal rows, det +1), got {np.asarray(rotation).tolist()}",
        )
        points = points @ matrix.T
    if offset is not None:
        shift = np.asarray(offset, dtype=float)
        require(
            shift.shape == (3,) and np.isfinite(shift).all(),
            ConfigError,
            f"trajectory.offset must be 3 finite numbers [m], got {list(np.atleast_1d(shift))}",
        )
        points = points + shift
    if frame == "base":
        require(rcm_point is not None, ConfigError, "trajectory.frame=base needs the port P_rcm to place the path")
        points = points - np.asarray(rcm_point, dtype=float)
    return Recording(times, points, str(path))


def _natural_spline(times: np.ndarray, values: np.ndarray) -> np.ndarray:
    """Second derivatives (N, 3) of the natural cubic spline through ``values`` (N, 3) at ``times`` (N,)."""
    h = np.diff(times)
    n = len(times)
    lower, diagonal, upper = np.zeros(n), np.ones(n), np.zeros(n)
    rhs = np.zeros_like(values)
    lower[1:-1], diagonal[1:-1], upper[1:-1] = h[:-1], 2 * (h[:-1] + h[1:]), h[1:]
    slopes = np.diff(values, axis=0) / h[:, None]
    rhs[1:-1] = 6 * (slopes[1:] - slopes[:-1])
    # the tridiagonal system, by elimination (Thomas); the ends' second derivatives are 0 (natural)
    c, d = np.zeros(n), np.zeros_like(values)
    c[0], d[0] = upper[0] / diagonal[0], rhs[0] / diagonal[0]
    for i in range(1, n):
        pivot = diagonal[i] - lower[i] * c[i - 1]
        c[i] = upper[i] / pivot
        d[i] = (rhs[i] - lower[i] * d[i - 1]) / pivot
    second = np.zeros_like(values)
    second[-1] = d[-1]
    for i in range(n - 2, -1, -1):
        second[i] = d[i] - c[i] * second[i + 1]
    return second


def low_pass(values: np.ndarray, rate: float, cutoff: float) -> np.ndarray:
    """``values`` (N, 3) sampled at ``rate`` [Hz] through a zero-phase second-order Butterworth low-pass at
    ``cutoff`` [Hz] (forward and backward, the ends padded by odd reflection): no lag, the path's shape kept
    below the cut-off, measurement noise above it taken out."""
    require(
        math.isfinite(cutoff) and 0 < cutoff < rate / 2,
        ConfigError,
        f"trajectory.smooth must be a cut-off in (0, {rate / 2:g}) Hz (below half the recording's {rate:g} Hz), got {cutoff!r}",
    )
    k = math.tan(math.pi * cutoff / rate)
    norm = 1 / (1 + math.sqrt(2) * k + k * k)
    b0 = k * k * norm
    b = (b0, 2 * b0, b0)
    a = (2 * (k * k - 1) * norm, (1 - math.sqrt(2) * k + k * k) * norm)
    pad = min(len(values) - 1, 3 * math.ceil(rate / cutoff))

    def run(x: np.ndarray) -> np.ndarray:
        y = np.empty_like(x)
        z2 = (b[2] - a[1]) * x[0]
        z1 = (b[1] - a[0]) * x[0] + z2  # at rest at the first value
        for i, xi in enumerate(x):
            yi = b[0] * xi + z1
            z1 = b[1] * xi - a[0] * yi + z2
            z2 = b[2] * xi - a[1] * yi
            y[i] = yi
        return y

    padded = np.concatenate([2 * values[0] - values[pad:0:-1], values, 2 * values[-1] - values[-2 : -pad - 2 : -1]])
    filtered = run(run(padded)[::-1])[::-1]
    return filtered[pad : pad + len(values)]


class Recorded(Trajectory):
    """A recorded path as a trajectory: x_r(s) = P_rcm + p(s · span), p the natural cubic spline through the
    recording's points (offsets from P_rcm), after ``smooth`` (a low-pass cut-off [Hz], or None).

    ``span`` [s] is the run's length (T · dt): s ∈ [0, 1] covers it, so step k is at k · dt seconds from
    the first sample. Beyond the recording's ends the path goes on along its end tangents (a lead-in before
    the first point, a run longer than the file)."""

    def __init__(self, recording: Recording, span: float | None = None, smooth: float | None = None) -> None:
        times, points = recording.times, recording.points
        if smooth is not None:
            intervals = np.diff(times)
            require(
                np.allclose(intervals, intervals.mean(), rtol=1e-3, atol=0.0),  # logged times carry rounding
                ConfigError,
                f"trajectory.smooth filters an evenly sampled recording; {Path(recording.source).name}'s intervals run from "
                f"{intervals.min():.6g} to {intervals.max():.6g} s",
            )
            points = low_pass(points, 1 / intervals.mean(), float(smooth))
        self.recording = recording
        self.times, self.points = times, points
        self.span = recording.duration if span is None else float(span)
        require(math.isfinite(self.span) and self.span > 0, ConfigError, f"a recorded path needs a run of > 0 s, got {self.span!r}")
        self._second = _natural_spline(times, points)
        h = times[-1] - times[-2]
        self._start_velocity = self._derivative(0, 0.0)
        self._end_velocity = self._derivative(len(times) - 2, h)

    def _derivative(self, i: int, u: float) -> np.ndarray:
        """dp/dt inside interval i at u seconds from its start."""
        t, p, m = self.times, self.points, self._second
        h = t[i + 1] - t[i]
        return (p[i + 1] - p[i]) / h - h * (2 * m[i] + m[i + 1]) / 6 + m[i] * u + (m[i + 1] - m[i]) * u * u / (2 * h)

    def at(self, t: np.ndarray) -> np.ndarray:
        """p(t) (N, 3) [m] at times ``t`` (N,) [s] from the first sample."""
        times, points, m = self.times, self.points, self._second
        inside = np.clip(t, times[0], times[-1])
        i = np.clip(np.searchsorted(times, inside, side="right") - 1, 0, len(times) - 2)
        h = times[i + 1] - times[i]
        a, b = (times[i + 1] - inside) / h, (inside - times[i]) / h
        value = (
            a[:, None] * points[i]
            + b[:, None] * points[i + 1]
            + ((a**3 - a)[:, None] * m[i] + (b**3 - b)[:, None] * m[i + 1]) * (h * h)[:, None] / 6
        )
        before, after = t < times[0], t > times[-1]
        value[before] = points[0] + (t[before] - times[0])[:, None] * self._start_velocity
        value[after] = points[-1] + (t[after] - times[-1])[:, None] * self._end_velocity
        return value

    def offsets(self, s: torch.Tensor) -> torch.Tensor:
        """The spline at times s · span (N,) → offsets (N, 3) from P_rcm."""
        return torch.as_tensor(self.at(s.detach().cpu().double().numpy() * self.span), dtype=torch.float64)


def from_file(path, smooth: float | None = None, span: float | None = None, **reading) -> Recorded:
    """A recorded tip path from a file as a :class:`Recorded` trajectory: the object ``trajectory=file`` runs.

    Args:
        path, reading: the file and how to read it, as :func:`read_recording` takes them (``columns``,
            ``time_column``, ``rate``, ``units``, ``frame``, ``rotation``, ``offset``, ``rcm_point``).
        smooth: a low-pass cut-off [Hz] for a noisy recording (zero-phase), or None.
        span: the run's length [s] that s ∈ [0, 1] covers; default the recording's duration.
    """
    return Recorded(read_recording(path, **reading), span=span, smooth=smooth)
