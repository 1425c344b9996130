"""Exceptions of lti-microbots.

Bad input raises :class:`InputError` (a :class:`ValueError`), whose message
names the key, the value and the rule, scipy style::

    radius[1] = -0.0004 m: must be > 0

A computation that fails part-way (robots touching, a singular
transformation) raises :class:`ComputationError`, which carries whatever
partial result was computed up to that point.
"""

from __future__ import annotations

import os
from typing import TYPE_CHECKING

if TYPE_CHECKING:  # numpy is imported where it is used: --help needs no numpy
    import numpy as np

__all__ = ["PathText", "InputError", "ComputationError", "ContactError", "format_value",
           "describe_times"]


class PathText(str):
    """A path exactly as the user typed it (``''``, ``a//b``): a :class:`str` that is
    also :class:`os.PathLike`, so :func:`format_value` shows it whole.

    Examples
    --------
    >>> from lti_microbots.base.errors import PathText, format_value
    >>> format_value(PathText("")), format_value(PathText("a//b.toml"))
    ("''", "'a//b.toml'")
    """

    __slots__ = ()

    def __fspath__(self) -> str:
        return str.__str__(self)


def format_value(value) -> str:
    """Render a value for an error message (short, repr-like, never huge).

    Parameters
    ----------
    value : object
        The offending value; floats are shown with 6 significant digits, a
        path (:class:`os.PathLike`) in full: a user must be able to find the file.

    Returns
    -------
    str
        Its text, cut to 80 characters (``...`` marks a cut); a path is cut only
        past 4096 characters (Linux's ``PATH_MAX``).

    Examples
    --------
    >>> from lti_microbots.base.errors import format_value
    >>> format_value(0.000123456789), format_value("abc")
    ('0.000123457', "'abc'")
    """
    limit = 80
    if isinstance(value, float):
        text = f"{value:.6g}"
    elif isinstance(value, os.PathLike):
        text, limit = repr(str(os.fspath(value))), 4096
    else:
        try:
            text = repr(value)
        except RecursionError:  # a value nested past the interpreter's limit
            text = f"<{type(value).__name__} nested too deep to show>"
    if len(text) > limit:
        text = text[:limit - 3] + "..."
    return text


class InputError(ValueError):
    """Bad input: ``key = value [unit]: rule``.

    Parameters
    ----------
    key : str
        Dotted name of the offending entry (``"design.radius[1]"``).
    value : object
        The value that was given.
    rule : str
        What the value must satisfy (``"must be > 0"``).
    unit : str, optional
        Unit printed after the value.
    """

    def __init__(self, key: str, value, rule: str, unit: str = ""):
        self.key = key
        self.value = value
        self.rule = rule
        self.unit = unit
        shown = format_value(value) + (f" {unit}" if unit else "")
        super().__init__(f"{key} = {shown}: {rule}")

    def rekeyed(self, key: str) -> InputError:
        """The same error under another key (the command line names its flag).

        Parameters
        ----------
        key : str
            The new key.

        Returns
        -------
        InputError
            A new error with the same value, rule and unit.
        """
        return InputError(key, self.value, self.rule, self.unit)


class ComputationError(RuntimeError):
    """A computation that could not go on; ``partial`` keeps what was computed.

    Parameters
    ----------
    message : str
        What failed and why.
    partial : object, optional
        The part of the result computed before the failure (None if nothing).
    """

    def __init__(self, message: str, partial=None):
        super().__init__(message)
        self.partial = partial


class ContactError(ComputationError):
    """The robots touched: ``time`` [s] and ``gap`` [m] say when and where.

    Parameters
    ----------
    message : str
        What touched, and the advice.
    time : float
        Time of contact [s].
    gap : float
        Gap p1 - p2 at that time [m] (the contact distance r1 + r2).
    partial : object, optional
        The simulation up to the contact.
    """

    def __init__(self, message: str, *, time: float, gap: float, partial=None):
        super().__init__(message, partial)
        self.time = time
        self.gap = gap


def describe_times(t: np.ndarray, mask: np.ndarray, limit: int = 4) -> str:
    """Human list of the time intervals [s] where ``mask`` holds.

    Parameters
    ----------
    t : array_like, shape (N,)
        Sample times [s], increasing.
    mask : array_like of bool, shape (N,)
        Where the condition holds.
    limit : int, optional
        Intervals listed before the rest is counted ("and 2 more intervals").

    Returns
    -------
    str
        ``"never"`` when ``mask`` holds nowhere, else the runs of consecutive
        samples, one time per isolated sample.

    Examples
    --------
    >>> import numpy as np
    >>> from lti_microbots.base.errors import describe_times
    >>> t = np.linspace(0.0, 1.0, 11)
    >>> describe_times(t, (t < 0.25) | (t == 0.5))
    't = 0 to 0.2 s, t = 0.5 s'
    >>> describe_times(t, t > 2.0)
    'never'
    """
    import numpy as np

    t = np.asarray(t, float)
    mask = np.asarray(mask, bool)
    if not mask.any():
        return "never"
    idx = np.flatnonzero(mask)
    breaks = np.flatnonzero(np.diff(idx) > 1)
    starts = np.concatenate(([idx[0]], idx[breaks + 1]))
    ends = np.concatenate((idx[breaks], [idx[-1]]))
    parts = []
    for s, e in zip(starts[:limit], ends[:limit], strict=False):
        parts.append(f"t = {t[s]:.4g} s" if s == e else f"t = {t[s]:.4g} to {t[e]:.4g} s")
    if len(starts) > limit:
        parts.append(f"and {len(starts) - limit} more intervals")
    return ", ".join(parts)
