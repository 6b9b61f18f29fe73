"""Trajectories, settling and the unrolled network, including the paper's qualitative result."""

import importlib
import math
import warnings
from dataclasses import replace

import pytest
import torch

from baornn_torch.errors import ConfigError, SettleError
from baornn_torch.objective import rcm_geometry
from baornn_torch.presets import compose, settling
from baornn_torch.rollout import Observer, SettleOptions, UnrolledNetwork, settle
from baornn_torch.trajectories import Circle, Line

from .conftest import RCM_POINT, READY, f64

RCM = f64(*RCM_POINT)
#: the module (the package exports its function under the same name)
settle_module = importlib.import_module("baornn_torch.rollout.settle")


def test_circle_and_line_geometry():
    circle = Circle()
    ref = circle.reference(RCM, 8)
    assert ref.shape == (8, 3)
    centre = RCM + f64(0, 0, -0.10)
    torch.testing.assert_close((ref - centre).norm(dim=-1), torch.full((8,), 0.03, dtype=torch.float64))
    torch.testing.assert_close(ref[-1], circle.start(RCM))  # closes over the T steps
    torch.testing.assert_close(circle.start(RCM), RCM + f64(0.03, 0, -0.10))
    line = Line()
    torch.testing.assert_close(line.start(RCM), RCM + f64(-0.04, -0.03, -0.10))
    torch.testing.assert_close(line.reference(RCM, 4)[-1], RCM + f64(0.04, 0.03, -0.10))
    batch = Circle().reference(torch.stack([RCM, RCM + 0.1]), 5)
    assert batch.shape == (5, 2, 3)
    torch.testing.assert_close(batch[:, 1] - batch[:, 0], torch.full((5, 3), 0.1, dtype=torch.float64))


def test_bad_trajectories():
    with pytest.raises(ConfigError, match="radius must be finite and > 0"):
        Circle(radius=-1.0)
    with pytest.raises(ConfigError, match="independent directions"):
        Circle(axis_a=(1, 0, 0), axis_b=(2, 0, 0))
    with pytest.raises(ConfigError, match="must differ"):
        Line(start_offset=(0, 0, 0), end_offset=(0, 0, 0))


@pytest.mark.slow
def test_settles_from_home_with_kappa_below_zero(iiwa_fused):
    # all joints at zero: the tool points up from z = 1.306 m, so P_rcm lies behind the flange (κ < 0)
    home = torch.zeros(3, 7, dtype=torch.float64)
    kappa0 = rcm_geometry(iiwa_fused(home).flange, iiwa_fused(home).tip, RCM).kappa
    assert (kappa0 < 0).all()
    cell = settling(iiwa_fused, RCM, seed=0)
    target = Circle().start(RCM)
    state, report = settle(cell, home, target, SettleOptions(max_iterations=20000))
    assert torch.equal(state.theta, iiwa_fused.clamp(state.theta))
    assert report.settled.all()
    assert (report.tracking_error <= 5e-5).all() and (report.d_perp <= 5e-5).all()
    assert ((report.kappa >= 0) & (report.kappa <= 1)).all()


#: a quick insertion for the cache's tests (from READY, a few hundred iterations): what is stored is the point
QUICK = SettleOptions(tracking_tolerance=2e-3, rcm_tolerance=2e-3, check_every=20)


def _settled_twice(kinematics, folder, home, target, options=QUICK):
    """Settle from ``home`` twice on fresh, equal cells with ``folder`` as the cache → both outcomes and the
    streams' state after each."""
    outcomes = []
    for _ in range(2):
        cell = settling(kinematics, RCM, seed=0)
        state, report = settle(cell, home, target, replace(options, cache=folder))
        outcomes.append((state, report, cell.directions.get_state()))
    return outcomes


def _same(a, b) -> bool:
    return all((x is None and y is None) or torch.equal(x, y) for x, y in zip(a, b, strict=True))


def test_a_stored_settling_is_found_again_with_the_same_bits_and_stream(iiwa_fused, tmp_path, monkeypatch):
    home, target = f64(*READY).repeat(1, 1), Circle().start(RCM)
    cell = settling(iiwa_fused, RCM, seed=0)
    monkeypatch.delenv("BAORNN_SETTLE_CACHE", raising=False)
    searched = settle(cell, home, target, QUICK)  # no cache
    assert int(searched[1].iterations.max()) > 0
    stream_after = cell.directions.get_state()
    calls = []
    real_search = settle_module._search
    monkeypatch.setattr(settle_module, "_search", lambda *args: calls.append(1) or real_search(*args))
    first, second = _settled_twice(iiwa_fused, tmp_path, home, target)
    assert len(calls) == 1 and len(list(tmp_path.glob("settle-*.pt"))) == 1  # searched once, then found
    for state, report, stream in (first, second):
        assert _same(state, searched[0]) and _same(report, searched[1]) and torch.equal(stream, stream_after)
    # the next iteration of a cell that found its start draws what it would have drawn after searching
    again = settling(iiwa_fused, RCM, seed=0)
    settle(again, home, target, replace(QUICK, cache=tmp_path))
    assert torch.equal(again.directions(8, 1, torch.float64), cell.directions(8, 1, torch.float64))


@pytest.mark.slow
def test_without_a_cache_given_the_environments_folder_is_used_and_without_either_none(iiwa_fused, tmp_path, monkeypatch):
    home, target = f64(*READY).repeat(1, 1), Circle().start(RCM)
    monkeypatch.setenv("BAORNN_SETTLE_CACHE", str(tmp_path / "from-env"))
    given = settle(settling(iiwa_fused, RCM, seed=0), home, target, replace(QUICK, cache=tmp_path / "given"))
    assert len(list((tmp_path / "given").glob("settle-*.pt"))) == 1 and not (tmp_path / "from-env").exists()
    from_env = settle(settling(iiwa_fused, RCM, seed=0), home, target, QUICK)
    assert len(list((tmp_path / "from-env").glob("settle-*.pt"))) == 1 and _same(from_env[0], given[0])
    monkeypatch.delenv("BAORNN_SETTLE_CACHE")
    calls = []
    real_search = settle_module._search
    monkeypatch.setattr(settle_module, "_search", lambda *args: calls.append(1) or real_search(*args))
    settle(settling(iiwa_fused, RCM, seed=0), home, target, QUICK)
    assert calls == [1] and len(list(tmp_path.rglob("settle-*.pt"))) == 2  # searched, stored nowhere


@pytest.mark.parametrize(
    "change",
    ["target", "home", "tolerance", "seed", "stream", "port"],
)
def test_anything_a_settling_depends_on_changes_its_key(iiwa_fused, tmp_path, change):
    home, target, options = f64(*READY).repeat(1, 1), Circle().start(RCM), replace(QUICK, cache=tmp_path)
    cell = settling(iiwa_fused, RCM, seed=0)
    base = settle_module._stored_path(cell, home, target, options)
    other = settling(iiwa_fused, RCM, seed=1 if change == "seed" else 0)
    if change == "stream":
        other.directions(8, 1, torch.float64)  # one draw further along
    if change == "port":
        other.set_rcm_point(RCM + f64(0.0, 0.0, 1e-12))
    changed = {
        "target": (other, home, target + 1e-12, options),
        "home": (other, home + 1e-12, target, options),
        "tolerance": (other, home, target, replace(options, rcm_tolerance=4e-5)),
    }.get(change, (other, home, target, options))
    assert settle_module._stored_path(*changed) != base
    assert (
        settle_module._stored_path(settling(iiwa_fused, RCM, seed=0), home, target, replace(options, cache=tmp_path / "x")).name
        == base.name
    )


@pytest.mark.slow
def test_a_stored_settling_that_cannot_be_read_or_does_not_fit_is_searched_again(iiwa_fused, tmp_path):
    home, target, options = f64(*READY).repeat(1, 1), Circle().start(RCM), replace(QUICK, cache=tmp_path)
    expected = settle(settling(iiwa_fused, RCM, seed=0), home, target, options)
    (path,) = tmp_path.glob("settle-*.pt")
    stored = torch.load(path, weights_only=True)
    stored["state"] = (stored["state"][0] + 0.01, *stored["state"][1:])  # poses the kinematics does not put there
    torch.save(stored, path)
    with pytest.warns(UserWarning, match="does not match this settling; settling again"):
        again = settle(settling(iiwa_fused, RCM, seed=0), home, target, options)
    assert _same(again[0], expected[0]) and _same(again[1], expected[1])
    path.write_bytes(b"not a file torch wrote")
    with pytest.warns(UserWarning, match="cannot be read"):
        again = settle(settling(iiwa_fused, RCM, seed=0), home, target, options)
    assert _same(again[0], expected[0])
    unwritable = tmp_path / "a-file"
    unwritable.write_text("")
    with pytest.warns(UserWarning, match="could not store the settled start"):
        again = settle(settling(iiwa_fused, RCM, seed=0), home, target, replace(options, cache=unwritable))
    assert _same(again[0], expected[0])


def test_unreachable_scene_fails_with_clear_error(iiwa_fused):
    far = f64(3.0, 0.0, 0.35)  # 3 m away: beyond the arm's reach
    cell = settling(iiwa_fused, far)
    with pytest.raises(SettleError, match="no valid start for any of 2 trial"):
        settle(cell, f64(*READY).repeat(2, 1), Circle().start(far), SettleOptions(max_iterations=400))


@pytest.mark.slow
def test_rollout_shapes_and_records(iiwa_fused):
    cell = compose(iiwa_fused, RCM, rcm_weight=2.5, seed=1)
    net = UnrolledNetwork(cell, iterations_per_step=3)
    ref = Circle().reference(RCM, 20)
    out = net(f64(*READY).repeat(2, 1), ref, start_reference=Circle().start(RCM))
    assert out.theta.shape == (20, 2, 7) and out.tip.shape == (20, 2, 3) and out.d_perp.shape == (20, 2)
    assert out.steps_done == 20 and out.settle.settled.all()
    recomputed = (out.tip - out.reference).norm(dim=-1)
    torch.testing.assert_close(out.tracking_error, recomputed)
    assert ((out.acceptance >= 0) & (out.acceptance <= 1)).all()
    assert iiwa_fused.within_limits(out.theta.reshape(-1, 7)).all()


class _GradModes(Observer):
    """Which of autograd's modes each recorded step ran in."""

    def __init__(self):
        self.modes = []

    def on_step(self, record):
        self.modes.append("inference" if torch.is_inference_mode_enabled() else "grad" if torch.is_grad_enabled() else "no_grad")


def test_a_run_that_asks_no_gradient_runs_in_inference_mode_to_the_bits_of_one_that_keeps_its_graph(iiwa_fused):
    """No input requires grad: the steps run in inference mode (no autograd bookkeeping), and the run hands
    back ordinary tensors with the bits of the same run recorded with its graph (``backward="unrolled"``)."""
    ref = Circle().reference(RCM, 6)
    runs = {}
    for backward in ("implicit", "unrolled"):
        watch = _GradModes()
        net = UnrolledNetwork(compose(iiwa_fused, RCM, rcm_weight=2.5, seed=3), iterations_per_step=2, backward=backward)
        runs[backward] = (net(f64(*READY).repeat(2, 1), ref, Circle().start(RCM), observers=[watch]), watch.modes)
    (quiet, quiet_modes), (kept, kept_modes) = runs["implicit"], runs["unrolled"]
    assert quiet_modes == ["inference"] * 6 and kept_modes == ["grad"] * 6
    for name in ("theta", "tip", "d_perp", "g", "acceptance", "rcm_point"):
        assert torch.equal(getattr(quiet, name), getattr(kept, name)), name
    assert not any(t.is_inference() for t in (quiet.theta, quiet.tip, quiet.theta_settled, quiet.settle.d_perp))
    theta = quiet.theta[-1].requires_grad_()  # a caller may differentiate at the joints a run gave back
    iiwa_fused.tool_points(theta)[1].sum().backward()
    assert theta.grad is not None and bool(theta.grad.abs().sum() > 0)


def test_after_a_run_in_inference_mode_the_same_network_gives_gradients_with_its_port_moving(iiwa_fused):
    """A moving port is stored by the first run (in inference mode) and written in place by the next: a run
    that asks gradients then stores it anew rather than failing on an inference tensor."""
    ref = Circle().reference(RCM, 4)
    port = torch.as_tensor(RCM, dtype=torch.float64) + torch.linspace(0.0, 0.002, 4, dtype=torch.float64)[:, None] * f64(1.0, 0.0, 0.0)
    net = UnrolledNetwork(compose(iiwa_fused, RCM, rcm_weight=2.5, seed=3), iterations_per_step=2)
    home = f64(*READY).repeat(2, 1)
    net(home, ref, Circle().start(RCM), port=port)
    asked = ref.clone().requires_grad_()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # steps left unsolved at K = 2 are warned of; their gradient is what it is
        net(home, asked, Circle().start(RCM), port=port).theta.sum().backward()
    assert asked.grad is not None and bool(torch.isfinite(asked.grad).all()) and bool(asked.grad.abs().sum() > 0)


@pytest.mark.slow
def test_paper_figure_6_without_the_rcm_term_the_tool_leaves_the_incision(iiwa_fused):
    """Figure 6: Λ = 0 leaves the 5 mm incision region. The first 100 steps of the 1000-step circle at K = 30
    (d⊥ passes 5 mm at step 29 for seeds 0-2, and reaches 40 mm by step 300)."""
    circle = Circle()
    cell = compose(iiwa_fused, RCM, rcm_weight=0.0, seed=0)
    out = UnrolledNetwork(cell, iterations_per_step=30)(f64(*READY)[None], circle.reference(RCM, 1000)[:100], circle.start(RCM))
    assert out.settle.settled.all() and out.settle.d_perp.max() < 5e-5  # it starts through the incision
    assert out.d_perp.max() > 0.005  # Figure 6(e): red region


@pytest.mark.slow
def test_paper_figure_8_the_default_run_keeps_the_tool_in_the_incision(default_run):
    """Figure 8: Λ = 2.5 stays inside after settling: the default run (the paper's cell at K = 30 over the
    1000-step circle; at K = 20 it lags to 4-5 mm of d⊥ on some seeds, too close to the 5 mm radius to be a
    robust check; at K = 30 the pages quote 3.51 mm). The run the pages quote, run once for both."""
    import json

    returncode, printed, folder = default_run
    assert returncode == 0, printed[-2000:]
    metrics = json.loads((folder / "metrics.json").read_text())
    assert metrics["rcm_weight"] == 2.5 and metrics["iterations_per_step"] == 30 and metrics["steps"] == 1000
    assert metrics["settle"]["rcm_mm"] < 0.05 and metrics["partial"] is False
    assert math.isfinite(metrics["rcm_max_mm"]) and metrics["rcm_max_mm"] < 5.0  # Figure 8(e): all green
    assert metrics["incision_violation_steps"] == 0


def test_trial_lists_in_warnings_stay_short():
    from baornn_torch.rollout import _trial_list

    assert _trial_list(torch.tensor([False, True, False, True])) == "trials [1, 3]"
    many = torch.ones(10000, dtype=torch.bool)
    assert _trial_list(many) == "trials [0, 1, 2, 3, 4, 5, 6, 7, 8, 9, ...] (10000 of 10000)"
