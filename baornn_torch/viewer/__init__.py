"""See a run: a 3D replay in the browser (viser). :mod:`.replay` computes what is shown from a run
directory (no viser needed); :mod:`.scene` draws it; ``baornn-view`` (:mod:`.app`) serves or exports it."""

from .replay import Replay, ViewerError, build_replay, load_run, run_dirs

__all__ = ["Replay", "ViewerError", "build_replay", "load_run", "run_dirs"]
