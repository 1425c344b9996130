"""What a finite-horizon Gramian result holds: the factored Gramian, its spectrum and resolution.

:class:`GramianResult` (one horizon) and :class:`SlidingGramianResult` (sliding
windows) are what :func:`lti_microbots.ltv.gramians.controllability_gramian`,
:func:`~lti_microbots.ltv.gramians.observability_gramian` and
:func:`~lti_microbots.ltv.gramians.sliding_gramian` return; the module
docstring of :mod:`lti_microbots.ltv.gramians` defines the error bounds
``Delta_i``, the digits and when an eigenvalue is *resolved*
(``Delta_i <= RESOLVED_FRACTION * lambda_i``). :class:`SingularGramianError`
carries a Gramian that is singular or not resolved.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..base.errors import ComputationError

__all__ = [
    "GramianResult",
    "SlidingGramianResult",
    "SingularGramianError",
    "RESOLVED_FRACTION",
    "format_condition",
]

#: An eigenvalue is resolved when its error bound is at most this fraction of it (one digit).
RESOLVED_FRACTION = 0.1


def _frozen(arr) -> np.ndarray:
    arr = np.array(arr, dtype=float)
    arr.setflags(write=False)
    return arr


def format_condition(condition, at_least) -> str:
    """``"3.1e+05"`` for a resolved condition number, else ``"not resolved (at least X)"``.

    Parameters
    ----------
    condition : float or None
        The condition number of a Gramian (None or inf when not resolved).
    at_least : float
        Its lower bound, from the resolved eigenvalues.

    Returns
    -------
    str
        The text for a report.
    """
    if condition is not None and math.isfinite(condition):
        return f"{condition:.3g}"
    return f"not resolved (at least {at_least:.2g})"


# ----------------------------------------------------------------------------
# Results
# ----------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class GramianResult:
    """A finite-horizon Gramian ``W = L L^T``, its spectrum and how well it is resolved.

    Attributes
    ----------
    t0, t1 : float
        Horizon [s].
    W : numpy.ndarray, shape (n, n)
        The Gramian (scaled coordinates if ``scaling`` is set), symmetric
        positive semidefinite by construction.
    eigenvalues : numpy.ndarray, shape (n,)
        Eigenvalues of ``W``, ascending, ``>= 0`` (squared singular values of
        the factor). Unresolved ones are the computed values, not to be
        read as numbers: see ``resolved``.
    condition_number : float or None
        ``eigenvalues[-1] / eigenvalues[0]`` when every eigenvalue is
        resolved, else ``None`` (never ``inf``).
    kind : str
        ``"reachability"``, ``"controllability"``, ``"observability"`` or
        ``"reconstructibility"`` (see the module docstring).
    scaling : numpy.ndarray or None
        State scales ``s`` used.
    factor : numpy.ndarray, shape (n, n)
        Triangular-orthogonal square root ``F = U diag(sqrt(eigenvalues))``
        (ascending order), ``W = F F^T``.
    eigenvalue_error : numpy.ndarray, shape (n,)
        Bound ``Delta_i`` on the error of each eigenvalue (same units).
    resolved : numpy.ndarray of bool, shape (n,)
        ``Delta_i <= RESOLVED_FRACTION * eigenvalue_i``.
    eigenvalue_digits : numpy.ndarray, shape (n,)
        ``log10(eigenvalue_i / Delta_i)`` (``0`` when not positive).
    digits : float
        Digits the Gramian resolves: those of its largest eigenvalue.
    factor_error : float
        The floor ``delta`` on the 2-norm error of the factor ``L`` (the
        module docstring; the measured change against the check pass is in
        ``eigenvalue_error``).
    condition_at_least : float
        Lower bound of the condition number implied by the error bounds
        (equal to ``condition_number`` up to the bounds when resolved).
    rtol : float
        Relative tolerance of the integration.
    """

    t0: float
    t1: float
    W: np.ndarray
    eigenvalues: np.ndarray
    condition_number: float | None
    kind: str
    scaling: np.ndarray | None
    factor: np.ndarray
    eigenvalue_error: np.ndarray
    resolved: np.ndarray
    eigenvalue_digits: np.ndarray
    digits: float
    factor_error: float
    condition_at_least: float
    rtol: float

    @property
    def all_resolved(self) -> bool:
        """True when every eigenvalue is resolved (the Gramian is numerically definite)."""
        return bool(np.all(self.resolved))

    @property
    def resolved_eigenvalues(self) -> list:
        """Eigenvalues ascending, ``None`` for the unresolved ones (what JSON shows)."""
        return [float(v) if ok else None for v, ok in zip(self.eigenvalues, self.resolved,
                                                          strict=True)]

    @property
    def eigenvalue_upper_bounds(self) -> np.ndarray:
        """``eigenvalue_i + Delta_i``: what an unresolved eigenvalue is at most."""
        return self.eigenvalues + self.eigenvalue_error

    def condition_text(self) -> str:
        """Condition number as a number, or ``"not resolved (at least X)"``."""
        return format_condition(self.condition_number, self.condition_at_least)

    def eigenvalue_texts(self, fmt: str = ".4g") -> list[str]:
        """Each eigenvalue as a number, or ``"not resolved (< bound)"``."""
        return [format(v, fmt) if ok else f"not resolved (< {v + d:.2g})"
                for v, d, ok in zip(self.eigenvalues, self.eigenvalue_error, self.resolved,
                                    strict=True)]


@dataclass(frozen=True, eq=False)
class SlidingGramianResult:
    """Gramians over sliding windows ``[t, t + window]`` (each one a :class:`GramianResult`).

    Returned by :func:`~lti_microbots.ltv.gramians.sliding_gramian`.

    Attributes
    ----------
    t : numpy.ndarray, shape (N,)
        Window start times [s].
    window : float
        Window length [s].
    W : numpy.ndarray, shape (N, n, n)
        Gramian of each window.
    eigenvalues : numpy.ndarray, shape (N, n)
        Ascending eigenvalues of each ``W`` (``>= 0``).
    condition_numbers : numpy.ndarray, shape (N,)
        Resolved condition numbers, ``nan`` where not resolved.
    condition_at_least : numpy.ndarray, shape (N,)
        Lower bounds of the condition numbers.
    resolved : numpy.ndarray of bool, shape (N, n)
        Which eigenvalues are resolved.
    digits : numpy.ndarray, shape (N,)
        Digits resolved per window.
    kind : str
        ``"reachability"`` or ``"controllability"``.
    scaling : numpy.ndarray or None
        State scales used.
    windows : tuple of GramianResult
        The per-window results.
    passes : int
        Number of integration passes (two per window: main and check).
    """

    t: np.ndarray
    window: float
    W: np.ndarray
    eigenvalues: np.ndarray
    condition_numbers: np.ndarray
    condition_at_least: np.ndarray
    resolved: np.ndarray
    digits: np.ndarray
    kind: str
    scaling: np.ndarray | None
    windows: tuple
    passes: int


class SingularGramianError(ComputationError):
    """The Gramian is singular or not resolved; ``result`` (also ``partial``) holds it.

    Parameters
    ----------
    message : str
        What is singular or unresolved, and why.
    result : GramianResult
        The Gramian that was computed, with the resolution of each eigenvalue.
    """

    def __init__(self, message: str, result: GramianResult):
        super().__init__(message, partial=result)
        self.result = result

