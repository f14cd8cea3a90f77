"""What every study in benchmarks/ does with its result: JSON to a file (its folder made) and to stdout."""

from __future__ import annotations

import json
from pathlib import Path


def emit(out: dict, path: Path) -> None:
    """Write ``out`` as indented JSON to ``path`` (creating its folder) and print it."""
    text = json.dumps(out, indent=2)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)
    print(text)
