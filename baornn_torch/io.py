"""Where results go, and atomic result files: write to a temporary file in the same directory, then rename over the target."""

from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path

import numpy as np


def _atomic(path: Path, write) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as handle:
            write(handle)
            handle.flush()
            os.fsync(handle.fileno())
        os.replace(tmp, path)  # atomic on POSIX: readers see the old file or the new one, never half
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def write_json(path: Path, data: dict) -> Path:
    """Write ``data`` as JSON (no NaN) atomically: a crash leaves the old file or the new one, never half of one."""
    text = json.dumps(data, indent=2, sort_keys=False, allow_nan=False).encode()
    return _atomic(path, lambda handle: handle.write(text + b"\n"))


def write_npz(path: Path, arrays: dict[str, np.ndarray]) -> Path:
    """Write ``arrays`` as a compressed .npz atomically."""
    return _atomic(path, lambda handle: np.savez_compressed(handle, **arrays))


def hydra_output_dir() -> Path:
    """Hydra's run directory inside a Hydra app, else the current directory."""
    try:
        from hydra.core.hydra_config import HydraConfig

        if HydraConfig.initialized():
            return Path(HydraConfig.get().runtime.output_dir)
    except Exception:
        pass
    return Path.cwd()
