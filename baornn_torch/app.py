"""The experiment app: ``run(cfg)`` builds the experiment (:mod:`.experiment`), runs it, and writes the results.

``run`` is a plain function of an OmegaConf config (tests and scripts call it directly); ``main`` is
the thin Hydra entry point behind ``scripts/run.py`` and the ``baornn`` console script.
"""

from __future__ import annotations

import resource
import sys
import time
from pathlib import Path

import torch
from omegaconf import DictConfig, OmegaConf

from .checkpoint import CHECKPOINT, CheckpointObserver, load_checkpoint
from .cli import StopOnSignal, hydra_entry
from .errors import ConfigError, InfeasiblePath, require
from .experiment import Experiment, build_experiment, experiment_kinematics, preflight
from .io import hydra_output_dir, write_json, write_npz
from .logging import ProgressObserver, TensorBoardObserver, to_numpy
from .metrics import compute_metrics, fault_metrics, plant_metrics, zone_metrics
from .planning import ReachOptions
from .planning.feasibility import check_path
from .rollout import Observer, Recorder


class LockFeasibility(Observer):
    """When the fault monitor finds a joint locked, the feasibility check of the rest of the path on the
    joints left (the locked one's limits closed at its angle): whether the remaining redundancy can carry
    the task. Its verdicts go to metrics.json's ``joints_locked``; an infeasible rest is reported on stderr."""

    def __init__(self, cfg: DictConfig, experiment: Experiment) -> None:
        self.cfg, self.experiment, self.records = cfg, experiment, []

    def on_fault(self, event: dict) -> None:
        """On a joint lock, check the rest of the path with the joints left and record whether it is still feasible."""
        if event["event"] != "joint_locked":
            return
        started = time.perf_counter()
        cfg, experiment = self.cfg, self.experiment
        step, trial, joint, angle = event["step"], event["trial"], event["joint"] - 1, event["angle_rad"]
        kinematics = experiment_kinematics(cfg, backend="fused")
        kinematics.lower[joint] = kinematics.upper[joint] = angle
        path = experiment.reference[step:, trial]
        ports = experiment.rcm_point if experiment.port is None else experiment.port.steps[step:, trial]
        home = experiment.home[0].clone()
        home[joint] = angle
        verdict = check_path(
            kinematics,
            ports,
            path,
            home,
            keep_out=experiment.network.keep_out,
            spacing=cfg.feasibility.spacing,
            refine_margin=cfg.feasibility.refine_margin,
            options=ReachOptions.from_config(cfg.feasibility.search),
        )
        record = {**event, "rest_feasible": verdict.feasible, "check_s": time.perf_counter() - started}
        if not verdict.feasible:
            record["reason"] = verdict.reason()
            print(
                f"baornn: warning: joint {joint + 1} locked at step {step}: the rest of the path on the joints left is not "
                f"feasible: {record['reason']}",
                file=sys.stderr,
            )
        self.records.append(record)


def _in_multirun() -> bool:
    try:
        from hydra.core.hydra_config import HydraConfig
        from hydra.types import RunMode

        return HydraConfig.initialized() and HydraConfig.get().mode == RunMode.MULTIRUN
    except Exception:
        return False


def _hparams(cfg: DictConfig) -> dict:
    return {
        "controller": cfg.controller.name,
        "trajectory": cfg.trajectory.kind,
        "rcm_weight": float(cfg.controller.rcm_weight),
        "iterations_per_step": int(cfg.controller.iterations_per_step),
        "pairs": int(cfg.controller.pairs),
        "steps": int(cfg.steps),
        "trials": int(cfg.trials),
        "seed": int(cfg.seed),
        "dtype": cfg.dtype,
        "backend": cfg.kinematics.backend,
        "robot": cfg.robot.name,
    }


def build_observers(cfg: DictConfig, experiment: Experiment, recorder: Recorder, output_dir: Path):
    """The last step of what a run builds, the observers of its steps: TensorBoard (``logging.tensorboard``),
    the progress bar, the feasibility check of a locked joint's rest (a fault monitor in the loop), the
    checkpoints (``checkpoint_every``) → (the observers, the TensorBoard one or None, the progress bar,
    the lock check or None)."""
    network = experiment.network
    observers = []
    tensorboard = (
        TensorBoardObserver(output_dir / "tb", cfg.logging.histogram_every, cfg.logging.scalar_every) if cfg.logging.tensorboard else None
    )
    if tensorboard is not None:
        observers.append(tensorboard)
    progress_enabled = cfg.logging.progress if cfg.logging.progress is not None else (sys.stderr.isatty() and not _in_multirun())
    progress = ProgressObserver(int(cfg.steps), enabled=progress_enabled)
    observers.append(progress)
    lock_check = LockFeasibility(cfg, experiment) if network.closed_loop is not None and network.closed_loop.faults is not None else None
    if lock_check is not None:
        observers.append(lock_check)
    if cfg.checkpoint_every:
        observers.append(CheckpointObserver(output_dir / CHECKPOINT, recorder, network.cell, cfg.checkpoint_every, network.closed_loop))
    return observers, tensorboard, progress, lock_check


def run(cfg: DictConfig, output_dir: str | Path | None = None) -> dict:
    """Run one experiment and write metrics.json, rollout.npz, figures/ and tb/ into ``output_dir``.

    ``output_dir`` defaults to Hydra's run directory (or the current directory outside Hydra). A run
    stopped by Ctrl-C, SIGTERM or an error after settling still writes its results so far, marked
    ``"partial": true``, and then re-raises.
    """
    resume_dir = cfg.get("resume")
    if resume_dir:
        # the run's own config, as saved at its start: resuming must not change the experiment
        saved = Path(resume_dir) / "config.yaml"
        require(saved.is_file(), ConfigError, f"resume={resume_dir}: no config.yaml there (not a baornn run directory)")
        cfg = OmegaConf.load(saved)
        output_dir = Path(resume_dir)
    output_dir = Path(output_dir) if output_dir is not None else hydra_output_dir()
    output_dir.mkdir(parents=True, exist_ok=True)
    started = time.perf_counter()
    experiment = build_experiment(cfg)
    kinematics, network, home, reference, start, rcm_point, lead_in, port = experiment
    feasibility = None
    if not resume_dir:  # a resumed run was checked when it first started
        feasibility = preflight(cfg, experiment)
        if feasibility is not None and not feasibility["feasible"] and cfg.feasibility.check == "refuse":
            # the refusal record is all a refused run writes
            write_json(output_dir / "metrics.json", {"refused": True, "feasibility": feasibility, "wall_s": time.perf_counter() - started})
            raise InfeasiblePath(f"{feasibility['reason']} (feasibility.check=warn runs it anyway)")
        OmegaConf.save(cfg, output_dir / "config.yaml", resolve=True)
    recorder = Recorder()
    observers, tensorboard, progress, lock_check = build_observers(cfg, experiment, recorder, output_dir)
    error: BaseException | None = None
    try:
        with StopOnSignal() as signals, torch.inference_mode():
            if resume_dir:
                load_checkpoint(output_dir / CHECKPOINT, recorder, network.cell, network)
                network.run_steps(recorder.state, recorder, recorder.steps_done, reference.shape[0], observers)
            else:
                network(
                    home,
                    reference,
                    start_reference=start,
                    observers=observers,
                    recorder=recorder,
                    lead_in=lead_in,
                    port=None if port is None else port.steps,
                    lead_in_port=None if port is None else port.lead_in,
                )
    except (KeyboardInterrupt, Exception) as exc:  # any failure mid-run: keep what was done, then re-raise
        error = signals.stop_in(exc)
    finally:
        progress.close()
    rollout = recorder.rollout()
    if rollout is None:  # failed before the trajectory started: nothing to save but the reason
        if tensorboard is not None:
            tensorboard.close()
        write_json(
            output_dir / "metrics.json", {"partial": True, "steps_done": 0, "error": str(error), "wall_s": time.perf_counter() - started}
        )
        raise error
    metrics = compute_metrics(rollout, cfg.scene.incision_radius, kinematics.lower, kinematics.upper, kinematics.velocity_limit, cfg.dt)
    metrics.update(plant_metrics(rollout, network.plant, kinematics, cfg.dt, cfg.plant.feedback, network.loop_wall_s, network.closed_loop))
    metrics.update(zone_metrics(rollout, network.keep_out, kinematics))
    metrics.update(fault_metrics(rollout, network.closed_loop, cfg.dt))
    if lock_check is not None and lock_check.records:  # the locks found in this sitting, with their feasibility verdicts
        verdicts = {(r["step"], r["trial"], r["joint"]): r for r in lock_check.records}
        metrics["joints_locked"] = [verdicts.get((e["step"], e["trial"], e["joint"]), e) for e in metrics["joints_locked"]]
    metrics.update(network.cell.summary(rollout))
    metrics.update(
        iterations_per_step=int(cfg.controller.iterations_per_step),
        controller=cfg.controller.name,
        trajectory=cfg.trajectory.kind,
        rcm_weight=float(cfg.controller.rcm_weight),
        seed=int(cfg.seed),
        experiment=cfg.experiment_name,
        resumed=bool(resume_dir),
        partial=rollout.steps_done < rollout.theta.shape[0],
        wall_s=time.perf_counter() - started,
        peak_rss_mb=resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
    )
    if feasibility is not None:
        metrics["feasibility"] = feasibility
    if error is not None:
        metrics["error"] = f"{type(error).__name__}: {error}"
    write_npz(output_dir / "rollout.npz", to_numpy(rollout))
    write_json(output_dir / "metrics.json", metrics)
    if cfg.logging.figures and rollout.steps_done > 0:
        _write_figures(rollout, kinematics, rcm_point, cfg, output_dir, tensorboard, metrics)
    if network.plant is not None and rollout.steps_done > 0 and (cfg.logging.figures or cfg.logging.video):
        _write_renders(rollout, network.plant, rcm_point, cfg, output_dir, tensorboard)
    if cfg.logging.viewer and rollout.steps_done > 0:
        from .viewer.app import select_arms
        from .viewer.scene import write_html

        write_html(select_arms(output_dir, int(cfg.logging.viewer_frames)), output_dir / "replay.html")
    if tensorboard is not None:
        tensorboard.add_hparams(
            _hparams(cfg),
            {k: metrics[k] for k in ("tracking_rms_mm", "tracking_max_mm", "rcm_rms_mm", "rcm_max_mm", "incision_violation_steps")},
        )
        tensorboard.close()
    if error is not None:
        raise error
    return metrics


def _write_figures(rollout, kinematics, rcm_point, cfg, output_dir: Path, tensorboard, metrics: dict | None = None) -> None:
    from .figures import arm_snapshots, close_all, fault_timeline, paper_panels, save_figures

    figures = paper_panels(rollout, rcm_point, cfg.scene.incision_radius, kinematics.lower, kinematics.upper)
    figures["f_arm_snapshots"] = arm_snapshots(rollout, kinematics, rcm_point, cfg.scene.incision_radius)
    if metrics and (metrics.get("faults") or metrics.get("fault_detections")) and "fault_threshold_rad" in metrics:
        figures["h_faults"] = fault_timeline(rollout, metrics["faults"], metrics["fault_threshold_rad"], cfg.scene.incision_radius, cfg.dt)
    saved = save_figures(figures, output_dir / "figures")
    if tensorboard is not None:
        tensorboard.add_pictures(saved)
    close_all(figures)


def _write_renders(rollout, plant, rcm_point, cfg, output_dir: Path, tensorboard) -> None:
    """MuJoCo pictures of the simulated arm at four instants (and a GIF with ``logging.video``)."""
    from .plant.render import render_instants, write_gif

    r = rollout.valid()
    theta, reference, tip, port = (t[:, 0].detach().cpu().numpy() for t in (r.theta, r.reference, r.tip, r.rcm_point))
    rcm = rcm_point.detach().cpu().numpy()
    figures = output_dir / "figures"
    figures.mkdir(parents=True, exist_ok=True)
    if cfg.logging.figures:
        steps = [round(i * (r.steps_done - 1) / 3) for i in range(4)]
        images = render_instants(plant.arm, theta, reference, tip, rcm, steps, port=port)
        if images is None:
            return
        from PIL import Image

        for k, image in zip(steps, images, strict=True):
            Image.fromarray(image).save(figures / f"g_mujoco_step{k:05d}.png")
            if tensorboard is not None:
                tensorboard.writer.add_image(f"mujoco/step_{k:05d}", image, 0, dataformats="HWC")
    if cfg.logging.video:
        steps = list(range(0, r.steps_done, max(1, r.steps_done // 60)))
        images = render_instants(plant.arm, theta, reference, tip, rcm, steps, height=300, width=400, port=port)
        if images is not None:
            write_gif(images, figures / "run.gif")


def main() -> None:
    """The ``baornn`` console script: a Hydra app over conf/ (every override: docs/cli.md)."""
    hydra_entry("baornn", "config", _run_and_report)


def _run_and_report(cfg: DictConfig) -> float:
    metrics = run(cfg)
    print(
        f"tracking rms {metrics['tracking_rms_mm']:.4f} mm, max {metrics['tracking_max_mm']:.4f} mm | "
        f"rcm rms {metrics['rcm_rms_mm']:.4f} mm, max {metrics['rcm_max_mm']:.4f} mm "
        f"(incision radius {cfg.scene.incision_radius * 1e3:g} mm) | "
        f"incision violations {metrics['incision_violation_steps']} | {metrics['wall_s']:.1f} s"
    )
    return metrics["tracking_rms_mm"]
