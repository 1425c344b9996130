"""base.jsonable.json_safe: numpy values to Python, inf and NaN to None (numpy not imported there).

The independent route is the spelled-out conversion the function replaced
(isinstance on numpy's types); json.dumps(allow_nan=False) must accept the result.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from lti_microbots.base.jsonable import finite_or_none, json_safe


def _by_types(v):
    """The conversion by numpy's types (what json_safe did before it stopped importing numpy)."""
    if isinstance(v, dict):
        return {k: _by_types(x) for k, x in v.items()}
    if isinstance(v, np.ndarray):
        return _by_types(v.tolist())
    if isinstance(v, (list, tuple)):
        return [_by_types(x) for x in v]
    if isinstance(v, (bool, np.bool_)):
        return bool(v)
    if isinstance(v, (float, np.floating)):
        return float(v) if np.isfinite(v) else None
    if isinstance(v, np.integer):
        return int(v)
    return v


VALUES = [np.float32(1.5), np.float16(-2.0), np.float64(np.nan), np.float64(-np.inf),
          np.int64(3), np.uint8(7), np.bool_(True), np.bool_(False), np.array(2.0),
          np.array([[1.0, np.nan], [np.inf, 2.0]]), np.arange(3, dtype=np.uint16),
          {"a": (1, np.int8(2)), "b": [np.float32(np.inf)]}, "x", None, True, 3, 2.5,
          float("inf"), float("nan")]


@pytest.mark.parametrize("value", VALUES, ids=[repr(v)[:40] for v in VALUES])
def test_json_safe_equals_the_conversion_by_numpy_types(value):
    got = json_safe(value)
    want = _by_types(value)
    assert json.dumps(got, allow_nan=False) == json.dumps(want, allow_nan=False)
    assert type(got) is type(want)


def test_json_safe_of_a_numpy_string_is_a_string():
    got = json_safe(np.str_("s"))
    assert got == "s" and isinstance(got, str)


def test_finite_or_none():
    assert finite_or_none(np.float64(2.5)) == 2.5
    assert finite_or_none(np.inf) is None and finite_or_none(None) is None
    assert finite_or_none(math.nan) is None
