"""Observers that consume a rollout as it runs: TensorBoard and a console progress bar.

They attach to :class:`~baornn_torch.rollout.UnrolledNetwork` through its observer hooks; the cell and
the rollout never import them.
"""

from __future__ import annotations

import sys
from pathlib import Path

import torch

from .errors import ConfigError, require
from .rollout import STACKED_FIELDS, Observer, Rollout, SettleReport, StepRecord

MM = 1e3


class TensorBoardObserver(Observer):
    """Scalars (mean and max over trials), histograms over trials, figures and HParams.

    Everything goes into ``log_dir`` itself (HParams included), so ``tensorboard --logdir`` over a
    sweep directory shows every job in one HParams table.

    With ``scalar_every`` = n > 1 the scalars are written once per window of n control steps, at its
    last step: the mean over the window and its trials, the max over the window (so no spike is lost),
    and safety counts summed over the window. The window is kept on the device and read once per
    window, so a long run syncs with the host n times less often. A last, shorter window is written
    at the end of the run.
    """

    SERIES = ("tracking_error_mm", "d_perp_mm", "kappa", "g", "acceptance_rate")

    def __init__(self, log_dir: str | Path, histogram_every: int = 50, scalar_every: int = 1) -> None:
        from torch.utils.tensorboard import SummaryWriter

        require(
            int(scalar_every) == scalar_every and scalar_every >= 1,
            ConfigError,
            f"logging.scalar_every must be an integer >= 1, got {scalar_every!r}",
        )
        self.log_dir = Path(log_dir)
        self.writer = SummaryWriter(log_dir=str(self.log_dir))
        self.histogram_every = max(1, int(histogram_every))
        self.scalar_every = int(scalar_every)
        self._window: dict | None = None  # per series: [sum, max, count]; "safety": per-flag sums
        self._last_step = -1

    def on_settled(self, report: SettleReport) -> None:
        """Log the insertion phase's iterations and residuals."""
        self.writer.add_scalar("settle/iterations_max", float(report.iterations.max()), 0)
        self.writer.add_scalar("settle/tracking_mm_max", float(report.tracking_error.max()) * MM, 0)
        self.writer.add_scalar("settle/rcm_mm_max", float(report.d_perp.max()) * MM, 0)

    def on_step(self, record: StepRecord) -> None:
        """Log one control step's scalars (and histograms every ``histogram_every`` steps)."""
        step = record.step
        series = dict(
            zip(self.SERIES, (record.tracking_error * MM, record.d_perp * MM, record.kappa, record.g, record.acceptance), strict=True)
        )
        if record.plant is not None:  # a physics plant's readings: plant/torque_fraction, plant/servo_lag_rad, ...
            series.update({f"plant/{name}": value for name, value in record.plant.items()})
        window = self._window if self._window is not None else {}
        for name, values in series.items():
            values = values.detach()
            if name in window:
                total, peak, count = window[name]
                window[name] = [total + values.sum(), torch.maximum(peak, values.max()), count + values.numel()]
            else:
                window[name] = [values.sum(), values.max(), values.numel()]
        if record.flags is not None:
            counts = torch.stack([(record.flags & 1 > 0).sum(), (record.flags & 8 > 0).sum()])
            window["safety"] = window["safety"] + counts if "safety" in window else counts
        self._window, self._last_step = window, step
        if (step + 1) % self.scalar_every == 0:
            self._write_window()
        if step % self.histogram_every == 0 and record.tracking_error.numel() > 1:
            self.writer.add_histogram("hist/tracking_error_mm", series["tracking_error_mm"].detach().cpu(), step)
            self.writer.add_histogram("hist/d_perp_mm", series["d_perp_mm"].detach().cpu(), step)

    def _write_window(self) -> None:
        """The window's scalars as one event: one Summary with a value per tag (TensorBoard reads each tag's
        series out of it as out of one event per tag), read off the device in one transfer. One add_scalar
        per tag cost about 0.2 ms each, a tenth of a MuJoCo run's step."""
        from torch.utils.tensorboard.summary import Summary

        window, step = self._window, self._last_step
        if not window:
            return
        names = [n for n in window if n != "safety"]
        totals = torch.stack([window[n][0].to(torch.float64) for n in names] + [window[n][1].to(torch.float64) for n in names])
        values = totals.tolist()
        tags: list[tuple[str, float]] = []
        for i, name in enumerate(names):
            tags += [(f"{name}/mean", values[i] / window[name][2]), (f"{name}/max", values[len(names) + i])]
        if "safety" in window:
            incision, held = window["safety"].tolist()
            tags += [("safety/incision_violations", float(incision)), ("safety/held", float(held))]
        summary = Summary(value=[Summary.Value(tag=tag, simple_value=value) for tag, value in tags])
        self.writer._get_file_writer().add_summary(summary, step)
        self._window = None

    def on_end(self, rollout: Rollout) -> None:
        """Flush the last window and the run's summary."""
        self._write_window()

    def on_fault(self, event: dict) -> None:
        """Each fault event at its step: a scalar faults/<event> (the trial, or 1) and a line of text."""
        step = int(event["step"])
        self.writer.add_scalar(f"faults/{event['event']}", float(event.get("trial", 0)) + 1.0, step)
        details = ", ".join(f"{key}={value}" for key, value in event.items() if key not in ("event", "step"))
        self.writer.add_text("faults", f"step {step}: {event['event']}: {details}", step)

    def add_pictures(self, paths) -> None:
        """Log the run's saved figures (PNG files) under ``figures/<name>``: the pictures as saved, their bytes
        as they are (a figure given to TensorBoard is drawn a second time: 0.18 s each, measured once)."""
        from PIL import Image
        from tensorboard.compat.proto.summary_pb2 import Summary

        for path in paths:
            with Image.open(path) as picture:  # reads the header alone
                (width, height), channels = picture.size, len(picture.getbands())
            image = Summary.Image(height=height, width=width, colorspace=channels, encoded_image_string=Path(path).read_bytes())
            self.writer._get_file_writer().add_summary(Summary(value=[Summary.Value(tag=f"figures/{Path(path).stem}", image=image)]), 0)

    def add_hparams(self, hparams: dict, metrics: dict) -> None:
        """Write the HParams summary into this run's own directory (not a timestamped subfolder)."""
        from torch.utils.tensorboard.summary import hparams as hparams_summary

        clean = {k: (v if isinstance(v, (int, float, str, bool)) else str(v)) for k, v in hparams.items()}
        numbers = {f"hparam/{k}": float(v) for k, v in metrics.items() if isinstance(v, (int, float)) and v == v}
        exp, ssi, sei = hparams_summary(clean, numbers)
        fw = self.writer._get_file_writer()
        for summary in (exp, ssi, sei):
            fw.add_summary(summary)
        for k, v in numbers.items():
            self.writer.add_scalar(k, v, 0)

    def close(self) -> None:
        """Write the last window, flush and close the writer (a run cut short keeps what it logged)."""
        self._write_window()  # a run cut short still gets its last window
        self.writer.flush()
        self.writer.close()


class ProgressObserver(Observer):
    """A tqdm bar over control steps; silent when disabled (not a TTY, or a --multirun worker)."""

    def __init__(self, total: int, enabled: bool | None = None, description: str = "tracking") -> None:
        if enabled is None:
            enabled = sys.stderr.isatty()
        self.bar = None
        if enabled:
            from tqdm import tqdm

            self.bar = tqdm(total=total, desc=description, unit="step", leave=False)

    def on_step(self, record: StepRecord) -> None:
        """Advance the progress bar one control step (its postfix every 25 steps)."""
        if self.bar is not None:
            self.bar.update(1)
            if record.step % 25 == 0:
                self.bar.set_postfix(
                    track_mm=f"{float(record.tracking_error.mean()) * MM:.3f}", rcm_mm=f"{float(record.d_perp.max()) * MM:.3f}"
                )

    def on_end(self, rollout: Rollout) -> None:
        """Close the bar at the end of the run."""
        self.close()

    def close(self) -> None:
        """Close the bar, once."""
        if self.bar is not None:
            self.bar.close()
            self.bar = None


def to_numpy(rollout: Rollout) -> dict:
    """The arrays of rollout.npz: everything stacked, loadable with numpy alone."""
    arrays = {name: getattr(rollout, name).detach().cpu().numpy() for name in STACKED_FIELDS}
    arrays["theta_settled"] = rollout.theta_settled.detach().cpu().numpy()
    arrays["steps_done"] = torch.tensor(rollout.steps_done).numpy()
    arrays["settled"] = rollout.settle.settled.cpu().numpy()
    arrays["settle_iterations"] = rollout.settle.iterations.cpu().numpy()
    for name, value in (rollout.plant or {}).items():  # a physics plant's commanded, measured, torque, servo_lag
        arrays[name] = value.detach().cpu().numpy()
    return arrays
