"""JSON text with parts encoded beforehand.

A status put at 10 Hz may carry parts that change slowly and are dear to encode (the latency
histograms, :meth:`contract.latency.LatencyHistogram.report_json`). :func:`dumps` writes a document
whose values are, by identity, such parts as their text, and encodes only the rest.
"""

from __future__ import annotations

import json
import os
from typing import Any

_MARK = f"\x00part{os.getpid()}:"
"""What a pre-encoded part is first written as, with its number after it."""
_TOKEN = json.dumps(_MARK)[1:-1]
"""The mark as it reads in the JSON text (json.dumps escapes the NUL, so no string of the
document's own can read the same)."""


def dumps(doc: dict[str, Any], parts: dict[int, str]) -> str:
    """``json.dumps(doc)``, except that a value ``v`` anywhere in nested dicts with ``id(v)`` in
    ``parts`` is written as ``parts[id(v)]``, which must be that value's JSON text."""
    found: list[str] = []

    def swap(d: dict[str, Any]) -> dict[str, Any]:
        out = {}
        for k, v in d.items():
            text = parts.get(id(v))
            if text is not None:
                out[k] = f"{_MARK}{len(found)}"
                found.append(text)
            else:
                out[k] = swap(v) if isinstance(v, dict) else v
        return out

    text = json.dumps(swap(doc))
    for i, part in enumerate(found):
        text = text.replace(f'"{_TOKEN}{i}"', part, 1)
    return text
