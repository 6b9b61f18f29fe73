"""MkDocs hook: write docs/generated/ (benchmark tables, the config reference) before every build."""

import importlib.util
from pathlib import Path

GENERATOR = Path(__file__).resolve().parent.parent / "scripts" / "docs_generate.py"


def on_pre_build(config, **kwargs):
    spec = importlib.util.spec_from_file_location("docs_generate", GENERATOR)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    module.generate()
