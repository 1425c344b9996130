"""Values made safe for ``json.dumps(allow_nan=False)`` (a core helper).

Every JSON the package writes goes through :func:`json_safe`: numpy scalars
and arrays become Python numbers and lists, inf and NaN become ``null``.
Engine modules (atlas, comparison) and the reports import it from here;
:mod:`lti_microbots.reports.markdown` re-exports it.
"""

from __future__ import annotations

import math

__all__ = ["json_safe", "finite_or_none"]


def json_safe(v):
    """``v`` for ``json.dumps(allow_nan=False)``: numpy scalars to Python, inf and NaN to None.

    Parameters
    ----------
    v : object
        A value, or dicts, lists, tuples and numpy arrays of values (recursively).

    Returns
    -------
    object
        The same structure with Python numbers (tuples and arrays become lists).

    Examples
    --------
    >>> import numpy as np
    >>> from lti_microbots.base.jsonable import json_safe
    >>> json_safe({"x": np.array([1.0, np.inf]), "n": np.int64(3)})
    {'x': [1.0, None], 'n': 3}
    """
    if isinstance(v, dict):
        return {k: json_safe(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [json_safe(x) for x in v]
    if hasattr(v, "tolist") and hasattr(v, "dtype"):  # a numpy array or scalar: Python
        return json_safe(v.tolist())                    # lists and numbers (numpy not imported
    if isinstance(v, float):                            # here: --help needs none)
        return v if math.isfinite(v) else None
    return v

def finite_or_none(x) -> float | None:
    """``x`` as a Python float, or None when it is None, infinite or NaN.

    Parameters
    ----------
    x : float, numpy scalar or None
        A value (any units).

    Returns
    -------
    float or None
        ``float(x)`` (same units) when finite, else None.

    Examples
    --------
    >>> import numpy as np
    >>> from lti_microbots.base.jsonable import finite_or_none
    >>> finite_or_none(np.float64(2.5)), finite_or_none(np.inf), finite_or_none(None)
    (2.5, None, None)
    """
    if x is None:
        return None
    x = float(x)
    return x if math.isfinite(x) else None
