"""Planning before a procedure, with the batch put to work: is a path reachable through its incision
(:mod:`.feasibility`), which targets can one port reach, and which port reaches the most
(:mod:`.search`, :mod:`.surface`). The ``baornn-plan`` app (:mod:`.app`) drives them from ``conf/``."""

from .search import AT_LIMIT, ReachOptions, ReachResult, search_reach

__all__ = ["AT_LIMIT", "ReachOptions", "ReachResult", "search_reach"]
