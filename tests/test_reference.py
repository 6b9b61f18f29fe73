"""The outputs recorded before issue 12's move (tests/data/record_reference.py), judged as each kind allows.

Float results differ in the last bits between machines (vectorised sin, cos and sqrt kernels, BLAS
dispatch), so nothing here compares bits recorded on another CPU:

* the smooth cases (the paper's cell with its sign step, the Jacobian baselines) differ only by rounding,
  which stays at rounding: they are compared with a tolerance (1e-12 relative, float64) that covers it;
* BAORNN+'s rollouts are chaotic (its if-gate choosing among near-equal candidates turns a rounding
  difference into another path), so they are judged by what they must do: the same bits when run twice
  here, the accuracy of the recorded run, the velocity box, Theorem 1 within each tick, and a checkpoint
  written by the old code resuming as one written now.
"""

import importlib.util
from pathlib import Path

import pytest
import torch

from baornn_torch.compiled import TICK_INDUCTOR_OPTIONS

DATA = Path(__file__).resolve().parent / "data"
REFERENCE = torch.load(DATA / "reference.pt", weights_only=False)
_spec = importlib.util.spec_from_file_location("record_reference", DATA / "record_reference.py")
record = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(record)

#: cases that differ between machines by rounding alone: no accept/reject sits within rounding of its threshold
SMOOTH = ("paper", "paper_general_step", "adaptive_pairs", "paper_unrolled", "rcm_jacobian_box", "jmpi")
#: cases whose if-gate amplifies rounding: judged by what they must do
CHAOTIC = ("plus_unrolled", "plus_velocity_box")
#: relative tolerance for rounding across CPUs (float64); the absolute floors are rounding at each field's scale
RTOL = 1e-12
ATOL = {"theta": 1e-12, "theta_settled": 1e-12, "g": 1e-18}


def test_every_recorded_case_is_judged():
    assert set(SMOOTH) | set(CHAOTIC) == set(record.CASES) and not set(SMOOTH) & set(CHAOTIC)


@pytest.fixture(scope="module")
def kinematics():
    return record.build_kinematics("urdf/iiwa14.urdf", tool_length=0.30), record.build_kinematics(
        "urdf/iiwa14.urdf", tool_length=0.30, backend="fused"
    )


@pytest.mark.parametrize("case", SMOOTH)
@pytest.mark.slow
def test_smooth_case_equals_the_recorded_reference_to_rounding(kinematics, case):
    fresh, recorded = record.CASES[case](*kinematics), REFERENCE[case]
    assert fresh.keys() == recorded.keys()
    for key, value in recorded.items():
        if value.dtype == torch.bool or key == "acceptance":  # decisions: the same, or the case is not smooth
            assert torch.equal(fresh[key], value), f"{case}: {key} differs from the recorded reference"
        else:
            torch.testing.assert_close(fresh[key], value, rtol=RTOL, atol=ATOL[key], msg=lambda m, key=key: f"{case}: {key}: {m}")


def test_the_tolerance_can_fail(kinematics):
    """A change of one part in 1e10 in one joint is caught: the tolerance is rounding's, not the algorithm's."""
    recorded = REFERENCE["rcm_jacobian_box"]["theta"]
    with pytest.raises(AssertionError):
        torch.testing.assert_close(recorded * (1 + 1e-10), recorded, rtol=RTOL, atol=ATOL["theta"])


@pytest.fixture(scope="module")
def chaotic_runs(kinematics):
    """Each chaotic case run twice here."""
    return {case: (record.CASES[case](*kinematics), record.CASES[case](*kinematics)) for case in CHAOTIC}


@pytest.mark.slow
@pytest.mark.parametrize("case", CHAOTIC)
def test_chaotic_case_runs_to_the_same_bits_twice_on_one_machine(chaotic_runs, case):
    first, second = chaotic_runs[case]
    assert first.keys() == REFERENCE[case].keys()
    for key in first:
        assert torch.equal(first[key], second[key]), f"{case}: {key} differs between two runs with the same seeds"


@pytest.mark.slow
@pytest.mark.parametrize("case", CHAOTIC)
def test_chaotic_case_keeps_the_recorded_accuracy(chaotic_runs, case):
    """g along the run (tip miss² + Λ d⊥²): the recorded run's worst, within a factor that a few flipped
    choices cannot reach but a lost part would (the P=16 K=5 case's worst g is 2.5e-8 m², 0.16 mm)."""
    fresh, recorded = chaotic_runs[case][0], REFERENCE[case]
    worst, recorded_worst = fresh["g"].max(), recorded["g"].max()
    assert worst <= 4 * recorded_worst, f"{case}: worst g {worst:.3g} against the recorded {recorded_worst:.3g}"
    assert fresh["acceptance"].mean() >= 0.5 * recorded["acceptance"].mean()  # the gate still takes steps


@pytest.mark.slow
def test_the_velocity_box_holds_in_the_chaotic_rollout(chaotic_runs, kinematics):
    """plus_velocity_box runs at dt = 2 ms: no joint moves faster than its limit between control steps."""
    moved = chaotic_runs["plus_velocity_box"][0]["theta"].diff(dim=0).abs()
    assert (moved <= kinematics[1].velocity_limit * 0.002 * (1 + 1e-9)).all()


@pytest.mark.slow
def test_compiled_counter_tick_keeps_theorem1_and_runs_to_the_same_bits(kinematics):
    """The compiled counter-stream BAORNN+ tick, built as baornn and baornn-ros build it (the shipped
    Inductor options): g after each tick is at most g of the pose it began from against the tick's target
    (Theorem 1; the per-step layer's candidates pass the same gate), and a second compiled run gives the
    same bits. The first run builds one graph for each kind of state it meets (the first tick's, without a
    motion to extrapolate, and the later ones'), none more for the counter's or the fields' layout."""
    from torch._dynamo.utils import counters

    counters.clear()
    first = record.compiled_tick(kinematics[1], TICK_INDUCTOR_OPTIONS)
    assert counters["stats"]["unique_graphs"] == 2
    second = record.compiled_tick(kinematics[1], TICK_INDUCTOR_OPTIONS)
    for key in first:
        assert torch.equal(first[key], second[key])
    cell = record.checkpoint_network(kinematics[1])[0]  # any cell of the same Λ and P_rcm evaluates g alike
    previous = kinematics[1].tool_points(record.READY[None])
    for step, theta in enumerate(first["theta"]):
        target = record.X_REF + torch.tensor((0.0, 0.001, 0.0), dtype=torch.float64) * step
        g_start = cell.objective(*previous, target).g
        assert first["g"][step] <= g_start * (1 + 1e-12) + 1e-18
        previous = kinematics[1].tool_points(theta)
    assert first["g"][-1] <= 4 * REFERENCE["compiled_plus_tick"]["g"][-1]  # the recorded tick's progress


def test_checkpoint_from_before_the_move_resumes_as_one_written_now(kinematics, tmp_path):
    """The old format loads (12 of 30 steps done), and resumes to the same bits as the same state saved in
    today's format; the whole run keeps the recorded run's accuracy."""
    resumed = []
    for source in (DATA / "checkpoint_before_issue12.pt", tmp_path / "now.pt"):
        cell, net = record.checkpoint_network(kinematics[1])
        recorder = record.Recorder()
        record.load_checkpoint(source, recorder, cell)
        assert recorder.steps_done == 12
        if not resumed:
            record.save_checkpoint(tmp_path / "now.pt", recorder, cell)
        net.run_steps(recorder.state, recorder, recorder.steps_done, 30)
        resumed.append(recorder.buffers["theta"])
    assert torch.equal(resumed[0], resumed[1])
    recorded = REFERENCE["checkpoint_full_theta"]
    assert torch.equal(resumed[0][:12], recorded[:12])  # the steps before the cut are the checkpoint's own
    circle = record.Circle().reference(record.RCM, 30)
    tip_error = (kinematics[1].tool_points(resumed[0].reshape(-1, 7))[1].reshape(30, -1, 3) - circle[:, None]).norm(dim=-1)
    recorded_error = (kinematics[1].tool_points(recorded.reshape(-1, 7))[1].reshape(30, -1, 3) - circle[:, None]).norm(dim=-1)
    assert tip_error.max() <= 4 * recorded_error.max()
