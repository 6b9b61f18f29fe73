#!/usr/bin/env python
"""Run a baornn_torch experiment: ``python scripts/run.py [overrides]`` (the same as ``baornn``)."""

from baornn_torch.app import main

if __name__ == "__main__":
    main()
