"""The counter-based direction stream: the hash against a plain-Python transcription, the normals'
statistics, the stream's invariants (seed, batch size, checkpoint) and the cell and tick on it."""

import math

import pytest
import torch

from baornn_torch.counter_rng import MASK32, counter_normals, hash32, key_of
from baornn_torch.errors import ConfigError
from baornn_torch.layers import RandomDirections
from baornn_torch.presets import compose

from .conftest import RCM_POINT, READY, f64


def fmix32(x: int) -> int:
    """murmur3's 32-bit finaliser on Python ints (arbitrary precision: no overflow to work around)."""
    x ^= x >> 16
    x = (x * 0x85EBCA6B) & MASK32
    x ^= x >> 13
    x = (x * 0xC2B2AE35) & MASK32
    return x ^ (x >> 16)


def test_hash_matches_a_plain_python_transcription():
    values = [0, 1, 2, 0xFFFFFFFF, 0x80000000, 123456789] + torch.randint(0, 2**32, (200,), dtype=torch.int64).tolist()
    got = hash32(torch.tensor(values, dtype=torch.int64)).tolist()
    assert got == [fmix32(v) for v in values]
    assert fmix32(1) == 0x514E28B7  # murmur3's published fmix32(1)


def test_normals_have_standard_statistics():
    z = counter_normals(torch.tensor(key_of(7)), torch.tensor(3), 4, 5000, 7, torch.float64).flatten()
    n = z.numel()
    assert abs(z.mean().item()) < 4 / math.sqrt(n)
    assert abs(z.var().item() - 1) < 0.03
    # the share inside ±1σ and ±2σ, and no value beyond what 2^-32 allows (sqrt(-2 ln 2^-33) ≈ 6.8)
    assert abs((z.abs() < 1).double().mean().item() - 0.6827) < 0.01
    assert abs((z.abs() < 2).double().mean().item() - 0.9545) < 0.005
    assert z.abs().max() < 6.8
    # the cosine and sine halves, and consecutive draws, are uncorrelated
    a = counter_normals(torch.tensor(key_of(7)), torch.tensor(4), 4, 5000, 7, torch.float64).flatten()
    assert abs(torch.corrcoef(torch.stack([z, a]))[0, 1].item()) < 0.02
    halves = counter_normals(torch.tensor(key_of(7)), torch.tensor(3), 1, 20000, 2, torch.float64)
    assert abs(torch.corrcoef(halves[0].T)[0, 1].item()) < 0.03


def test_stream_is_seeded_batch_independent_and_checkpointable():
    a = RandomDirections(7, seed=11, kind="counter")
    first = a(3, 2, torch.float64)
    second = a(3, 2, torch.float64)
    assert not torch.equal(first, second)
    torch.testing.assert_close(first.norm(dim=-1), torch.ones(3, 2, dtype=torch.float64), atol=1e-12, rtol=0)
    b = RandomDirections(7, seed=11, kind="counter")
    wide = b(3, 64, torch.float64)
    assert torch.equal(wide[:, :2], first)  # trial i's directions do not depend on the batch size
    assert not torch.equal(RandomDirections(7, seed=12, kind="counter")(3, 2, torch.float64), first)
    saved = a.get_state()
    third = a(3, 2, torch.float64)
    a.set_state(saved)
    assert torch.equal(a(3, 2, torch.float64), third)
    a.reseed(11)
    assert torch.equal(a(3, 2, torch.float64), first)


def test_bad_kind_and_state_are_refused():
    with pytest.raises(ConfigError, match=r"rng \(the direction stream\) must be one of"):
        RandomDirections(7, kind="mersenne")
    with pytest.raises(ConfigError, match="int64 scalar"):
        RandomDirections(7, kind="counter").set_state(torch.zeros(5, dtype=torch.uint8))
    with pytest.raises(ConfigError, match="uint8"):
        RandomDirections(7).set_state(torch.tensor(3))


@pytest.mark.slow
def test_counter_cell_keeps_theorem_1_and_reaches_a_static_target(iiwa):
    x_ref = f64(0.58, 0.02, 0.24)
    cell = compose(iiwa, RCM_POINT, rcm_weight=2.5, pairs=4, adaptive_step=True, seed=3, rng="counter")
    state = cell.initial_state(f64(*READY).repeat(3, 1), x_ref)
    g = [state.g]
    for _ in range(1500):
        state, _ = cell(state, x_ref)
        g.append(state.g)
    g = torch.stack(g)
    assert (g.diff(dim=0) <= 0).all()
    assert g[-1].max() < 1e-6 * g[0].min()  # as the generator stream does on this target (≈ 1e-8 after 1500)


PLUS_STEP = dict(adaptive_step=True, predictive=True, self_motion_filter=True, shaped_antennae=True)


@pytest.mark.parametrize("plus", [{}, PLUS_STEP], ids=["paper", "baornn_plus"])
def test_counter_tick_equals_k_forward_calls(iiwa, plus):
    """A tick is the per-step layer (BAORNN+'s probe and prediction) and K iterations, nothing else."""
    x_ref = f64(0.58, 0.02, 0.24)
    a = compose(iiwa, RCM_POINT, rcm_weight=2.5, pairs=2, seed=5, rng="counter", **plus)
    b = compose(iiwa, RCM_POINT, rcm_weight=2.5, pairs=2, seed=5, rng="counter", **plus)
    sa = sb = a.initial_state(f64(*READY).repeat(2, 1), x_ref)
    accepted = torch.zeros(2, dtype=torch.long)
    previous = None
    for step in range(4):
        target = x_ref + f64(0.001, 0.0, 0.0) * step  # a moving reference, so the prediction has work
        velocity = None if previous is None else sa.theta - previous
        previous = sa.theta
        sa, n = a.tick(sa, target, 3, velocity=velocity)
        accepted += n
        sb, _ = b.begin_control_step(sb, target, velocity)
        for _ in range(3):
            sb, info = b(sb, target)
    assert torch.equal(sa.theta, sb.theta) and accepted.sum() > 0
    assert (sa.antennae is None) == (not plus) and (sa.antennae is None or torch.equal(sa.antennae, sb.antennae))


@pytest.mark.slow
def test_compiled_counter_cell_draws_inside_its_graph_and_equals_eager(iiwa_fused):
    from torch._dynamo.utils import counters

    torch._dynamo.reset()
    counters.clear()
    x_ref = f64(0.58, 0.02, 0.24)
    eager = compose(iiwa_fused, RCM_POINT, rcm_weight=2.5, seed=4, rng="counter")
    compiled = compose(iiwa_fused, RCM_POINT, rcm_weight=2.5, seed=4, rng="counter").compile()
    a = b = eager.initial_state(f64(*READY).repeat(4, 1), x_ref)
    for _ in range(20):
        a, _ = eager(a, x_ref)
        b, _ = compiled(b, x_ref)
    # the integers are exact; float32 log/cos may differ in the last bit between eager and compiled
    torch.testing.assert_close(a.theta, b.theta, atol=1e-6, rtol=0)
    assert compiled.compiled.iteration_ran and int(compiled.directions.get_state()) == 20
    assert counters["stats"]["unique_graphs"] == 1  # one graph for all 20 iterations: the draw and the state's layout fit it


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")
def test_counter_stream_is_the_same_on_a_gpu():
    values = torch.randint(0, 2**32, (1000,), dtype=torch.int64)
    assert torch.equal(hash32(values.cuda()).cpu(), hash32(values))  # integers: exact
    key, counter = torch.tensor(key_of(3)), torch.tensor(9)
    cpu = counter_normals(key, counter, 4, 64, 7, torch.float32)
    gpu = counter_normals(key.cuda(), counter.cuda(), 4, 64, 7, torch.float32).cpu()
    torch.testing.assert_close(gpu, cpu, atol=1e-5, rtol=1e-5)  # float32 log/cos may round differently
