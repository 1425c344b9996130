"""Deprecation paths for public signatures that changed.

:func:`keyword_only_since` keeps an old positional call of a parameter that
became keyword-only working, with a :class:`DeprecationWarning` that names the
keyword (python-control's way of moving a signature: warn first, remove later).
Names that moved to another module are served by :mod:`~lti_microbots.base.lazy`.
"""

from __future__ import annotations

import functools
import inspect
import warnings

__all__ = ["keyword_only_since"]


def keyword_only_since(*names: str, change: str = ""):
    """Decorator: keyword-only parameters ``names`` still accepted by position, with a warning.

    Parameters
    ----------
    *names : str
        The keyword-only parameters, in the order they used to take by position
        after the positional ones.
    change : str, optional
        Where the change was made (a release or commit), shown in the warning.

    Returns
    -------
    callable
        The decorator. The wrapped function keeps its signature
        (:func:`inspect.signature` shows the keyword-only form).

    Examples
    --------
    >>> import warnings
    >>> from lti_microbots.base.deprecation import keyword_only_since
    >>> @keyword_only_since("h")
    ... def f(x, *, h):
    ...     return x + h
    >>> with warnings.catch_warnings(record=True) as w:
    ...     warnings.simplefilter("always")
    ...     print(f(1, 2), f(1, h=2), len(w))
    3 3 1
    """
    def wrap(fn):
        params = inspect.signature(fn).parameters
        n_positional = sum(p.kind in (p.POSITIONAL_ONLY, p.POSITIONAL_OR_KEYWORD)
                           for p in params.values())
        missing = [n for n in names if n not in params or params[n].kind is not p_kw]
        if missing:
            raise TypeError(f"keyword_only_since: {missing} are not keyword-only "
                            f"parameters of {fn.__qualname__}")

        @functools.wraps(fn)
        def inner(*given, **keywords):
            extra = given[n_positional:]
            if extra:
                if len(extra) > len(names):
                    raise TypeError(f"{fn.__name__}() takes from {n_positional} to "
                                    f"{n_positional + len(names)} positional arguments but "
                                    f"{len(given)} were given")
                moved = names[:len(extra)]
                for name, value in zip(moved, extra, strict=True):
                    if name in keywords:
                        raise TypeError(f"{fn.__name__}() got multiple values for argument "
                                        f"'{name}'")
                    keywords[name] = value
                since = f" (since {change})" if change else ""
                use = ", ".join(f"{n}=..." for n in moved)
                warnings.warn(f"{fn.__name__}: passing {', '.join(moved)} by position is "
                              f"deprecated{since} and will stop working: "
                              f"{'they are' if len(moved) > 1 else 'it is'} keyword-only; "
                              f"use {fn.__name__}(..., {use})", DeprecationWarning,
                              stacklevel=2)
            return fn(*given[:n_positional], **keywords)

        return inner

    p_kw = inspect.Parameter.KEYWORD_ONLY
    return wrap
