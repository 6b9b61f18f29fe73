#!/usr/bin/env python
"""The benchmark lives in the package (``baornn_torch.bench``); this runs it as ``baornn-bench`` does."""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from baornn_torch.bench.cli import main  # noqa: E402

if __name__ == "__main__":
    sys.exit(main())
