"""``baornn-plan``: reachability through a port (``plan=reach``) and port placement (``plan=port``).

``plan(cfg)`` is a plain function of an OmegaConf config (tests call it directly); ``main`` is the thin
Hydra entry point over ``conf/plan.yaml``, which shares the ``robot`` and ``scene`` groups with the
experiment app. One batch holds ports × targets × starts; it runs on ``device``. For searches larger
than one machine, a Hydra multirun over port sets runs on the configured launcher (joblib here,
submitit for a SLURM cluster): ``baornn-plan -m plan=port plan.surface.center=[...],[...]``.
"""

from __future__ import annotations

import math
import time
from pathlib import Path

import torch
from omegaconf import DictConfig

from ..cli import hydra_entry
from ..errors import ConfigError, finite_vector, require
from ..experiment import check_numerics, experiment_kinematics
from ..io import hydra_output_dir, write_json
from .search import ReachOptions, ReachResult, search_reach
from .sets import point_list, port_disc, target_grid

MODES = ("reach", "port", "port_gradient")
#: the default grid's centre, relative to the port: 10 cm inside the body, where the paper's paths lie
GRID_DEPTH = (0.0, 0.0, -0.10)


def _finite_or_none(values) -> list:
    return [None if not math.isfinite(v) else v for v in values]


def _targets(cfg: DictConfig, port: list[float]):
    """(targets (N, 3) as lists, the grid's shape or None)."""
    task = cfg.plan
    if task.targets is not None:
        return point_list("plan.targets", task.targets), None
    center = task.grid.center if task.grid.center is not None else [p + d for p, d in zip(port, GRID_DEPTH, strict=True)]
    grid = target_grid(center, task.grid.size, task.grid.n)
    return grid.tolist(), [int(k) for k in task.grid.n]


def _ports(cfg: DictConfig, port: list[float]):
    """(ports (N, 3) as lists, their disc coordinates (N, 2) or None)."""
    task = cfg.plan
    if task.ports is not None:
        return point_list("plan.ports", task.ports), None
    surface = task.surface
    ports, coords = port_disc(surface.center if surface.center is not None else port, surface.normal, surface.radius, surface.n)
    return ports.tolist(), coords.numpy()


def plan(cfg: DictConfig, output_dir: str | Path | None = None) -> dict:
    """Run ``cfg.plan.mode`` and write reach.json or ports.json (and figures/) into ``output_dir``."""
    require(cfg.plan.mode in MODES, ConfigError, f"plan.mode must be one of {list(MODES)}, got {cfg.plan.mode!r}")
    check_numerics(cfg)
    require(
        math.isfinite(cfg.scene.tip_length) and cfg.scene.tip_length > 0,
        ConfigError,
        f"scene.tip_length must be a finite length > 0 m, got {cfg.scene.tip_length}",
    )
    output_dir = Path(output_dir) if output_dir is not None else hydra_output_dir()
    if cfg.plan.mode == "port_gradient":
        return _port_gradient(cfg, output_dir)
    port = finite_vector("scene.rcm_point", cfg.scene.rcm_point)
    targets, grid_n = _targets(cfg, port)
    ports, coords = _ports(cfg, port) if cfg.plan.mode == "port" else ([port], None)
    kinematics = experiment_kinematics(cfg)
    home = cfg.scene.home if cfg.scene.home is not None else cfg.robot.home
    home = torch.tensor(
        finite_vector("home pose", home, size=kinematics.n_joints), dtype=kinematics.lower.dtype, device=kinematics.lower.device
    )
    options = ReachOptions.from_config(cfg.plan.search)
    started = time.perf_counter()
    result = search_reach(kinematics, ports, targets, home, options)
    wall_s = time.perf_counter() - started
    output_dir.mkdir(parents=True, exist_ok=True)
    if cfg.plan.mode == "reach":
        record = _reach_record(result, kinematics, port, targets, wall_s)
        write_json(output_dir / "reach.json", record)
        if cfg.figures:
            from .figures import reach_slices

            _save({"reach_map": reach_slices(*_arrays(targets, result), grid_n=grid_n, port=port)}, output_dir)
    else:
        record = _port_record(result, ports, targets, wall_s)
        write_json(output_dir / "ports.json", record)
        if cfg.figures:
            import numpy as np

            from .figures import port_map

            _save(
                {"port_map": port_map(coords, np.asarray(ports), np.asarray(record["reachable_fraction"]), record["best"]["index"])},
                output_dir,
            )
    return record


def _port_gradient(cfg: DictConfig, output_dir: Path) -> dict:
    from .port_gradient import port_gradient_record

    record = port_gradient_record(cfg)
    output_dir.mkdir(parents=True, exist_ok=True)
    write_json(output_dir / "ports_gradient.json", record)
    if cfg.figures and "grid" in record:
        from .figures import gradient_port_map

        _save({"port_gradient": gradient_port_map(record)}, output_dir)
    return record


def _arrays(targets, result: ReachResult):
    import numpy as np

    return np.asarray(targets), result.reachable[0].cpu().numpy(), result.joint_margin[0].cpu().nan_to_num(0.0).numpy()


def _reach_record(result: ReachResult, kinematics, port, targets, wall_s: float) -> dict:
    n = len(targets)
    return {
        "port": port,
        "tip_length": kinematics.tool_length,
        "targets": targets,
        "reachable": result.reachable[0].tolist(),
        "reachable_count": int(result.reachable[0].sum()),
        "proven": result.proven[0].tolist(),
        "proven_count": int(result.proven[0].sum()),
        "joint_margin_rad": _finite_or_none(result.joint_margin[0].tolist()),
        "tip_error_mm": _finite_or_none([e * 1e3 for e in result.tip_error[0].tolist()]),
        "d_perp_mm": _finite_or_none([e * 1e3 for e in result.d_perp[0].tolist()]),
        "binding": [result.binding(0, j, kinematics) for j in range(n)],
        "starts": result.starts,
        "iterations": result.iterations,
        "wall_s": wall_s,
    }


def _port_record(result: ReachResult, ports, targets, wall_s: float) -> dict:
    reachable = result.reachable.to(torch.float64)
    fraction = reachable.mean(dim=1)
    margin = torch.where(result.reachable, result.joint_margin, 0.0).sum(dim=1) / reachable.sum(dim=1)  # NaN where none reachable
    # the highest fraction, the larger mean margin breaking ties (a port reaching nothing scores margin −1)
    score = fraction * 1e3 + margin.nan_to_num(-1.0)
    best = int(score.argmax())
    return {
        "ports": ports,
        "targets": targets,
        "reachable_fraction": fraction.tolist(),
        "mean_margin_rad": _finite_or_none(margin.tolist()),
        "proven_pairs": int(result.proven.sum()),
        "best": {
            "index": best,
            "port": ports[best],
            "reachable_fraction": float(fraction[best]),
            "mean_margin_rad": _finite_or_none([float(margin[best])])[0],
        },
        "starts": result.starts,
        "iterations": result.iterations,
        "wall_s": wall_s,
    }


def _save(figures: dict, output_dir: Path) -> None:
    import matplotlib.pyplot as plt

    folder = output_dir / "figures"
    folder.mkdir(parents=True, exist_ok=True)
    for name, figure in figures.items():
        figure.savefig(folder / f"{name}.png", dpi=110)
        plt.close(figure)


def main() -> None:
    """The ``baornn-plan`` console script: a Hydra app over conf/plan.yaml."""
    hydra_entry("baornn-plan", "plan", _plan_and_report)


def _plan_and_report(cfg: DictConfig) -> float:
    record = plan(cfg)
    if cfg.plan.mode == "reach":
        print(
            f"reach: {record['reachable_count']} of {len(record['targets'])} targets reachable through "
            f"({', '.join(f'{v:.3f}' for v in record['port'])}) m ({record['proven_count']} proven out), {record['starts']} starts | "
            f"{record['wall_s']:.2f} s"
        )
        return record["reachable_count"] / len(record["targets"])
    if cfg.plan.mode == "port_gradient":
        found, grid = record["gradient"], record.get("grid")
        line = (
            f"port by gradient: cost {found['cost']:.6g} at ({', '.join(f'{v:.4f}' for v in found['port'])}) m, "
            f"{found['rollouts']} rollouts, {found['wall_s']:.1f} s"
        )
        if grid is not None:
            line += f" | grid of {grid['n']}: best {grid['best']['cost']:.6g}, {grid['rollouts']} rollouts, {grid['wall_s']:.1f} s"
        print(line)
        return found["cost"]
    best = record["best"]
    print(
        f"ports: best {best['index']} at ({', '.join(f'{v:.3f}' for v in best['port'])}) m reaches "
        f"{best['reachable_fraction'] * 100:.1f}% of {len(record['targets'])} targets "
        f"(of {len(record['ports'])} ports) | {record['wall_s']:.2f} s"
    )
    return best["reachable_fraction"]
