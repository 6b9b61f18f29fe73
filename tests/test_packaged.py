"""Graphs compiled ahead of time (AOTInductor packages): stored, loaded, checked against their eager function."""

from __future__ import annotations

import tempfile
from typing import NamedTuple

import pytest
import torch

from baornn_torch import packaged
from baornn_torch.packaged import PackagedGraph, _flatten, _unflatten


class Pair(NamedTuple):
    value: torch.Tensor
    spare: torch.Tensor | None


class Scaled(torch.nn.Module):
    """value · w + x · k, and the sum of value times a plain gain: a buffer, a plain attribute and a number the graph fixes."""

    def __init__(self, weight: float, gain: float = 2.0) -> None:
        super().__init__()
        self.register_buffer("weight", torch.tensor(weight, dtype=torch.float64))
        self.gain = gain

    def step(self, pair: Pair, x: torch.Tensor, k: int):
        return Pair(pair.value * self.weight + x * k, None), (pair.value.sum() * self.gain).reshape(1)


def _inputs(n: int = 3):
    return Pair(torch.arange(float(n), dtype=torch.float64), None), torch.ones(n, dtype=torch.float64)


def test_a_structure_is_taken_apart_and_put_together_again_with_its_tensors_in_order():
    a, b, c = torch.zeros(1), torch.ones(2), torch.full((3,), 2.0)
    value = (Pair(a, None), [b, 5, (c, 0.5)], None)
    tensors: list[torch.Tensor] = []
    structure = _flatten(value, tensors)
    assert [t.shape for t in tensors] == [a.shape, b.shape, c.shape] and all(x is y for x, y in zip(tensors, (a, b, c), strict=True))
    rebuilt = _unflatten(structure, iter(tensors))
    assert isinstance(rebuilt[0], Pair) and rebuilt[0].value is a and rebuilt[0].spare is None
    assert rebuilt[1][0] is b and rebuilt[1][1] == 5 and rebuilt[1][2][0] is c and rebuilt[1][2][1] == 0.5 and rebuilt[2] is None
    hash(structure)  # a signature's key
    with pytest.raises(TypeError, match="^a packaged graph takes tensors, tuples, None and numbers, got dict$"):
        _flatten(({"a": a},), [])


def test_the_key_follows_what_the_graph_fixes():
    pair, x = _inputs()

    def key(module, inputs=(pair, x, 2)):
        tensors: list[torch.Tensor] = []
        structure = _flatten(inputs, tensors)
        return PackagedGraph(module.step, module, "scaled", "unused")._key(structure, tensors)

    base = key(Scaled(1.5))
    assert key(Scaled(1.5)) == base  # the same module, built again: the same key (no address, no time in it)
    assert key(Scaled(2.5)) != base  # a buffer's value
    assert key(Scaled(1.5, gain=3.0)) != base  # a plain attribute, which the module's repr does not show
    assert key(Scaled(1.5), (pair, x, 3)) != base  # a number fixed in the graph
    assert key(Scaled(1.5), _inputs(4) + (2,)) != base  # a shape


@pytest.mark.slow
def test_a_graph_is_built_once_stored_and_loaded_by_the_next_start(tmp_path, monkeypatch):
    module = Scaled(1.5)
    pair, x = _inputs()
    built, loaded = packaged.COUNTS["built"], packaged.COUNTS["loaded"]
    first = PackagedGraph(module.step, module, "scaled", tmp_path)
    eager = module.step(pair, x, 2)
    out = first(pair, x, 2)
    assert packaged.COUNTS["built"] == built + 1 and len(list(tmp_path.glob("scaled-*.pt2"))) == 1
    again = first(pair, x, 2)  # the package's own run, not the eager first call
    for result in (out, again):
        assert isinstance(result[0], Pair) and result[0].spare is None
        assert torch.equal(result[0].value, eager[0].value) and torch.equal(result[1], eager[1])
    assert torch.equal(again[0].value, torch.tensor([2.0, 3.5, 5.0], dtype=torch.float64))  # 0·1.5+2, 1·1.5+2, 2·1.5+2
    # a new instance (the next start): the package is loaded, nothing built. The loader unpacks it under the
    # temporary folder, here one of the test's own, which must end empty
    scratch = tmp_path / "scratch"
    scratch.mkdir()
    monkeypatch.setenv("TMPDIR", str(scratch))  # the C++ loader's
    monkeypatch.setattr(tempfile, "tempdir", str(scratch))  # Python's, read once a process
    second = PackagedGraph(module.step, module, "scaled", tmp_path)
    with torch.inference_mode():  # the real-time loop's inference tensors
        assert torch.equal(second(pair, x, 2)[0].value, eager[0].value)
        assert torch.equal(second(*_inputs(), 2)[1], torch.tensor([6.0], dtype=torch.float64))  # (0+1+2)·2
        # a view of the same shape (stride 0 here) is copied dense for the package, which does not check strides
        view = torch.tensor([0.5], dtype=torch.float64).expand(3)
        assert torch.equal(second(pair, view, 2)[0].value, torch.tensor([1.0, 2.5, 4.0], dtype=torch.float64))  # v·1.5 + 0.5·2
    assert packaged.COUNTS["built"] == built + 1 and packaged.COUNTS["loaded"] == loaded + 1
    # and it ran from a package whose unpacked files were gone: nothing is left behind (a node's start left two
    # 2.4 MB folders in /tmp, which only a loader freed before the process ends removes)
    assert list(scratch.iterdir()) == []


@pytest.mark.slow
def test_a_stored_package_that_cannot_be_read_or_disagrees_is_built_again(tmp_path, monkeypatch):
    """Whatever the key misses is caught at load: the package's first call is checked against the eager function."""
    monkeypatch.setattr(PackagedGraph, "_key", lambda self, structure, tensors: "same")
    pair, x = _inputs()
    (tmp_path / "scaled-same.pt2").write_bytes(b"not a package")
    one = Scaled(1.5)
    with pytest.warns(UserWarning, match="cannot be loaded"):
        assert torch.equal(PackagedGraph(one.step, one, "scaled", tmp_path)(pair, x, 2)[0].value, one.step(pair, x, 2)[0].value)
    other = Scaled(2.5)  # another module under the same key: the stored package is 1.5's
    graph = PackagedGraph(other.step, other, "scaled", tmp_path)
    with pytest.warns(UserWarning, match="disagrees with its eager function: built again"):
        graph(pair, x, 2)
    assert torch.equal(graph(pair, x, 2)[0].value, torch.tensor([2.0, 4.5, 7.0], dtype=torch.float64))  # the package's run: 2.5 now


class Counting(Scaled):
    """Scaled, counting its calls in a buffer (as a counter stream counts its draws)."""

    def __init__(self) -> None:
        super().__init__(1.5)
        self.register_buffer("calls", torch.zeros((), dtype=torch.int64))

    def step(self, pair: Pair, x: torch.Tensor, k: int):
        self.calls.add_(1)
        return super().step(pair, x, k)


def test_a_graph_that_changes_its_modules_buffers_is_refused_in_one_line(tmp_path):
    """A package would keep the buffer as its own constant: the module's count would stay where it was."""
    from baornn_torch.errors import ConfigError

    module = Counting()
    with pytest.raises(
        ConfigError,
        match=r"^counting changes its module's buffers \(calls\), which a package would keep to itself: set kinematics.tick_package=false",
    ):
        PackagedGraph(module.step, module, "counting", tmp_path)(*_inputs(), 2)
    assert not list(tmp_path.glob("*.pt2"))
