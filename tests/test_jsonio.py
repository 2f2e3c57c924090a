"""mpcmech.jsonio: the reports are strict JSON (RFC 8259 has no Infinity or NaN)."""

import json

import numpy as np
import pytest

from mpcmech import jsonio


def test_non_finite_numbers_become_null_and_numpy_values_plain():
    data = {
        "play": float("inf"),
        "per_angle": np.array([1.25, np.inf, np.nan]),
        "n": np.int64(3),
        "nested": [{"x": np.float32(-np.inf)}, (2.0, float("nan"))],
    }
    text = jsonio.dumps(data)
    back = json.loads(text, parse_constant=lambda c: pytest.fail(f"{c} in {text}"))
    assert back == {
        "play": None,
        "per_angle": [1.25, None, None],
        "n": 3,
        "nested": [{"x": None}, [2.0, None]],
    }
