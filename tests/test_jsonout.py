"""JSON output is valid JSON: unknown values become null, NumPy values plain numbers."""

import json
import math

import numpy as np
import pytest

from testbed import jsonout


def test_unknown_values_are_null_at_any_depth_and_numpy_values_plain():
    value = {"a": math.nan, "b": [1.0, np.float32("inf"), (np.float64(-math.inf), np.int64(3))],
             "c": np.array([0.5, np.nan]), "d": {"e": np.float64(2.5), "f": "text", "g": None, "h": True}}
    text = jsonout.dumps(value)
    assert json.loads(text) == {"a": None, "b": [1.0, None, [None, 3]], "c": [0.5, None],
                                "d": {"e": 2.5, "f": "text", "g": None, "h": True}}
    assert "NaN" not in text and "Infinity" not in text


def test_the_standard_library_alone_would_write_invalid_json():
    with pytest.raises(ValueError):
        json.dumps({"a": math.nan}, allow_nan=False)
    assert json.loads(jsonout.dumps({"a": math.nan})) == {"a": None}
