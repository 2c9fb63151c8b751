"""The one JSON encoding of graphloc's output files (summary.json, metrics.json, a batch's
tasks.json and params.json): numpy scalars and arrays as plain numbers and lists, a
non-finite float as null (JSON has no inf or NaN; Python's ``Infinity`` breaks other
readers), anything else as its string."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np


def jsonable(o: Any) -> Any:
    """``o`` with only JSON's own types in it."""
    if isinstance(o, dict):
        return {str(k): jsonable(v) for k, v in o.items()}
    if isinstance(o, list | tuple):
        return [jsonable(v) for v in o]
    if isinstance(o, np.ndarray):
        return jsonable(o.tolist())
    if isinstance(o, np.generic):
        return jsonable(o.item())
    if isinstance(o, float):
        return o if math.isfinite(o) else None
    if o is None or isinstance(o, str | int | bool):
        return o
    return str(o)


def dumps(o: Any, indent: int | None = 2) -> str:
    return json.dumps(jsonable(o), indent=indent, allow_nan=False)


def write_json(path: Path, o: Any) -> None:
    """``o`` as indented JSON, with a final newline."""
    Path(path).write_text(dumps(o) + "\n")
