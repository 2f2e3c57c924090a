"""Strict JSON for the files other tools read (check.json, summary.json, mechanism.json):
RFC 8259 has no Infinity or NaN, which Python's json writes by default and jq or a
browser's JSON.parse reject. A quantity that is unbounded or unknown is null there, as
in mechanism.json's `metrics.play_at_0.2mm`."""

from __future__ import annotations

import json
import math
from typing import Any

import numpy as np


def finite(x: Any) -> Any:
    """`x` with numpy scalars and arrays as Python values and every non-finite float as
    None, through dicts, lists and tuples."""
    if isinstance(x, np.ndarray):
        x = x.tolist()
    elif isinstance(x, np.generic):
        x = x.item()
    if isinstance(x, float):
        return x if math.isfinite(x) else None
    if isinstance(x, dict):
        return {k: finite(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [finite(v) for v in x]
    return x


def dumps(x: Any, **kwargs: Any) -> str:
    """json.dumps of `finite(x)`, refusing anything that is still not strict JSON."""
    return json.dumps(finite(x), allow_nan=False, **kwargs)
