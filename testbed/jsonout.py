"""JSON output that is valid JSON: unknown values (NaN, infinities) are written as ``null``.

Python's ``json`` writes NaN as the bare word ``NaN``, which no JSON reader accepts. Reports,
detections, snapshots' ground truth and delay measurements hold NaN wherever a value is unknown
(a robot never seen, a run that never settled), so every JSON file and ``--json`` output of the
testbed goes through :func:`json_ready` (or :func:`dumps`).
"""

from __future__ import annotations

import json
import math

import numpy as np


def json_ready(value):
    """``value`` with every non-finite float (NumPy's too) replaced by None, NumPy scalars and
    arrays made plain Python, through nested dicts, lists and tuples."""
    if isinstance(value, dict):
        return {k: json_ready(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_ready(v) for v in value]
    if isinstance(value, np.ndarray):
        return json_ready(value.tolist())
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, (float, np.floating)):
        return float(value) if math.isfinite(value) else None
    return value


def dumps(value, **options) -> str:
    """:func:`json.dumps` of :func:`json_ready` ``(value)``; refuses NaN should any remain."""
    return json.dumps(json_ready(value), allow_nan=False, **options)
