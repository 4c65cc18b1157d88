"""What every benchmark does last: its figures as a JSON document, where ``--json`` says.

A module of its own, named with a leading underscore so that ``run_all.py`` does not take it for a
benchmark; each script imports it from its own directory (``python benchmarks/<name>.py`` puts that
directory first on ``sys.path``).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any


def write_json(path: str | Path, doc: dict[str, Any]) -> Path:
    """Write ``doc`` to ``path`` (indented, one trailing newline; missing folders made) and say so."""
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(doc, indent=2) + "\n")
    print(f"wrote {out}")
    return out
