"""Import a script of ``pipelines/`` (not a package) as a module for the end-to-end tests."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path
from types import ModuleType

PIPELINES = Path(__file__).resolve().parents[1] / "pipelines"


def load_pipeline(name: str) -> ModuleType:
    """``pipelines/<name>.py`` as the module ``relocalize_<name>_pipeline``."""
    spec = importlib.util.spec_from_file_location(f"relocalize_{name}_pipeline", PIPELINES / f"{name}.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses look their module up while the file executes
    spec.loader.exec_module(module)
    return module
