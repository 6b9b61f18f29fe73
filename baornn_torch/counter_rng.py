"""A counter-based normal generator written in plain tensor ops, so ``torch.compile`` can fuse it.

A ``torch.Generator`` cannot enter a compiled graph: its draws run eagerly between graphs, and at
batch 1024 they cost about a quarter of the cell's FK pass. Here the random numbers are a pure
function of (key, counter, element index): a 32-bit integer hash (xor-shift/multiply rounds with the
murmur3 finaliser's constants) turned into normals by the Box–Muller transform. That buys:

- the draw compiles into the same kernel as the cell's step (and a whole tick's draws into the tick);
- the integers are exact, so the stream is the same on every device and in eager and compiled mode,
  up to the last bits of float32 ``log``/``cos`` (checked on CPU, eager against compiled; no GPU was
  available to check a device);
- a checkpoint of the generator is one integer (the counter);
- element (p, i, j) of a draw depends on the trial index i, not on the batch size, so trial i of a
  batch sees the same directions as trial i of a larger batch.

Integers are held in int64 with values in [0, 2^32): every product is split so it stays below 2^63
(no reliance on signed overflow, which C++ leaves undefined).
"""

from __future__ import annotations

import math

import torch

MASK32 = 0xFFFFFFFF
_GOLDEN = 0x9E3779B9  # 2^32 / golden ratio: decorrelates consecutive counters and the second uniform


def _mul32(x: torch.Tensor, constant: int) -> torch.Tensor:
    """x·c mod 2^32 for x in [0, 2^32) and a 32-bit constant, without exceeding int64."""
    low, high = constant & 0xFFFF, constant >> 16
    return (x * low + (((x * high) & 0xFFFF) << 16)) & MASK32


def hash32(x: torch.Tensor) -> torch.Tensor:
    """A bijective 32-bit mix of int64 values in [0, 2^32) (murmur3's finaliser)."""
    x = x ^ (x >> 16)
    x = _mul32(x, 0x85EBCA6B)
    x = x ^ (x >> 13)
    x = _mul32(x, 0xC2B2AE35)
    return x ^ (x >> 16)


def key_of(seed: int) -> int:
    """The 32-bit key of a seed (any Python int)."""
    return int(hash32(torch.tensor(int(seed) & MASK32, dtype=torch.int64)))


def counter_normals(key: torch.Tensor, counter: torch.Tensor, pairs: int, batch: int, n: int, dtype: torch.dtype) -> torch.Tensor:
    """Standard normals (pairs, batch, n) for draw number ``counter`` of the stream ``key``.

    Args:
        key: () int64, from :func:`key_of`.
        counter: () int64, the draw number (the caller advances it).
    Each Box–Muller pair gives two normals (its cosine and sine halves), so 3 hashes make 2 normals.
    """
    device = key.device
    half = (n + 1) // 2
    trial = torch.arange(batch, device=device, dtype=torch.int64).view(1, batch, 1)
    pair = torch.arange(pairs, device=device, dtype=torch.int64).view(pairs, 1, 1)
    column = torch.arange(half, device=device, dtype=torch.int64).view(1, 1, half)
    element = ((trial * pairs + pair) * half + column) & MASK32  # independent of the batch size
    draw = hash32((counter * _GOLDEN + key) & MASK32)
    first = hash32(hash32(element ^ key) ^ draw)
    second = hash32((first + _GOLDEN) & MASK32)
    u1 = (first.to(dtype) + 0.5) * (1.0 / 4294967296.0)  # in (0, 1): log is finite
    angle = second.to(dtype) * (2.0 * math.pi / 4294967296.0)
    radius = torch.sqrt(-2.0 * torch.log(u1))
    return torch.cat([radius * torch.cos(angle), radius * torch.sin(angle)], dim=-1)[..., :n]
