"""`scenarios.load`: every name a command takes for its SCENARIO argument.

A built-in name or a TOML path (`scenarios.loader`), or "procgen:N", the procedural layout N
(`scenarios.procgen`, which builds on the loader: hence this module above both).
"""

from __future__ import annotations

from pathlib import Path

from scenarios.loader import PROCGEN_PREFIX, load_file
from scenarios.procgen import load_name
from scenarios.schema import Scenario


def load(name_or_path: str | Path) -> Scenario:
    """A Scenario from a built-in name (see `builtin()`, plus "default"), a procedural
    layout "procgen:N" (`scenarios.procgen.layout(N)`; a file of that name: "./procgen:N")
    or a TOML path."""
    if isinstance(name_or_path, str) and name_or_path.startswith(PROCGEN_PREFIX):
        return load_name(name_or_path)
    return load_file(name_or_path)
