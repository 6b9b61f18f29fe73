#!/usr/bin/env python
"""Plan before a run: ``python scripts/plan.py [overrides]`` (the same as ``baornn-plan``)."""

from baornn_torch.planning.app import main

if __name__ == "__main__":
    main()
