"""The package's own warning classes, so that scripts and notebooks can see and filter them.

Every warning the library issues goes through :func:`warnings.warn` with one
of these categories (all subclasses of :class:`LtiMicrobotsWarning`, itself a
:class:`UserWarning`)::

    import warnings
    from lti_microbots import ConvergenceWarning
    warnings.simplefilter("error", ConvergenceWarning)   # make a run that misses fail

The command line collects them and prints each once on stderr
(``lti-microbots: warning: ...``).
"""

from __future__ import annotations

import warnings as _warnings

__all__ = ["LtiMicrobotsWarning", "ConvergenceWarning", "AccuracyWarning",
           "ObservabilityWarning", "warn"]


class LtiMicrobotsWarning(UserWarning):
    """Base class of every warning issued by lti-microbots."""


class ConvergenceWarning(LtiMicrobotsWarning):
    """A closed-loop run that did not converge (its verdict is not ``converged``)."""


class AccuracyWarning(LtiMicrobotsWarning):
    """A result computed, but less accurately than asked (e.g. a steering input's miss)."""


class ObservabilityWarning(LtiMicrobotsWarning):
    """A state or an estimator that the measurements do not resolve (or a filter inconsistent)."""


def warn(message: str, category: type = LtiMicrobotsWarning, stacklevel: int = 2) -> None:
    """Issue ``message`` as a warning of ``category`` (a :class:`LtiMicrobotsWarning`).

    Parameters
    ----------
    message : str
        The text (one line; units included).
    category : type, optional
        A subclass of :class:`LtiMicrobotsWarning` (default the base class).
    stacklevel : int, optional
        As in :func:`warnings.warn`, counted from the caller of this function.
    """
    if not (isinstance(category, type) and issubclass(category, LtiMicrobotsWarning)):
        raise TypeError(f"category {category!r} is not an LtiMicrobotsWarning")
    _warnings.warn(message, category, stacklevel=stacklevel + 1)
