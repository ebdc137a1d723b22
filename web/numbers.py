"""A value from a file as a number, whatever the file holds."""

from __future__ import annotations

import math
from typing import Any


def number(v: Any) -> float | None:
    """`v` as a finite float, or None (a file may hold any type where a number belongs)."""
    if isinstance(v, bool) or v is None:
        return None
    try:
        f = float(v)
    except (TypeError, ValueError, OverflowError):
        return None
    return f if math.isfinite(f) else None
