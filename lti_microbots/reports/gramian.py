"""JSON and sentences of Gramians: resolved eigenvalues, condition numbers, cross-checks, verdicts.

A :class:`~lti_microbots.ltv.gramians.GramianResult` states its own resolution
(error bound per eigenvalue); these functions write it without ever showing
a negative eigenvalue, an infinity or a NaN (``null`` where not resolved),
compare cross-check runs within their error bounds, and say in one sentence
what the Gramian proves.
"""

from __future__ import annotations

import numpy as np

from ..base.jsonable import finite_or_none

__all__ = [
    "gramian_json",
    "sliding_json",
    "cross_check_json",
    "cross_check_agreement",
    "gramian_verdict",
    "sliding_range",
]


def cross_check_agreement(main: dict, runs: list[dict]) -> list[str]:
    """Runs whose eigenvalue intervals do not overlap those of ``main`` (empty: all agree).

    Each eigenvalue is the interval ``[lambda - Delta, lambda + Delta]``
    (``[0, lambda + Delta]`` when not resolved) of :func:`gramian_json`; two
    figures agree when every pair of intervals overlaps.

    Parameters
    ----------
    main : dict
        :func:`gramian_json` of the main Gramian.
    runs : list of dict
        :func:`cross_check_json` of the other runs.

    Returns
    -------
    list of str
        One description per disagreeing run (method, rtol, which eigenvalues).
    """
    def intervals(d):
        v = np.asarray(d["eigenvalues_computed"], float)
        e = np.asarray(d["eigenvalue_error"], float)
        ok = np.asarray(d["resolved"], bool)
        return np.where(ok, v - e, 0.0), v + e

    lo0, hi0 = intervals(main)
    bad = []
    for r in runs:
        lo, hi = intervals(r)
        clash = (lo > hi0) | (hi < lo0)
        if clash.any():
            bad.append(f"{r.get('method')} rtol {r.get('rtol', 0):.0e} (eigenvalue(s) "
                       + ", ".join(str(i + 1) for i in np.flatnonzero(clash)) + ")")
    return bad


def cross_check_json(runs) -> list[dict]:
    """JSON of :func:`~lti_microbots.studies.controllability.gramian_cross_check` runs.

    Parameters
    ----------
    runs : sequence of CrossCheckRun
        The runs (method, rtol, Gramian).

    Returns
    -------
    list of dict
        Per run the keys of :func:`gramian_json`, with ``rtol`` the run's and
        ``method`` added.
    """
    return [dict(gramian_json(r.gramian), method=r.method, rtol=r.rtol) for r in runs]


def gramian_json(g) -> dict:
    """JSON of a :class:`~lti_microbots.ltv.gramians.GramianResult`: never negative, never inf.

    ``eigenvalues`` ascending, ``null`` where not resolved; ``eigenvalues_computed``
    (the raw squared singular values, all >= 0), ``eigenvalue_error`` (bounds),
    ``eigenvalue_upper_bounds``, ``resolved``, ``eigenvalue_digits``, ``digits``,
    ``condition_number`` (``null`` unless every eigenvalue is resolved),
    ``condition_at_least``, ``condition`` (the text), ``kind``, ``rtol``.

    Parameters
    ----------
    g : GramianResult
        The Gramian (any state scaling).

    Returns
    -------
    dict
        JSON-safe, also ``t0``, ``t1`` [s].
    """
    return {
        "t0": float(g.t0),
        "t1": float(g.t1),
        "eigenvalues": g.resolved_eigenvalues,
        "eigenvalues_computed": [float(v) for v in g.eigenvalues],
        "eigenvalue_error": [float(v) for v in g.eigenvalue_error],
        "eigenvalue_upper_bounds": [float(v) for v in g.eigenvalue_upper_bounds],
        "resolved": [bool(v) for v in g.resolved],
        "eigenvalue_digits": [float(v) for v in g.eigenvalue_digits],
        "digits": float(g.digits),
        "condition_number": finite_or_none(g.condition_number),
        "condition_at_least": float(g.condition_at_least),
        "condition": g.condition_text(),
        "kind": g.kind,
        "rtol": float(g.rtol),
    }




def sliding_json(sl) -> dict:
    """JSON of a sliding-window Gramian result.

    Parameters
    ----------
    sl : SlidingGramianResult
        The windows.

    Returns
    -------
    dict
        ``t`` (window starts [s]), ``eigenvalues`` (``null`` where not
        resolved), ``condition_number``, ``condition_at_least``, ``digits``
        per window and ``all_resolved``.
    """
    return {
        "t": [float(w.t0) for w in sl.windows],
        "eigenvalues": [w.resolved_eigenvalues for w in sl.windows],
        "condition_number": [finite_or_none(w.condition_number) for w in sl.windows],
        "condition_at_least": [float(w.condition_at_least) for w in sl.windows],
        "digits": [float(w.digits) for w in sl.windows],
        "all_resolved": bool(np.all(sl.resolved)),
    }


def gramian_verdict(g, *, what: str = "(8)") -> str:
    """One sentence on controllability from the Gramian's own resolution figure.

    Parameters
    ----------
    g : GramianResult
        The whole-horizon Gramian.
    what : str
        The system named in the sentence.

    Returns
    -------
    str
        Controllable when every eigenvalue is resolved; otherwise how many are
        not, and that the computation cannot decide.
    """
    k = int(np.sum(~np.asarray(g.resolved)))
    if k == 0:
        return (f"{what} is controllable on [{g.t0:.4g}, {g.t1:.4g}] s: every eigenvalue of the "
                f"Gramian is resolved (the smallest to {g.eigenvalue_digits[0]:.1f} digits, the "
                f"largest to {g.digits:.1f}), condition number {g.condition_number:.3g}")
    return (f"{k} of the {len(g.resolved)} eigenvalues of the Gramian of {what} on "
            f"[{g.t0:.4g}, {g.t1:.4g}] s are not resolved (smallest < "
            f"{g.eigenvalue_upper_bounds[0]:.3g}; rtol {g.rtol:.0e} resolves {g.digits:.1f} "
            f"digits of the largest, {g.eigenvalues[-1]:.4g}): the condition number is "
            f"{g.condition_text()}, and this computation cannot tell controllable from not")


def sliding_range(sl) -> str:
    """Condition numbers over the windows, or how many are not resolved.

    Parameters
    ----------
    sl : SlidingGramianResult
        From :func:`~lti_microbots.ltv.gramians.sliding_gramian` (its windows'
        condition numbers).

    Returns
    -------
    str
        ``lo to hi`` where resolved, and how many windows are not (with a lower bound).
    """
    cond = np.array([np.nan if w.condition_number is None else w.condition_number
                     for w in sl.windows])
    ok = np.isfinite(cond)
    if ok.all():
        return f"{np.min(cond):.3g} to {np.max(cond):.3g}"
    least = min(w.condition_at_least for w in sl.windows if w.condition_number is None)
    part = f"{np.min(cond[ok]):.3g} to {np.max(cond[ok]):.3g} where resolved; " if ok.any() else ""
    return part + f"{int((~ok).sum())} of {cond.size} windows not resolved (at least {least:.2g})"
