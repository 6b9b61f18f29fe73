"""Graphs compiled ahead of time: a function exported (``torch.export``) and compiled by AOTInductor into a
package stored in a folder, which the next start loads without tracing anything.

``torch.compile`` stores its graphs too (Inductor's cache), but every start traces the function again
(Dynamo) before it can look them up: 8 to 10 s for BAORNN+'s real-time tick. A package loads in
milliseconds. A package is kept per input signature (shapes, dtypes, which optional inputs are None),
and keyed by what its graph depends on: this library's code, the owner module's tensors and structure,
torch's version and the CPU. What a key could still miss is caught at load: a package's first call is
checked against the eager function on the same inputs, and one that disagrees is built again.
"""

from __future__ import annotations

import contextlib
import hashlib
import logging
import os
import shutil
import tempfile
import warnings
from pathlib import Path

import torch
from torch import nn

from . import fingerprint
from .errors import ConfigError, require

#: the packages' folder in a compile cache (``kinematics.compile_cache``)
PACKAGES = "packages"

#: the process's packages so far, by what happened (``compiled.measured_build`` reads them)
COUNTS = {"built": 0, "loaded": 0}

#: how far a package's outputs may be from the eager function's, as a fraction of each output's largest
#: element (and 1e-12 besides): the same lowering as ``torch.compile``'s, so the two differ by rounding,
#: amplified where an eigendecomposition takes it (BAORNN+'s antennae at P = 8, K = 2: 1.3e-7 on a scale of
#: 4.7, its θ to the last bit); a stale package, made for another arm or setting, is off by far more
AGREEMENT = 1e-6


class PackagedGraph:
    """``fn`` (a method of ``owner``) compiled ahead of time, one package per input signature, stored in
    ``folder`` as ``<name>-<key>.pt2``. Called as ``fn`` is; its arguments are tensors, None, NamedTuples
    and tuples of them, and plain numbers (fixed in the graph: a new number is a new signature).

    The first call of a signature runs ``fn`` eagerly, then loads the stored package (or builds and stores
    it) and checks that it returns the same: a package that disagrees by more than :data:`AGREEMENT` is
    built again, and a fresh build that disagrees falls back to eager, with a warning."""

    def __init__(self, fn, owner: nn.Module, name: str, folder: str | os.PathLike, options: dict | None = None) -> None:
        self.fn, self.owner, self.name = fn, owner, name
        self.folder = Path(folder).expanduser()
        self.options = dict(options or {})
        # (arguments' structure, tensors' shapes and dtypes) → (the package's run, or None for eager; the output's structure)
        self.signatures: dict[tuple, tuple] = {}

    def __call__(self, *args):
        tensors: list[torch.Tensor] = []
        structure = _flatten(args, tensors)
        signature = (structure, tuple((t.shape, t.dtype, t.device) for t in tensors))
        known = self.signatures.get(signature)
        if known is None:
            return self._first_call(args, structure, tensors, signature)
        run, out_structure = known
        if run is None:
            return self.fn(*args)
        # a package is built for dense inputs and does not check strides: a view (an expand, a slice) is copied
        return _unflatten(out_structure, iter(run([t if t.is_contiguous() else t.contiguous() for t in tensors])))

    def _first_call(self, args, structure, tensors, signature):
        before = {name: buffer.clone() for name, buffer in self.owner.named_buffers()}
        expected = self.fn(*args)
        # a package keeps its module's buffers as its own constants: one the function changes (a counter
        # stream's draw number) would change there, never in the module, whose state would then be wrong
        changed = [name for name, buffer in self.owner.named_buffers() if not torch.equal(buffer, before[name])]
        require(
            not changed,
            ConfigError,
            f"{self.name} changes its module's buffers ({', '.join(changed)}), which a package would keep to itself: set "
            "kinematics.tick_package=false (torch.compile changes them in the module), or controller.rng=generator (drawn outside the graph)",
        )
        expected_tensors: list[torch.Tensor] = []
        out_structure = _flatten(expected, expected_tensors)
        path = self.folder / f"{self.name}-{self._key(structure, tensors)}.pt2"
        dense = [t.contiguous() for t in tensors]
        run = _load(path) if path.exists() else None
        if run is not None and _agree(run(list(dense)), expected_tensors):
            COUNTS["loaded"] += 1
        else:
            if run is not None:
                warnings.warn(f"the stored {self.name} at {path} disagrees with its eager function: built again", stacklevel=3)
            run = self._build(path, structure, dense)
            COUNTS["built"] += 1
            if run is None or not _agree(run(list(dense)), expected_tensors):
                warnings.warn(f"the {self.name} compiled ahead of time disagrees with its eager function: running eager", stacklevel=3)
                run = None
        self.signatures[signature] = (run, out_structure)
        return expected

    def _key(self, structure, tensors) -> str:
        """What the graph depends on, hashed: the code, the owner, the inputs' signature, torch and the CPU."""
        digest = hashlib.sha256()
        for part in (fingerprint.code(), fingerprint.machine(), repr(self.owner), repr(structure), repr(sorted(self.options.items()))):
            digest.update(part.encode())
        digest.update(repr([(tuple(t.shape), t.dtype, t.device.type) for t in tensors]).encode())
        for sub in self.owner.modules():  # the plain settings a graph fixes (a gain, a flag), which a module's repr may not show
            digest.update(repr(sorted((k, v) for k, v in vars(sub).items() if isinstance(v, (bool, int, float, str)))).encode())
        for tensor in _tensors_of(self.owner):
            digest.update(repr((tuple(tensor.shape), tensor.dtype)).encode())
            digest.update(tensor.detach().cpu().contiguous().reshape(-1).view(torch.uint8).numpy().tobytes())
        return digest.hexdigest()[:16]

    def _build(self, path: Path, structure, tensors):
        """Export ``fn`` over these inputs, compile it with AOTInductor and store the package (written
        beside its place, then moved there: a reader never sees half a package) → its run."""
        path.parent.mkdir(parents=True, exist_ok=True)
        partial = path.with_name(f"{path.stem}.{os.getpid()}.partial.pt2")
        try:
            with torch.inference_mode(False), torch.no_grad(), _quiet():
                # ordinary tensors (the loop's are inference tensors, which export does not take as inputs)
                example = tuple(t.clone() for t in tensors)
                program = torch.export.export(_FlatCall(self.fn, self.owner, structure), example, strict=False)
                # a copy: AOTInductor adds its own settings to the dict it is given
                torch._inductor.aoti_compile_and_package(program, package_path=str(partial), inductor_configs=dict(self.options))
            os.replace(partial, path)
        except BaseException:  # a build stopped (Ctrl-C while it compiles) or failed leaves no half package behind
            partial.unlink(missing_ok=True)
            raise
        return _load(path)


class _FlatCall(nn.Module):
    """``fn`` over its arguments' tensors alone, in order, returning its output's tensors: a package's
    interface is a flat tuple of tensors (the owner is a submodule, so its tensors are the graph's constants)."""

    def __init__(self, fn, owner: nn.Module, structure) -> None:
        super().__init__()
        self.owner, self.fn, self.structure = owner, fn, structure

    def forward(self, *tensors):
        out: list[torch.Tensor] = []
        _flatten(self.fn(*_unflatten(self.structure, iter(tensors))), out)
        return tuple(out)


#: a tensor's place in a structure (:func:`_flatten`)
_TENSOR = "tensor"


def _flatten(value, tensors: list):
    """``value``'s tensors appended to ``tensors`` in order → its structure without them, hashable: tuples
    (NamedTuples too) and lists nest, None and plain numbers are kept as they are. Faster than torch's
    pytree, which a real-time tick would pay for at each call."""
    if isinstance(value, torch.Tensor):
        tensors.append(value)
        return _TENSOR
    if isinstance(value, (tuple, list)):
        return (type(value), tuple(_flatten(item, tensors) for item in value))
    require(
        value is None or isinstance(value, (bool, int, float, str)),
        TypeError,
        f"a packaged graph takes tensors, tuples, None and numbers, got {type(value).__name__}",
    )
    return (None, value)


def _unflatten(structure, tensors):
    """The value :func:`_flatten` took apart, its tensors taken from the iterator ``tensors``."""
    if structure is _TENSOR:
        return next(tensors)
    kind, content = structure
    if kind is None:
        return content
    items = [_unflatten(item, tensors) for item in content]
    return kind(*items) if hasattr(kind, "_fields") else kind(items)


def _agree(got, expected) -> bool:
    got = list(got)
    if len(got) != len(expected):
        return False
    for a, b in zip(got, expected, strict=True):
        if a.shape != b.shape or a.dtype != b.dtype:
            return False
        if a.is_floating_point():
            scale = float(b.abs().max()) if b.numel() else 0.0
            if not torch.allclose(a, b, rtol=0.0, atol=AGREEMENT * scale + 1e-12, equal_nan=True):
                return False
        elif not torch.equal(a, b):
            return False
    return True


def _load(path: Path):
    """A stored package's run (a list of input tensors → a list of output tensors), or None where it cannot
    be loaded (written by another torch, cut short). The loader is called directly: the package's own
    callable parses its input and output specs from JSON at every call."""
    try:
        with _quiet(), _extracted_apart():
            return torch._inductor.aoti_load_package(str(path)).loader.boxed_run
    except Exception as exc:  # a package this torch cannot read is built again
        warnings.warn(f"the stored graph {path} cannot be loaded ({type(exc).__name__}: {str(exc)[:200]}): built again", stacklevel=4)
        return None


@contextlib.contextmanager
def _extracted_apart():
    """The loader unpacks a package into a folder of its own under TMPDIR (``aotinductor_*``, 2.4 MB for a tick)
    and removes it only when the loader is freed, which a process that ends at once (:func:`~baornn_torch.cli.exit_at_once`)
    or is killed never does: a node's every start left two behind. Here it unpacks into a folder that is removed once
    the package is loaded, its library mapped and its constants read."""
    folder = tempfile.mkdtemp(prefix="baornn-package-")
    previous = os.environ.get("TMPDIR")
    os.environ["TMPDIR"] = folder  # read by the C++ loader (std::filesystem::temp_directory_path) when it unpacks
    try:
        yield
    finally:
        if previous is None:
            os.environ.pop("TMPDIR", None)
        else:
            os.environ["TMPDIR"] = previous
        shutil.rmtree(folder, ignore_errors=True)


_REGISTERED = frozenset({"_parameters", "_buffers", "_modules"})


def _tensors_of(module: nn.Module):
    """Every tensor the module's graph may read: its parameters and buffers, and tensors kept as plain
    attributes of its submodules (alone, or in a list, tuple or dict)."""
    yield from module.parameters()
    yield from module.buffers()
    for sub in module.modules():
        for name, value in vars(sub).items():
            if name in _REGISTERED:  # the parameters and buffers above, and the submodules walked here
                continue
            items = value.values() if isinstance(value, dict) else value if isinstance(value, (list, tuple)) else (value,)
            yield from (item for item in items if isinstance(item, torch.Tensor) and not isinstance(item, nn.Parameter))


@contextlib.contextmanager
def _quiet():
    """AOTInductor's notes on operators it runs through its fallback and on its CPU check: not the user's concern."""
    loggers = [logging.getLogger(name) for name in ("torch._inductor.ir", "torch.export.pt2_archive._package", "torch._export")]
    levels = [logger.level for logger in loggers]
    for logger in loggers:
        logger.setLevel(logging.ERROR)
    try:
        with warnings.catch_warnings():  # and torch's notes to itself while it exports (deprecations inside torch)
            warnings.simplefilter("ignore", FutureWarning)
            warnings.filterwarnings("ignore", category=UserWarning, module=r"torch\.")
            yield
    finally:
        for logger, level in zip(loggers, levels, strict=True):
            logger.setLevel(level)
