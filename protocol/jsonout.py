"""JSON that every strict parser reads: what the commands' `--json` prints.

Python's `json.dumps` writes `NaN` and `Infinity` for non-finite floats (a leader has no
spacing error, a run that never slipped has no slip speed), which Node's `JSON.parse`, jq
and Go reject. `dumps` writes `null` for them instead, and numpy scalars and arrays as
plain numbers and lists, so one missing number never makes a whole output unreadable.
"""
from __future__ import annotations

import json
import math
from typing import Any


def finite(value: Any) -> Any:
    """`value` with every NaN or infinity replaced by None (dicts, lists, tuples walked)."""
    if value is None or isinstance(value, (bool, int, str)):
        return value
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: finite(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [finite(v) for v in value]
    if hasattr(value, "tolist"):  # a numpy scalar or array
        return finite(value.tolist())
    return value


def dumps(value: Any, **kwargs) -> str:
    """`json.dumps` of `value` with `null` for every missing number; never NaN or Infinity."""
    default = kwargs.pop("default", None)

    def convert(obj):
        if default is None:
            raise TypeError(f"{type(obj).__name__} is not JSON serializable")
        return finite(default(obj))

    return json.dumps(finite(value), allow_nan=False, default=convert, **kwargs)
