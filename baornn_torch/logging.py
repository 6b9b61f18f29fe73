"""Observers that consume a rollout as it runs: TensorBoard and a console progress bar.

They attach to :class:`~baornn_torch.rollout.UnrolledNetwork` through its observer hooks; the cell and
the rollout never import them.
"""

from __future__ import annotations

import sys
from pathlib import Path

import torch

from .rollout import STACKED_FIELDS, Observer, Rollout, SettleReport, StepRecord

MM = 1e3


class TensorBoardObserver(Observer):
    """Per-step scalars (mean and max over trials), histograms over trials, figures and HParams.

    Everything goes into ``log_dir`` itself (HParams included), so ``tensorboard --logdir`` over a
    sweep directory shows every job in one HParams table.
    """

    def __init__(self, log_dir: str | Path, histogram_every: int = 50) -> None:
        from torch.utils.tensorboard import SummaryWriter

        self.log_dir = Path(log_dir)
        self.writer = SummaryWriter(log_dir=str(self.log_dir))
        self.histogram_every = max(1, int(histogram_every))

    def on_settled(self, report: SettleReport) -> None:
        self.writer.add_scalar("settle/iterations_max", float(report.iterations.max()), 0)
        self.writer.add_scalar("settle/tracking_mm_max", float(report.tracking_error.max()) * MM, 0)
        self.writer.add_scalar("settle/rcm_mm_max", float(report.d_perp.max()) * MM, 0)

    def on_step(self, record: StepRecord) -> None:
        step, w = record.step, self.writer
        series = {
            "tracking_error_mm": record.tracking_error * MM,
            "d_perp_mm": record.d_perp * MM,
            "kappa": record.kappa,
            "g": record.g,
            "acceptance_rate": record.acceptance,
        }
        for name, values in series.items():
            w.add_scalar(f"{name}/mean", float(values.mean()), step)
            w.add_scalar(f"{name}/max", float(values.max()), step)
        if record.flags is not None:
            w.add_scalar("safety/incision_violations", float((record.flags & 1 > 0).sum()), step)
            w.add_scalar("safety/held", float((record.flags & 8 > 0).sum()), step)
        if step % self.histogram_every == 0 and record.tracking_error.numel() > 1:
            w.add_histogram("hist/tracking_error_mm", series["tracking_error_mm"].detach().cpu(), step)
            w.add_histogram("hist/d_perp_mm", series["d_perp_mm"].detach().cpu(), step)

    def add_figures(self, figures: dict) -> None:
        for name, fig in figures.items():
            self.writer.add_figure(f"figures/{name}", fig, 0, close=False)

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
        if self.bar is not None:
            self.bar.update(1)
            if record.step % 25 == 0:
                self.bar.set_postfix(track_mm=f"{float(record.tracking_error.mean()) * MM:.3f}", rcm_mm=f"{float(record.d_perp.max()) * MM:.3f}")

    def on_end(self, rollout: Rollout) -> None:
        self.close()

    def close(self) -> None:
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
    return arrays
