"""JSON that strict readers take: NaN and infinity written as null."""

from __future__ import annotations

import math

__all__ = ["json_safe"]


def json_safe(v: object) -> object:
    """``v`` with every NaN or infinity (in dicts, lists and tuples) as None: ``json.dumps``
    would write them as NaN and Infinity, which no strict JSON reader takes (a figure that
    does not exist, e.g. the recall of a class absent from a test set, is null)."""
    if isinstance(v, dict):
        return {k: json_safe(x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [json_safe(x) for x in v]
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return v
