"""One verdict vocabulary for every closed-loop run: pure functions of what a run reached.

The verdict of a run is one of :data:`VERDICTS`, decided in this order:

``contact``
    the robots touched (the run stopped there);
``estimator diverged``
    the estimate stopped being finite, or had the robots crossed (the run
    stopped there);
``diverged``
    the true state stopped being finite, or the run reached its horizon with a
    final position error ``max_i |p_i - p_ri|`` larger than
    :data:`DIVERGED_FACTOR` x max(initial position error, 1 mm): the error
    grew at least tenfold instead of shrinking (measured: the README's
    backstepping-behind-EKF run ends 794 mm off from 2.5 mm, a replayed
    Monte Carlo failure 1073 mm; every non-converged run that stays in
    reach ends below 10 mm);
``not converged``
    the run reached its horizon but misses :data:`CONVERGED_RULE`;
``converged``
    :data:`CONVERGED_RULE`: completed (no contact, finite state) and
    ``max_i |p_i - p_ri| <= 1 mm`` at the last sample.

Exit statuses of the command line (:func:`exit_code`, docs/contract.md
section 3): 0 ``converged``; 3 ``not converged`` and ``diverged`` (a run that
ran to its end, or whose plant state blew up, without converging); 1
``contact`` and ``estimator diverged`` (the run could not go on).
"""

from __future__ import annotations

import math

import numpy as np

from ..base.jsonable import finite_or_none
from ..base.warnings import ConvergenceWarning, warn
from .statistics import error_statistics

__all__ = [
    "CONVERGED", "NOT_CONVERGED", "CONTACT", "DIVERGED", "ESTIMATOR_DIVERGED", "VERDICTS",
    "CONVERGED_BOUND", "CONVERGED_RULE", "DIVERGED_FACTOR", "DIVERGED_RULE", "EXIT_CODES",
    "verdict", "batch_verdicts", "exit_code", "result_verdict", "verdict_line", "warn_verdict",
    "summary_keys",
]

CONVERGED = "converged"
NOT_CONVERGED = "not converged"
CONTACT = "contact"
DIVERGED = "diverged"
ESTIMATOR_DIVERGED = "estimator diverged"
#: Every verdict, best first.
VERDICTS = (CONVERGED, NOT_CONVERGED, DIVERGED, ESTIMATOR_DIVERGED, CONTACT)

#: Final position error bound of ``converged`` [m].
CONVERGED_BOUND = 1e-3
CONVERGED_RULE = "completed and max_i |p_i - p_ri| <= 1 mm at the last sample"
#: Growth factor of the position error past which a finite run is ``diverged``.
DIVERGED_FACTOR = 10.0
DIVERGED_RULE = ("the state stopped being finite, or the final max_i |p_i - p_ri| exceeds "
                 "10 x max(initial max_i |p_i - p_ri|, 1 mm)")

#: Exit status of the command line per verdict.
EXIT_CODES = {CONVERGED: 0, NOT_CONVERGED: 3, DIVERGED: 3, ESTIMATOR_DIVERGED: 1, CONTACT: 1}


def verdict(*, completed: bool, contact: bool = False, finite: bool = True,
            estimator: str = "ok", final_error: float = math.nan,
            initial_error: float = 0.0, bound: float = CONVERGED_BOUND) -> str:
    """The verdict of one run (module docstring), from what it reached.

    Parameters
    ----------
    completed : bool
        The run reached its horizon (no contact, finite state and estimate).
    contact : bool, optional
        The robots touched.
    finite : bool, optional
        The true state stayed finite.
    estimator : str, optional
        ``"ok"`` (or ``"none"``) or ``"diverged"`` (the estimate stopped being
        finite or had the robots crossed).
    final_error : float, optional
        ``max_i |p_i - p_ri|`` at the last sample [m] (NaN: unknown).
    initial_error : float, optional
        ``max_i |p_i - p_ri|`` at the first sample [m] (sets the divergence bound).
    bound : float, optional
        Convergence bound on ``final_error`` [m] (default :data:`CONVERGED_BOUND`).

    Returns
    -------
    str
        One of :data:`VERDICTS`.

    Examples
    --------
    >>> from lti_microbots.engine.verdicts import verdict
    >>> verdict(completed=True, final_error=2e-4)
    'converged'
    >>> verdict(completed=True, final_error=4e-3, initial_error=2e-3)
    'not converged'
    >>> verdict(completed=True, final_error=0.79, initial_error=2.5e-3)
    'diverged'
    >>> verdict(completed=False, contact=True)
    'contact'
    """
    if contact:
        return CONTACT
    if estimator == "diverged":
        return ESTIMATOR_DIVERGED
    final_error = float(final_error)
    if not finite or (completed and not math.isfinite(final_error)):
        return DIVERGED
    if not completed:  # stopped early for no other known reason: the state blew up
        return DIVERGED
    initial = float(initial_error) if math.isfinite(float(initial_error)) else 0.0
    if final_error > DIVERGED_FACTOR * max(initial, CONVERGED_BOUND):
        return DIVERGED
    return CONVERGED if final_error <= bound else NOT_CONVERGED


def batch_verdicts(completed, contact, finite, estimator_diverged, final_error,
             initial_error=0.0, bound: float = CONVERGED_BOUND) -> np.ndarray:
    """:func:`verdict` for a batch of R runs (arrays of length R, or scalars broadcast).

    Parameters
    ----------
    completed, contact, finite, estimator_diverged : array_like of bool (R,)
        Per run, as in :func:`verdict` (``estimator_diverged`` True for ``"diverged"``).
    final_error : array_like (R,)
        Final ``max_i |p_i - p_ri|`` [m].
    initial_error : array_like (R,), optional
        Initial ``max_i |p_i - p_ri|`` [m].
    bound : float, optional
        Convergence bound [m].

    Returns
    -------
    numpy.ndarray of str (R,)
        The verdicts.
    """
    arrays = np.broadcast_arrays(np.asarray(completed, bool), np.asarray(contact, bool),
                                 np.asarray(finite, bool), np.asarray(estimator_diverged, bool),
                                 np.asarray(final_error, float), np.asarray(initial_error, float))
    out = [verdict(completed=bool(c), contact=bool(k), finite=bool(f),
                   estimator="diverged" if e else "ok", final_error=float(fe),
                   initial_error=float(ie), bound=bound)
           for c, k, f, e, fe, ie in zip(*(a.reshape(-1) for a in arrays), strict=True)]
    return np.array(out, dtype=object).reshape(arrays[0].shape)


def exit_code(v: str) -> int:
    """Exit status of the command line for verdict ``v`` (:data:`EXIT_CODES`).

    Parameters
    ----------
    v : str
        One of :data:`VERDICTS`.

    Returns
    -------
    int
        0 converged, 3 not converged or diverged, 1 contact or estimator diverged.
    """
    return EXIT_CODES[v]


def result_verdict(result, bound: float = CONVERGED_BOUND) -> str:
    """The verdict of a run object with ``t, x, x_ref, completed, message, contact_time``.

    Parameters
    ----------
    result : SimulationResult
        The run (any object with those attributes).
    bound : float, optional
        Convergence bound [m].

    Returns
    -------
    str
        One of :data:`VERDICTS`.
    """
    t = np.asarray(result.t)
    if not t.size:
        return DIVERGED if not result.completed else NOT_CONVERGED
    n = np.shape(result.x)[1] // 2
    err = np.asarray(result.x)[:, :n] - np.asarray(result.x_ref)[:, :n]
    message = str(getattr(result, "message", ""))
    contact = getattr(result, "contact_time", None) is not None
    return verdict(completed=bool(result.completed), contact=contact,
                   finite=bool(np.all(np.isfinite(result.x))),
                   estimator="diverged" if "estimator diverged" in message else "ok",
                   final_error=float(np.max(np.abs(err[-1]))),
                   initial_error=float(np.max(np.abs(err[0]))), bound=bound)


def verdict_line(v: str, *, final_error: float | None = None, detail: str = "") -> str:
    """The first line of a run's text output: ``verdict: <v> (<why>)``.

    Parameters
    ----------
    v : str
        The verdict.
    final_error : float, optional
        Final ``max_i |p_i - p_ri|`` [m], shown in mm.
    detail : str, optional
        More (the stop message of a run that stopped early).

    Returns
    -------
    str
        One line, no newline.
    """
    parts = []
    if final_error is not None and math.isfinite(final_error):
        parts.append(f"final max |p_i - p_ri| = {final_error * 1e3:.4g} mm"
                     + (" <= 1 mm" if v == CONVERGED else ""))
    if detail:
        parts.append(detail)
    return f"verdict: {v}" + (f" ({'; '.join(parts)})" if parts else "")


def warn_verdict(result, *, stacklevel: int = 3) -> str:
    """Issue a :class:`~lti_microbots.base.warnings.ConvergenceWarning` unless ``result`` converged.

    Parameters
    ----------
    result : SimulationResult
        The run.
    stacklevel : int, optional
        As in :func:`warnings.warn` (default: the caller of the caller).

    Returns
    -------
    str
        The verdict.
    """
    v = result_verdict(result)
    if v != CONVERGED:
        t = np.asarray(result.t)
        n = np.shape(result.x)[1] // 2
        err = (float(np.max(np.abs(np.asarray(result.x)[-1, :n]
                                   - np.asarray(result.x_ref)[-1, :n]))) if t.size else math.nan)
        detail = "" if result.completed else str(result.message).split(";")[0]
        warn(f"closed loop: {verdict_line(v, final_error=err, detail=detail)[9:]}"
             + (f" ({CONVERGED_RULE} fails)" if v == NOT_CONVERGED else ""),
             ConvergenceWarning, stacklevel=stacklevel)
    return v


def summary_keys(result) -> dict:
    """The verdict keys of a run's ``summary()``: ``verdict``, ``converged``,
    ``final_position_error`` [m], ``tracking_bias`` and ``tracking_rms`` [m, m, m/s, m/s].

    Parameters
    ----------
    result : SimulationResult
        The run (``t``, ``x``, ``x_ref``, ``stats_window``, ``completed``, ``message``).

    Returns
    -------
    dict
        JSON-safe (non-finite numbers as None).
    """
    v = result_verdict(result)
    t = np.asarray(result.t)
    err = np.asarray(result.x) - np.asarray(result.x_ref)
    fe = float(np.max(np.abs(err[-1, :err.shape[1] // 2]))) if t.size else math.nan

    def listed(a):
        return [finite_or_none(x) for x in a]

    return {"verdict": v, "converged": v == CONVERGED,
            "final_position_error": finite_or_none(fe),
            "tracking_bias": listed(error_statistics(t, err, result.stats_window, "mean")),
            "tracking_rms": listed(error_statistics(t, err, result.stats_window, "rms"))}
