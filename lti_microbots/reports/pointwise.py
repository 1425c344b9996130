"""The ``controllability`` answer without a Gramian: C1-C3, det Gamma and rank along f(t).

For identical robots (Lemma 1 plans no reference: the answer is "not
controllable, C2 fails") and when the Gramian cannot be computed (overflow),
``controllability`` still reports what Proposition 1's pointwise conditions
give (:func:`lti_microbots.ltv.controllability.pointwise_controllability`), with a
verdict that follows from them and says when they cannot decide.
"""

from __future__ import annotations

import numpy as np

from ..base.jsonable import finite_or_none
from ..ltv.controllability import PointwiseResult, pointwise_controllability
from ..scenario.load import Scenario

__all__ = ["pointwise_dict", "pointwise_text", "identical_robots_dict", "rank_line"]


def rank_line(rank, c3: bool) -> str:
    """``rank Gamma(t) at the N samples: lo to hi``, and where it drops between them (C3).

    Parameters
    ----------
    rank : array_like of int
        rank Gamma(t_k) at the samples.
    c3 : bool
        Whether C3 holds (det Gamma(t) != 0 on the whole horizon).

    Returns
    -------
    str
        One line.
    """
    rank = np.asarray(rank, int)
    text = f"rank Gamma(t) at the {rank.size} samples: {rank.min()} to {rank.max()}"
    if not c3 and rank.min() == rank.max():
        text += (" (full at every sample; it drops below full only at the isolated instants "
                 "where det Gamma = 0, between the samples: C3 above)")
    return text


def _pointwise_verdict(pw: PointwiseResult, gramian_error: str | None) -> tuple:
    """(controllable: bool or None, verdict text) from C1-C3 alone."""
    sat = pw.conditions.satisfied
    if not sat["C2"]:
        return False, ("not controllable: C2 fails (" + pw.conditions.reasons["C2"] + "; the "
                       "input moves both robots alike, so the gap f = p1 - p2 evolves "
                       "independently of u along any reference)")
    failing = [k for k in ("C1", "C2", "C3") if not sat[k]]
    text = ("C1-C3 hold on the grid: controllable by Proposition 1 (a sufficient condition)"
            if not failing else
            f"{', '.join(failing)} fail{'s' if len(failing) == 1 else ''}: Proposition 1's "
            "sufficient condition does not hold, and without the Gramian this run cannot "
            "tell controllable from not")
    if gramian_error:
        text += f"; the Gramian was not computed ({gramian_error})"
    return (True if not failing else None), text


def pointwise_dict(pw: PointwiseResult, *, name: str | None = None, warnings=(),
                   gramian_error: str | None = None) -> dict:
    """JSON object of ``controllability`` when there is no Gramian (identical robots, overflow).

    Parameters
    ----------
    pw : PointwiseResult
        From :func:`~lti_microbots.ltv.controllability.pointwise_controllability`.
    name : str, optional
        Scenario name.
    warnings : sequence of str
        The planner's warnings (or why there is no reference).
    gramian_error : str, optional
        Why the Gramian could not be computed.

    Returns
    -------
    dict
        The keys of :func:`controllability_dict` that do not need the Gramian
        (``t`` [s], ``det``, ``det_closed_form`` (SI), ``conditions``,
        ``reasons``, ``critical_gaps`` [m], ``rank``), ``gramian: null``,
        ``gramian_error``, ``controllable`` (true/false, or null when C1-C3
        cannot decide) and ``verdict``.
    """
    from ..base.json_units import CONTROLLABILITY_UNITS, units_for

    controllable, verdict = _pointwise_verdict(pw, gramian_error)
    gaps = pw.critical_gaps
    out = {
        "t": np.asarray(pw.t, float).tolist(),
        "det": [finite_or_none(v) for v in np.asarray(pw.det, float)],
        "det_closed_form": [finite_or_none(v) for v in np.asarray(pw.det_closed_form, float)],
        "conditions": {k: bool(v) for k, v in pw.conditions.satisfied.items()},
        "critical_gaps": [] if gaps == "all" else [float(g) for g in gaps],
        "critical_gaps_all": gaps == "all",
        "gramian": None,
        "gramian_error": gramian_error,
        "name": name,
        "reasons": dict(pw.conditions.reasons),
        "rank": [int(r) for r in pw.rank],
        "controllable": controllable,
        "verdict": verdict,
        "warnings": list(warnings),
    }
    out["units"] = units_for(out, CONTROLLABILITY_UNITS)
    return out


def pointwise_text(d: dict) -> str:
    """Readable form of :func:`pointwise_dict` (C1-C3, det Gamma, rank, verdict).

    Parameters
    ----------
    d : dict
        From :func:`pointwise_dict` (or its JSON read back: lists, not arrays).

    Returns
    -------
    str
        One item per line.
    """
    t = np.asarray(d["t"], float)
    lines = [f"scenario {d['name']}: Proposition 1 along f(t), {t.size} samples on "
             f"[0, {t[-1]:.6g}] s (no Gramian)"]
    for key in ("C1", "C2", "C3"):
        ok = d["conditions"][key]
        lines.append(f"  {key}: {'holds' if ok else 'FAILS'} - {d['reasons'][key]}")
    for label, k in (("Silverman-Meadows", "det"), ("(13)", "det_closed_form")):
        v = np.array([np.nan if x is None else abs(x) for x in d[k]])
        lines.append(f"max |det Gamma| {label} = {np.nanmax(v):.4g} (SI)" if np.isfinite(v).any()
                     else f"det Gamma {label}: not finite")
    lines.append(rank_line(d["rank"], bool(d["conditions"]["C3"])))
    lines.append("verdict: " + d["verdict"])
    if d["warnings"]:
        lines.append("warnings:")
        lines += [f"  - {w}" for w in d["warnings"]]
    text = "\n".join(lines) + "\n"
    if "accessibility" in d:
        from .nonlinear import nonlinear_text

        rank = np.asarray(d["rank"], int)
        text += nonlinear_text(d["accessibility"], d["invariants"], linear=(
            f"rank Gamma(t) {rank.min()} to {rank.max()} at the {rank.size} samples; "
            + d["verdict"]), linear_controllable=d["controllable"])
    return text


def identical_robots_dict(scenario: Scenario, points: int) -> dict:
    """The ``controllability`` answer for identical robots: no reference (Lemma 1), C2 fails.

    Parameters
    ----------
    scenario : Scenario
        A scenario whose robots are identical (chi3 = chi4 = 0).
    points : int
        Number of samples on ``[0, duration]`` (>= 2).

    Returns
    -------
    dict
        :func:`pointwise_dict` along the gap f(t) of ``[gap]``, with a warning
        saying why there is no reference.
    """
    from .nonlinear import add_nonlinear_keys

    T = scenario.simulation.duration
    t = np.linspace(0.0, T, points)
    pw = pointwise_controllability(scenario.coefficients, scenario.gap, t)
    d = pointwise_dict(pw, name=scenario.name, warnings=[
        "identical robots: chi3 = chi4 = 0, Lemma 1 plans no reference, so C1-C3, det Gamma "
        "and its rank are evaluated along the gap f(t) of [gap] (Gamma(t) depends on f only)"])
    # the brackets and W = q1 - q2 of identical robots depend on (f, f') only, not on u
    # or on where the pair is: the states [f, 0, f', 0] stand for every pair with gap f
    fj = scenario.gap.jet(t, 1)
    zero = np.zeros_like(t)
    return add_nonlinear_keys(d, scenario.coefficients, t,
                              np.column_stack([fj[0], zero, fj[1], zero]), zero,
                              sm_rank=pw.rank, states_note="along f(t) of [gap], as "
                              "[f, 0, f', 0] (identical robots: the brackets see f, f' only)")
