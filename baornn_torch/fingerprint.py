"""Hashes of what a stored result depends on: this library's code, the machine, and an object's whole state.

A stored result (a compiled package, a settled start) is found again only under the same key, so a key
must change with anything that could change the result: a file of this library, torch or the CPU, and
every number, tensor and random stream's state the computation reads.
"""

from __future__ import annotations

import contextlib
import enum
import functools
import hashlib
import platform
import types
from pathlib import Path

import numpy as np
import torch


@functools.cache
def code() -> str:
    """This library's source, hashed: a change to any of its modules changes every key."""
    digest = hashlib.sha256()
    root = Path(__file__).parent
    for source in sorted(root.rglob("*.py")):
        digest.update(str(source.relative_to(root)).encode())
        digest.update(source.read_bytes())
    return digest.hexdigest()


@functools.cache
def machine() -> str:
    """torch's version and build, the platform and the CPU's model and instruction set (a float result
    differs in its last bits from one CPU to another)."""
    cpu = ""
    with contextlib.suppress(OSError):
        lines = Path("/proc/cpuinfo").read_text().splitlines()
        cpu = "|".join(next((line for line in lines if line.startswith(field)), "") for field in ("model name", "flags"))
    return "|".join(
        (torch.__version__, str(torch.version.git_version), platform.platform(), platform.machine(), platform.python_version(), cpu)
    )


_PLAIN = (type(None), bool, int, float, complex, str, bytes, enum.Enum, torch.dtype, torch.device)
#: the packages whose objects are walked attribute by attribute (torch's modules are, too); any other
#: object (an extension type, a compiled function's internals) counts by its class alone
_WALKED = frozenset({"baornn_torch", "pytorch_kinematics"})


def update_with_state(digest, value) -> None:
    """Feed ``digest`` with everything reachable from ``value``: numbers and strings by value, tensors and
    arrays by their bytes, a ``torch.Generator`` by its state, and objects (torch modules among them) by
    their class and attributes, through lists, tuples, sets and dicts, each object once. Objects of other
    packages than this one and pytorch-kinematics count by their class alone (torch modules are walked):
    a reader of a stored result checks what it can of it besides."""
    seen: dict[int, object] = {}  # holding each object, so no id is reused by a later one while this runs

    def walk(item) -> None:
        if isinstance(item, _PLAIN):
            digest.update(repr(item).encode())
            return
        if id(item) in seen:
            digest.update(b"<seen>")
            return
        seen[id(item)] = item
        if isinstance(item, torch.Tensor):
            digest.update(repr((tuple(item.shape), item.dtype, item.device.type)).encode())
            digest.update(item.detach().cpu().contiguous().reshape(-1).view(torch.uint8).numpy().tobytes())
        elif isinstance(item, np.ndarray):
            digest.update(repr((item.shape, item.dtype)).encode())
            digest.update(np.ascontiguousarray(item).tobytes())
        elif isinstance(item, torch.Generator):
            digest.update(b"generator")
            walk(item.get_state())
        elif isinstance(item, dict):
            digest.update(b"{")
            for key in sorted(item, key=repr):
                walk(key)
                walk(item[key])
            digest.update(b"}")
        elif isinstance(item, list | tuple):
            digest.update(type(item).__qualname__.encode() + b"(")
            for element in item:
                walk(element)
            digest.update(b")")
        elif isinstance(item, set | frozenset):
            digest.update(repr(sorted(map(repr, item))).encode())
        elif isinstance(item, type | types.FunctionType | types.BuiltinFunctionType | types.MethodType | functools.partial):
            digest.update(getattr(item, "__qualname__", repr(type(item))).encode())
            if isinstance(item, types.MethodType):
                walk(item.__self__)
            elif isinstance(item, functools.partial):
                walk((item.func, item.args, item.keywords))
        else:
            kind = type(item)
            digest.update(f"{kind.__module__}.{kind.__qualname__}".encode())
            if isinstance(item, torch.nn.Module) or kind.__module__.split(".")[0] in _WALKED:
                attributes = dict(getattr(item, "__dict__", {}))
                attributes.update((slot, getattr(item, slot)) for slot in getattr(kind, "__slots__", ()) if hasattr(item, slot))
                walk(attributes)

    walk(value)
