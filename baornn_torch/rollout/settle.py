"""The insertion (settling) phase: from a home pose to x_r(0) with the tool through the incision."""

from __future__ import annotations

import hashlib
import math
import os
import warnings
from dataclasses import dataclass, fields
from pathlib import Path

import torch

from .. import fingerprint
from ..controller import Controller
from ..errors import ConfigError, SettleError, require
from ..layers import kappa_admissible
from ..objective import evaluate
from ..state import CellState
from .records import SettleReport, _rows, _trial_list

#: where settled starts are stored when no cache is given (the test suite shares its runs' starts this way)
SETTLE_CACHE_VARIABLE = "BAORNN_SETTLE_CACHE"


@dataclass
class SettleOptions:
    """Tolerances and cap of the insertion phase."""

    tracking_tolerance: float = 5e-5  # m
    rcm_tolerance: float = 5e-5  # m
    max_iterations: int = 30000
    check_every: int = 200  # iterations between (host-syncing) convergence checks
    restart_stalled: bool = True  # restart a trial whose g stopped falling from a perturbed home pose
    stall_ratio: float = 0.99  # stalled: g fell by less than 1 % over one check window
    restart_spread: float = 0.5  # std of the home-pose perturbation of a first restart [rad]; it grows with each
    # further restart of the same trial (× 1, 2, 3, ...), so a trial searches ever wider basins
    seed: int = 0  # seed of the restart perturbations
    # a folder where each settling's outcome is stored, keyed by everything it depends on, and found again by
    # the next settling of the same cell, poses, target and options on this machine (None: $BAORNN_SETTLE_CACHE
    # if set, else always searched)
    cache: str | os.PathLike | None = None

    def __post_init__(self) -> None:
        for name in ("tracking_tolerance", "rcm_tolerance"):
            value = getattr(self, name)
            require(math.isfinite(value) and value > 0, ConfigError, f"settle.{name} must be > 0 m, got {value!r}")
        for name in ("max_iterations", "check_every"):
            value = getattr(self, name)
            require(int(value) == value and value >= 1, ConfigError, f"settle.{name} must be an integer >= 1, got {value!r}")


def settle(
    cell: Controller,
    theta_home: torch.Tensor,
    target: torch.Tensor,
    options: SettleOptions = SettleOptions(),
) -> tuple[CellState, SettleReport]:
    """Run ``cell`` on a fixed target until every trial meets the tolerances, or the cap.

    Args:
        cell: the settling cell (its Λ keeps the tool at the incision; its insertion penalty brings
            the tool in when κ ∉ [0, 1] at home).
        theta_home: (B, m) home poses.
        target: x_r(0), (3,) or (B, 3).
    Raises:
        SettleError: no trial settled within ``options.max_iterations``.
    """
    stored = _stored_path(cell, theta_home, target, options) if _cache_folder(options) is not None else None
    found = _load(stored, cell, theta_home) if stored is not None and stored.exists() else None
    if found is not None:
        state, report = found
    else:
        state, report = _search(cell, theta_home, target, options)
        if stored is not None:
            _store(stored, cell, state, report)
    batch, ok = theta_home.shape[0], report.settled
    if not bool(ok.any()):
        raise SettleError(
            f"settling found no valid start for any of {batch} trial(s) within {options.max_iterations} iterations "
            f"(best tracking error {float(report.tracking_error.min()) * 1e3:.3f} mm, "
            f"best d_perp {float(report.d_perp.min()) * 1e3:.3f} mm; tolerances "
            f"{options.tracking_tolerance * 1e3:g} mm / {options.rcm_tolerance * 1e3:g} mm): "
            "check that x_r(0) is reachable with the tool through the RCM point, or raise settle.max_iterations"
        )
    if not bool(ok.all()):
        warnings.warn(f"{_trial_list(~ok)} did not settle within {options.max_iterations} iterations; they run on unsettled", stacklevel=2)
    return state, report


def _search(cell: Controller, theta_home: torch.Tensor, target: torch.Tensor, options: SettleOptions) -> tuple[CellState, SettleReport]:
    """The insertion itself: the cell's iterations, checked every ``options.check_every``, stalled trials restarted."""
    state = cell.initial_state(theta_home, target)
    batch = theta_home.shape[0]
    iterations = torch.full((batch,), options.max_iterations, dtype=torch.long, device=theta_home.device)
    restarts = torch.zeros(batch, dtype=torch.long, device=theta_home.device)
    generator = torch.Generator(device=theta_home.device).manual_seed(options.seed)
    g_before = torch.full_like(state.g, float("inf"))
    done_at = 0
    while True:
        geom = evaluate(state.flange, state.tip, target, cell.rcm_point, 0.0)
        ok = (
            (geom.tracking_sq.sqrt() <= options.tracking_tolerance)
            & (geom.d_perp_sq.sqrt() <= options.rcm_tolerance)
            & kappa_admissible(geom.kappa)
        )
        iterations = torch.where(ok & (iterations == options.max_iterations), done_at, iterations)
        if bool(ok.all()) or done_at >= options.max_iterations:
            break
        # Stalled far from the target (not a slow final approach, which a restart would throw away).
        near = state.g <= 100 * max(options.tracking_tolerance, options.rcm_tolerance) ** 2
        stalled = ~ok & ~near & (state.g > options.stall_ratio * g_before)
        if options.restart_stalled and bool(stalled.any()):
            # a local minimum of g (joint limits, the κ boundary): start that trial again elsewhere
            noise = torch.randn(theta_home.shape, generator=generator, dtype=theta_home.dtype, device=theta_home.device)
            spread = options.restart_spread * (1 + restarts).to(theta_home.dtype).unsqueeze(-1)
            fresh = cell.initial_state(cell.kinematics.clamp(theta_home + spread * noise), target)
            state = type(state)(*(a if a is None else torch.where(_rows(stalled, a), b, a) for a, b in zip(state, fresh, strict=True)))
            restarts = restarts + stalled.long()
        g_before = state.g
        for _ in range(min(options.check_every, options.max_iterations - done_at)):
            state, _ = cell(state, target)
        done_at = min(done_at + options.check_every, options.max_iterations)
    report = SettleReport(
        settled=ok,
        iterations=iterations,
        restarts=restarts,
        tracking_error=geom.tracking_sq.sqrt(),
        d_perp=geom.d_perp_sq.sqrt(),
        kappa=geom.kappa,
    )
    return state, report


def _cache_folder(options: SettleOptions):
    """The folder of stored settlings: ``options.cache``, else $BAORNN_SETTLE_CACHE, else None (searched)."""
    return options.cache if options.cache is not None else os.environ.get(SETTLE_CACHE_VARIABLE) or None


def _stored_path(cell: Controller, theta_home: torch.Tensor, target: torch.Tensor, options: SettleOptions) -> Path:
    """Where this settling's outcome is stored: a hash of the code, the machine (a float result differs in
    its last bits between CPUs), the cell's whole state (its random streams' too), the poses, the target and
    the options."""
    digest = hashlib.sha256()
    digest.update((fingerprint.code() + fingerprint.machine()).encode())
    settings = {f.name: getattr(options, f.name) for f in fields(options) if f.name != "cache"}  # not where it is stored
    fingerprint.update_with_state(digest, (cell, theta_home, target, settings))
    return Path(_cache_folder(options)).expanduser() / f"settle-{digest.hexdigest()[:24]}.pt"


def _store(path: Path, cell: Controller, state: CellState, report: SettleReport) -> None:
    """Write the outcome and what the cell keeps beyond it (its direction stream's state after the search:
    ``checkpoint_state``) beside its place, then move it there (a reader never
    sees half a file). A folder that cannot be written costs the next run its search, never this run."""
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        partial = path.with_name(f"{path.stem}.{os.getpid()}.partial")
        torch.save({"state": tuple(state), "report": tuple(report), "cell": cell.checkpoint_state()}, partial)
        os.replace(partial, path)
    except OSError as error:
        warnings.warn(f"settle.cache: could not store the settled start at {path} ({error}); the next run searches again", stacklevel=3)


def _load(path: Path, cell: Controller, theta_home: torch.Tensor) -> tuple[CellState, SettleReport] | None:
    """The stored outcome, the cell restored to where the search left it; None (searched again) for a
    file that cannot be read or whose poses are not where the cell's kinematics puts them."""
    try:
        data = torch.load(path, map_location=theta_home.device, weights_only=True)
        state, report = CellState(*data["state"]), SettleReport(*data["report"])
        flange, tip = cell.kinematics.tool_points(state.theta)
        usable = (
            state.theta.shape == theta_home.shape
            and state.theta.dtype == theta_home.dtype
            and set(data["cell"]) == set(cell.checkpoint_state())
            and bool(((tip - state.tip).abs().max() <= 1e-9) & ((flange - state.flange).abs().max() <= 1e-9))
        )
    except Exception as error:  # noqa: BLE001 (any unreadable file is searched again, never a failed run)
        warnings.warn(f"settle.cache: {path} cannot be read ({type(error).__name__}: {error}); settling again", stacklevel=3)
        return None
    if not usable:
        warnings.warn(f"settle.cache: {path} does not match this settling; settling again", stacklevel=3)
        return None
    cell.load_checkpoint_state(data["cell"])
    return state, report
