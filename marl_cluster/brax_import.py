"""Import brax without the two lines it prints on every import.

brax imports mujoco's MJX, whose optional `warp` backend prints "Failed to import warp: ..." to
stdout when NVIDIA's warp is absent (always, on a CPU install). We use brax only for its
distribution and its `Env` interface, neither of which touches warp, so the first import of brax
runs with stdout captured; once mujoco is in `sys.modules`, later imports print nothing anyway.
"""

from __future__ import annotations

import contextlib
import importlib
import io
import sys
from types import ModuleType


def import_brax(module: str) -> ModuleType:
    """`importlib.import_module(module)` (a brax module), with what the import prints discarded."""
    if module in sys.modules:
        return sys.modules[module]
    with contextlib.redirect_stdout(io.StringIO()):
        return importlib.import_module(module)
