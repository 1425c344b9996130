"""Statistics of a run's errors over its statistics window: std, bias, RMS (written once).

:func:`stats_mask` is the one statistics window of the package (both ends
included, 1e-12 s of slack), :func:`error_statistics` the population std
(ddof = 0), the mean (the bias the std hides) or the RMS over it.
"""

from __future__ import annotations

import numpy as np

from ..base.docstrings import Fragments
from ..base.errors import InputError

__all__ = ["stats_mask", "error_statistics"]

#: Docstring fragments of the statistics over a window (here and in engine.results).
DOCS = Fragments(samples="""
    t : array_like (M,)
        Sample times [s].
    error : array_like (M, k)
        Errors at the samples (any units).
    window : tuple of 2 floats
        Statistics window [s] (inclusive, to 1e-12 s).""")


def stats_mask(t, window) -> np.ndarray:
    """The samples of ``t`` inside the statistics window (both ends included, 1e-12 s slack).

    Parameters
    ----------
    t : array_like (M,)
        Sample times [s].
    window : tuple of 2 floats
        The window [s].

    Returns
    -------
    numpy.ndarray of bool (M,)
        ``window[0] <= t_k <= window[1]``.
    """
    t = np.asarray(t, float)
    lo, hi = window
    return (t >= lo - 1e-12) & (t <= hi + 1e-12)


@DOCS
def error_statistics(t, error, window, statistic: str = "std") -> np.ndarray:
    """Population std, mean (bias) or RMS of ``error`` over the samples with t in ``window``.

    Parameters
    ----------
    %(samples)s
    statistic : {"std", "mean", "rms"}, optional
        The population std (ddof = 0, default), the mean or the root mean square.

    Returns
    -------
    numpy.ndarray (k,)
        Per column, in the units of ``error``; NaN when no sample falls in the window.

    Raises
    ------
    InputError
        An unknown statistic.
    """
    if statistic not in ("std", "mean", "rms"):
        raise InputError("statistic", statistic, "must be 'std', 'mean' or 'rms'")
    sel = stats_mask(t, window)
    if not sel.any():
        return np.full(np.shape(error)[-1], np.nan)
    e = np.asarray(error)[sel]
    if statistic == "mean":
        return np.mean(e, axis=0)
    if statistic == "rms":
        return np.sqrt(np.mean(e**2, axis=0))
    return np.std(e, axis=0, ddof=0)
