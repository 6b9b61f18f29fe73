"""Bit-identity with the outputs recorded before issue 12's move (tests/data/record_reference.py).

Each case is rebuilt by the recording script's own functions and compared with ``torch.equal``: the
paper's cell, P pairs with the general δ ≠ λ step, the adaptive step, BAORNN+ unrolled (with and
without a joint-velocity box), a compiled counter-stream BAORNN+ tick and the Jacobian baselines.
A checkpoint written in the old format resumes to the same θ as the uninterrupted run.

Float results are bit-identical only on the instruction set they were recorded on (vectorised sin,
cos and sqrt differ in the last bit between AVX2 and AVX-512 kernels), so elsewhere these skip.
"""

import importlib.util
from pathlib import Path

import pytest
import torch

DATA = Path(__file__).resolve().parent / "data"
REFERENCE = torch.load(DATA / "reference.pt", weights_only=False)
_spec = importlib.util.spec_from_file_location("record_reference", DATA / "record_reference.py")
record = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(record)

pytestmark = pytest.mark.skipif(
    torch.backends.cpu.get_cpu_capability() != REFERENCE["cpu_capability"],
    reason=f"reference outputs were recorded on {REFERENCE['cpu_capability']}, this CPU runs "
    f"{torch.backends.cpu.get_cpu_capability()} kernels",
)


@pytest.fixture(scope="module")
def kinematics():
    return record.build_kinematics("urdf/iiwa14.urdf", tool_length=0.30), record.build_kinematics(
        "urdf/iiwa14.urdf", tool_length=0.30, backend="fused"
    )


def assert_equal(fresh: dict, recorded: dict):
    assert fresh.keys() == recorded.keys()
    for key in recorded:
        assert torch.equal(fresh[key], recorded[key]), f"{key} differs from the recorded reference"


@pytest.mark.parametrize("case", sorted(record.CASES))
def test_case_is_bit_identical_to_the_recorded_reference(kinematics, case):
    assert_equal(record.CASES[case](*kinematics), REFERENCE[case])


@pytest.mark.slow
def test_compiled_counter_tick_is_bit_identical(kinematics):
    assert_equal(record.compiled_tick(kinematics[1]), REFERENCE["compiled_plus_tick"])


def test_checkpoint_from_before_the_move_resumes_bit_identically(kinematics, tmp_path):
    cell, net = record.checkpoint_network(kinematics[1])
    recorder = record.Recorder()
    record.load_checkpoint(DATA / "checkpoint_before_issue12.pt", recorder, cell)
    assert recorder.steps_done == 12
    net.run_steps(recorder.state, recorder, recorder.steps_done, 30)
    assert torch.equal(recorder.buffers["theta"], REFERENCE["checkpoint_full_theta"])
