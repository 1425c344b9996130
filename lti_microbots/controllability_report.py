"""Reports of the reference (Lemma 1) and of Proposition 1: ``plan`` and ``controllability``.

* :func:`plan_dict` / :func:`plan_text`: the admissible reference of Lemma 1
  (``lti-microbots plan``), JSON per docs/contract.md section 3 (SI units) or text
  (mm, mm/s).
* :func:`controllability_dict` / :func:`controllability_text`: Proposition 1
  along the reference (``lti-microbots controllability``): det Gamma(t) from
  the Silverman-Meadows recursion and from (13), conditions C1-C3 with
  reasons, critical gaps of (9), whole-horizon and sliding-window Gramians.
* :func:`write_plan_report` / :func:`write_controllability_report`: Markdown
  report, PNG figures (matplotlib, Agg canvas, no pyplot state) and JSON in a
  directory (``--out DIR``).
* :func:`plan_command` / :func:`controllability_command`: the subcommands
  (called by :mod:`lti_microbots.commands`).

JSON never holds NaN or infinity: a reference that is not finite is refused
with :class:`~lti_microbots.errors.InputError`; a condition number of a
numerically singular Gramian is written as ``null``.
"""

from __future__ import annotations

import math
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .controllability import (
    ControllabilityResult,
    PointwiseResult,
    analyze_controllability,
    det_gamma_scale,
    identical_robots,
    pointwise_controllability,
)
from .errors import ComputationError, InputError
from .gramians import controllability_gramian, sliding_gramian
from .linearization import linearize_reference
from .outputs import emit_json, output_path, prepare_out, save_figure, write_json, write_text
from .paper import TABLE_I_X_R0
from .plant import dynamics, jacobian_state
from .reports import markdown_table
from .scenario import Scenario, load_scenario
from .trajectory import Reference, plan_reference

__all__ = [
    "MM_SCALING",
    "PAPER_X_R0",
    "ScaledGramians",
    "plan_scenario",
    "plan_dict",
    "plan_text",
    "replay_open_loop",
    "scaled_gramians",
    "gramian_cross_check",
    "controllability_dict",
    "controllability_text",
    "plot_reference",
    "plot_input",
    "plot_det",
    "plot_gramians",
    "write_plan_report",
    "write_controllability_report",
    "controllability_report",
    "pointwise_dict",
    "pointwise_text",
    "plan_command",
    "controllability_command",
]

#: State scales [m, m, m/s, m/s] that express the state in mm and mm/s.
MM_SCALING = (1e-3, 1e-3, 1e-3, 1e-3)
#: Table I of the paper: x_r(0) = [p1, p2, v1, v2] [m, m, m/s, m/s] of the two simulations.
PAPER_X_R0 = TABLE_I_X_R0
#: Points of the fine grid on which ``residual_max`` is checked (plus the N output points).
RESIDUAL_CHECK_POINTS = 10001
#: Sliding windows of the controllability command: ``min(SLIDING_WINDOWS, N)``.
SLIDING_WINDOWS = 41



# ---------------------------------------------------------------------------
# planning


def plan_scenario(scenario: Scenario, *, duration: float | None = None) -> Reference:
    """Plan the reference of ``scenario`` (Lemma 1) on ``[0, duration]`` (default: the scenario's).

    Warnings (contact, unstable internal dynamics, ``|u_r| > u_max``, C1-C3)
    are in ``reference.warnings``.
    """
    T = scenario.simulation.duration if duration is None else duration
    if scenario.reference.start == "measured":  # coast from x0, then join f(t)
        from .simulation import scenario_reference

        return scenario_reference(scenario, T)
    return plan_reference(scenario.coefficients, scenario.gap, x1_0=scenario.reference.x1,
                          v1_0=scenario.reference.v1, duration=T, u_max=scenario.controller.u_max)


def _check_points(points) -> int:
    if isinstance(points, bool) or not isinstance(points, (int, np.integer)) or points < 2:
        raise InputError("points", points, "must be an integer >= 2")
    return int(points)


def _finite_or_refuse(reference: Reference, t, arrays: dict, what="the planned reference"):
    """Refuse (InputError naming the first time) if any array has a non-finite entry."""
    for name, arr in arrays.items():
        arr = np.asarray(arr, float)
        bad = ~np.isfinite(arr.reshape(arr.shape[0], -1)).all(axis=1)
        if bad.any():
            i = int(np.argmax(bad))
            raise InputError("gap.expr", reference.gap.text,
                             f"{what} is not finite ({name}) at t = {t[i]:.6g} s")


def _residual_max(reference: Reference, t) -> float:
    fine = np.linspace(0.0, reference.duration, RESIDUAL_CHECK_POINTS)
    grid = np.unique(np.concatenate([fine, np.asarray(t, float)]))
    res = reference.residual(grid)
    _finite_or_refuse(reference, grid, {"residual": res})
    return float(np.max(res))


def plan_dict(reference: Reference, points: int, *, name: str | None = None,
              u_max: float | None = None) -> dict:
    """JSON object of ``lti-microbots plan`` (docs/contract.md section 3, plus extras), SI units.

    Parameters
    ----------
    reference : Reference
        From :func:`~lti_microbots.trajectory.plan_reference`.
    points : int
        N >= 2 samples evenly spaced on ``[0, duration]``.
    name : str, optional
        Scenario name (an extra key).
    u_max : float, optional
        Actuator limit [T/m] (extra key; the warning itself comes from the planner).

    Returns
    -------
    dict
        ``t`` (N), ``xr`` (N x [p1, p2, v1, v2]), ``ur`` (N), ``f`` (N),
        ``residual_max`` (largest relative residual of (6) over a fine grid of
        10001 points and the N points), ``warnings``; extras ``name``,
        ``duration``, ``x_r0``, ``u_max``, ``max_abs_ur``, ``same_sensitivity``,
        ``units``.

    Raises
    ------
    InputError
        ``points < 2``, or a reference that is not finite somewhere.
    """
    n = _check_points(points)
    t = np.linspace(0.0, reference.duration, n)
    xr = reference.state(t)
    ur = reference.input(t)
    f = reference.gap(t)
    _finite_or_refuse(reference, t, {"xr": xr, "ur": ur, "f": f})
    x0 = reference.state(np.array([0.0]))[0]
    out = {
        "t": t.tolist(),
        "xr": xr.tolist(),
        "ur": ur.tolist(),
        "f": np.asarray(f, float).tolist(),
        "residual_max": _residual_max(reference, t),
        "warnings": list(reference.warnings),
        "name": name,
        "duration": float(reference.duration),
        "x_r0": x0.tolist(),
        "u_max": None if u_max is None else float(u_max),
        "max_abs_ur": float(np.max(np.abs(ur))),
        "same_sensitivity": bool(reference.coefficients.same_sensitivity),
        "units": {"t": "s", "xr": ["m", "m", "m/s", "m/s"], "ur": "T/m", "f": "m"},
    }
    return out


def plan_text(reference: Reference, points: int, *, name: str = "", u_max=None,
              rows: int = 11) -> str:
    """Readable summary of the plan (mm, mm/s, T/m) with a table of up to ``rows`` samples."""
    d = plan_dict(reference, points, name=name, u_max=u_max)
    c = reference.coefficients
    t = np.asarray(d["t"])
    xr = np.asarray(d["xr"]) * 1e3
    f = np.asarray(d["f"]) * 1e3
    ur = np.asarray(d["ur"])
    case = ("chi3 = 0 (Lemma 1.2: the velocity follows from f)" if c.same_sensitivity else
            f"chi3 != 0 (Lemma 1.1, internal rate chi4/chi3 = {c.chi4 / c.chi3:.5g} 1/s)")
    x0 = np.asarray(d["x_r0"]) * 1e3
    lines = [
        f"scenario {name}: admissible reference of Lemma 1 on [0, {reference.duration:.6g}] s, "
        f"{t.size} samples".replace("scenario : ", ""),
        f"case: {case}",
        f"x_r(0) = [{x0[0]:.5g} mm, {x0[1]:.5g} mm, {x0[2]:.5g} mm/s, {x0[3]:.5g} mm/s]",
        f"gap f: {f.min():.5g} to {f.max():.5g} mm; u_r: {ur.min():.5g} to {ur.max():.5g} T/m"
        + (f" (u_max = {u_max:.4g} T/m)" if u_max is not None else ""),
        f"residual_max (relative residual of (6)) = {d['residual_max']:.3g}",
    ]
    if d["warnings"]:
        lines.append("warnings:")
        lines += [f"  - {w}" for w in d["warnings"]]
    else:
        lines.append("warnings: none")
    idx = np.unique(np.linspace(0, t.size - 1, min(rows, t.size)).round().astype(int))
    lines.append(f"{'t [s]':>8} {'f [mm]':>10} {'x_r1 [mm]':>11} {'x_r2 [mm]':>11} "
                 f"{'v_r1 [mm/s]':>12} {'v_r2 [mm/s]':>12} {'u_r [T/m]':>11}")
    for i in idx:
        lines.append(f"{t[i]:8.4g} {f[i]:10.5g} {xr[i, 0]:11.5g} {xr[i, 1]:11.5g} "
                     f"{xr[i, 2]:12.5g} {xr[i, 3]:12.5g} {ur[i]:11.4g}")
    return "\n".join(lines) + "\n"


def replay_open_loop(reference: Reference, horizon: float, *, points: int = 201,
                     rtol: float = 1e-12) -> dict:
    """Integrate the nonlinear (6) from x_r(0) with u = u_r(t); compare with x_r(t).

    An independent check of the plan (solve_ivp with LSODA and the exact
    Jacobian of (6), not the planner's algebra). The open loop is only
    marginally stable (a zero mode, and an unstable relative mode along
    sim1), so keep ``horizon`` short.

    Returns
    -------
    dict
        ``horizon`` [s], ``t``, ``x`` (points x 4) and ``max_abs_error``
        (per state, SI) and ``max_rel_error`` (per state, relative to
        ``max |x_r|`` over the horizon).
    """
    from scipy.integrate import solve_ivp

    c = reference.coefficients
    horizon = float(min(horizon, reference.duration))
    t = np.linspace(0.0, horizon, points)
    xr = reference.state(t)

    def rhs(s, x):
        return dynamics(s, x, reference.input(np.array([s]))[0], c)

    scale = np.max(np.abs(xr), axis=0)
    # LSODA with the exact Jacobian: (6) is stiff (drag rates a_i of a few hundred 1/s)
    sol = solve_ivp(rhs, (0.0, horizon), xr[0], method="LSODA", t_eval=t, rtol=rtol,
                    atol=1e-6 * rtol * scale, jac=lambda s, x: jacobian_state(x, c))
    if not sol.success:
        raise ComputationError(f"open-loop replay of (6) failed: {sol.message}")
    err = np.abs(sol.y.T - xr)
    return {
        "horizon": horizon,
        "t": t,
        "x": sol.y.T,
        "max_abs_error": err.max(axis=0),
        "max_rel_error": err.max(axis=0) / np.where(scale > 0, scale, 1.0),
    }


# ---------------------------------------------------------------------------
# controllability


@dataclass(frozen=True)
class ScaledGramians:
    """Gramians of the scaled state ``diag(1/s) x`` (e.g. mm, mm/s)."""

    scaling: tuple
    gramian: object
    sliding_t: np.ndarray | None = None
    sliding_eigenvalues: np.ndarray | None = None
    sliding_condition: np.ndarray | None = None
    sliding: object = None


def scaled_gramians(reference: Reference, result: ControllabilityResult,
                    scaling=MM_SCALING, *, sliding: bool = True, ivp_method: str = "LSODA",
                    rtol: float = 1e-13, sliding_rtol: float = 1e-10) -> ScaledGramians:
    """Whole-horizon (and, if ``sliding``, sliding-window) Gramians in scaled coordinates.

    Same horizon, windows and integrator as ``result`` (see
    :func:`~lti_microbots.controllability.analyze_controllability`).
    """
    sys_ = linearize_reference(reference)
    T = reference.duration
    full = controllability_gramian(sys_, 0.0, T, scaling=scaling, rtol=rtol,
                                   ivp_method=ivp_method)
    if not sliding:
        return ScaledGramians(tuple(scaling), full)
    sl = sliding_gramian(sys_, result.sliding_t, window=result.window, scaling=scaling, t_end=T,
                         rtol=sliding_rtol, ivp_method=ivp_method)
    return ScaledGramians(tuple(scaling), full, np.asarray(sl.t), np.asarray(sl.eigenvalues),
                          np.asarray(sl.condition_numbers), sl)


#: Integrators and tolerances of the whole-horizon cross-check (the first is the main run).
CROSS_CHECK_RUNS = (("LSODA", 1e-13), ("LSODA", 1e-12), ("Radau", 1e-9), ("DOP853", 1e-12))


def gramian_cross_check(reference: Reference, scaling=None, *,
                        runs=CROSS_CHECK_RUNS, main=None) -> list[dict]:
    """The whole-horizon Gramian by several integrators, each with its own resolution.

    Returns one dict per ``(method, rtol)`` of ``runs``: ``method``, ``rtol``
    and the keys of :func:`gramian_json` (eigenvalues ``None`` where not
    resolved, their bounds, digits, condition number or its lower bound).
    ``main``: an already computed GramianResult standing for the first run.
    """
    sys_ = linearize_reference(reference)
    out = []
    if main is not None:
        out.append(dict(gramian_json(main), method=runs[0][0], rtol=runs[0][1]))
        runs = runs[1:]
    for method, rtol in runs:
        g = controllability_gramian(sys_, 0.0, reference.duration, scaling=scaling, rtol=rtol,
                                    ivp_method=method)
        out.append(dict(gramian_json(g), method=method, rtol=rtol))
    return out


def cross_check_agreement(main: dict, runs: list[dict]) -> list[str]:
    """Runs whose eigenvalue intervals do not overlap those of ``main`` (empty: all agree).

    Each eigenvalue is the interval ``[lambda - Delta, lambda + Delta]``
    (``[0, lambda + Delta]`` when not resolved) of :func:`gramian_json`; two
    figures agree when every pair of intervals overlaps.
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


def _finite_or_none(x):
    if x is None:
        return None
    x = float(x)
    return x if math.isfinite(x) else None


def _list_or_none(arr):
    return [_finite_or_none(v) for v in np.asarray(arr, float).ravel()]


def gramian_json(g) -> dict:
    """JSON of a :class:`~lti_microbots.gramians.GramianResult`: never negative, never inf.

    ``eigenvalues`` ascending, ``null`` where not resolved; ``eigenvalues_computed``
    (the raw squared singular values, all >= 0), ``eigenvalue_error`` (bounds),
    ``eigenvalue_upper_bounds``, ``resolved``, ``eigenvalue_digits``, ``digits``,
    ``condition_number`` (``null`` unless every eigenvalue is resolved),
    ``condition_at_least``, ``condition`` (the text), ``kind``, ``rtol``.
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
        "condition_number": _finite_or_none(g.condition_number),
        "condition_at_least": float(g.condition_at_least),
        "condition": g.condition_text(),
        "kind": g.kind,
        "rtol": float(g.rtol),
    }


_gramian_dict = gramian_json


def _sliding_json(sl) -> dict:
    return {
        "t": [float(w.t0) for w in sl.windows],
        "eigenvalues": [w.resolved_eigenvalues for w in sl.windows],
        "condition_number": [_finite_or_none(w.condition_number) for w in sl.windows],
        "condition_at_least": [float(w.condition_at_least) for w in sl.windows],
        "digits": [float(w.digits) for w in sl.windows],
        "all_resolved": bool(np.all(sl.resolved)),
    }


def gramian_verdict(g, *, what: str = "(8)") -> str:
    """One sentence on controllability from the Gramian's own resolution figure."""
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


def controllability_dict(result: ControllabilityResult, *, scaled: ScaledGramians | None = None,
                         warnings=None, name: str | None = None, ivp_method: str = "LSODA",
                         cross_check: list | None = None) -> dict:
    """JSON object of ``lti-microbots controllability`` (docs/contract.md section 3, plus extras).

    Parameters
    ----------
    result : ControllabilityResult
        From :func:`~lti_microbots.controllability.analyze_controllability`
        (Gramian in SI units, i.e. ``scaling=None``).
    scaled : ScaledGramians, optional
        The same Gramians in scaled coordinates (mm, mm/s), reported under
        ``"scaling"``.
    warnings : list of str, optional
        The planner's warnings (extra key).
    name : str, optional
        Scenario name (extra key).
    ivp_method : str
        Integrator the Gramians were computed with (reported).
    cross_check : list of dict, optional
        :func:`gramian_cross_check` runs (extra key ``gramian_cross_check``).

    Returns
    -------
    dict
        ``t``, ``det`` (Silverman-Meadows), ``det_closed_form`` (13),
        ``conditions`` {C1, C2, C3: bool}, ``critical_gaps`` [m] (``[]`` when
        none, and also ``[]`` with ``critical_gaps_all: true`` and a reason
        when every constant gap solves (9)), ``gramian`` {t0, t1, eigenvalues
        (ascending), condition_number (null if singular), kind}; extras
        ``reasons``, ``rank``, ``det_relative_difference``, ``sliding``,
        ``scaling``, ``warnings``, ``name``.
    """
    t = np.asarray(result.t, float)
    det = np.asarray(result.det, float)
    cf = np.asarray(result.det_closed_form, float)
    if not (np.all(np.isfinite(det)) and np.all(np.isfinite(cf))):
        raise InputError("gap.expr", "<reference>", "det Gamma is not finite on the horizon")
    denom = np.maximum(np.abs(cf), np.abs(det))
    with np.errstate(invalid="ignore", divide="ignore"):
        rel = np.where(denom > 0, np.abs(det - cf) / np.where(denom > 0, denom, 1.0), 0.0)
    gaps = result.critical_gaps
    out = {
        "t": t.tolist(),
        "det": det.tolist(),
        "det_closed_form": cf.tolist(),
        "conditions": {k: bool(v) for k, v in result.conditions.satisfied.items()},
        "critical_gaps": [] if gaps == "all" else [float(g) for g in gaps],
        "gramian": dict(_gramian_dict(result.gramian), ivp_method=ivp_method,
                        units="SI: x = [m, m, m/s, m/s], u in T/m"),
        "name": name,
        "reasons": dict(result.conditions.reasons),
        "rank": [int(r) for r in result.rank],
        "det_relative_difference": rel.tolist(),
        "sliding": dict(_sliding_json(result.sliding), window=float(result.window)),
        "gramian_verdict": gramian_verdict(result.gramian),
        "scaling": None,
        "warnings": list(warnings or []),
    }
    if gaps == "all":
        out["critical_gaps_all"] = True
        out["critical_gaps_reason"] = (
            "chi2 chi4 = 0 and chi1 chi3^2 = 0: every constant gap f > 0 solves (9), "
            "det Gamma = 0 for any constant gap")
    if result.far_apart is not None:
        fa = result.far_apart
        out["far_apart"] = {"rank": int(fa.rank),
                            "uncontrollable_direction": fa.uncontrollable.tolist()}
    if scaled is not None:
        sc = {"state_scales": list(scaled.scaling), "units": "x = [mm, mm, mm/s, mm/s]",
              "gramian": _gramian_dict(scaled.gramian)}
        if scaled.sliding is not None:
            sc["sliding"] = _sliding_json(scaled.sliding)
        out["scaling"] = sc
    if cross_check is not None:
        out["gramian_cross_check"] = cross_check
    from .json_units import CONTROLLABILITY_UNITS, units_for

    out["units"] = units_for(out, CONTROLLABILITY_UNITS)
    return out


def _fmt_cond(x, at_least=None):
    if x is not None and math.isfinite(x):
        return f"{x:.3g}"
    return "not resolved" + ("" if at_least is None else f" (at least {at_least:.2g})")


def _sliding_range(sl) -> str:
    """Condition numbers over the windows, or how many are not resolved."""
    cond = np.array([np.nan if w.condition_number is None else w.condition_number
                     for w in sl.windows])
    ok = np.isfinite(cond)
    if ok.all():
        return f"{np.min(cond):.3g} to {np.max(cond):.3g}"
    least = min(w.condition_at_least for w in sl.windows if w.condition_number is None)
    part = f"{np.min(cond[ok]):.3g} to {np.max(cond[ok]):.3g} where resolved; " if ok.any() else ""
    return part + f"{int((~ok).sum())} of {cond.size} windows not resolved (at least {least:.2g})"


def controllability_text(result: ControllabilityResult, *, scaled: ScaledGramians | None = None,
                         warnings=(), name: str = "") -> str:
    """Readable summary of Proposition 1 along the reference (gaps in mm)."""
    t = result.t
    det = np.abs(result.det)
    i = int(np.argmin(det))
    d = controllability_dict(result, scaled=scaled)
    rel = np.asarray(d["det_relative_difference"])
    lines = [f"scenario {name}: Proposition 1 along the reference, {t.size} samples on "
             f"[0, {t[-1]:.6g}] s".replace("scenario : ", "")]
    for key in ("C1", "C2", "C3"):
        ok = result.conditions.satisfied[key]
        lines.append(f"  {key}: {'holds' if ok else 'FAILS'} - {result.conditions.reasons[key]}")
    lines.append(f"min |det Gamma| = {det[i]:.4g} (SI) at t = {t[i]:.4g} s; max relative "
                 f"difference Silverman-Meadows vs (13) = {rel.max():.3g}")
    lines.append(f"rank Gamma(t): {int(np.min(result.rank))} to {int(np.max(result.rank))}")
    gaps = result.critical_gaps
    if gaps == "all":
        lines.append("critical gaps (9): every constant gap (chi2 chi4 = 0 and chi1 chi3^2 = 0)")
    elif gaps:
        lines.append("critical gaps (9), constant f with det Gamma = 0: "
                     + ", ".join(f"{g * 1e3:.5g} mm" for g in gaps))
    else:
        lines.append("critical gaps (9): none")
    g = result.gramian
    lines.append(f"Gramian on [{g.t0:.4g}, {g.t1:.4g}] s (SI): eigenvalues "
                 + ", ".join(g.eigenvalue_texts())
                 + f"; condition number {g.condition_text()}; resolves {g.digits:.1f} digits")
    if scaled is not None:
        gs = scaled.gramian
        lines.append("Gramian (mm, mm/s): eigenvalues " + ", ".join(gs.eigenvalue_texts())
                     + f"; condition number {gs.condition_text()}")
    lines.append("verdict: " + gramian_verdict(g))
    lines.append(f"sliding windows of {result.window:.4g} s ({len(result.sliding.windows)}): "
                 f"condition number {_sliding_range(result.sliding)}")
    if warnings:
        lines.append("planner warnings:")
        lines += [f"  - {w}" for w in warnings]
    return "\n".join(lines) + "\n"


# ---------------------------------------------------------------------------
# figures (matplotlib Figure objects on an Agg canvas: no global pyplot state)


def _figure(rows, height=2.4, width=7.5):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width, height * rows + 0.6), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(rows, 1, sharex=True, squeeze=False)[:, 0]
    for ax in axes:
        ax.grid(True, alpha=0.3)
    return fig, axes


def plot_reference(reference: Reference, path, *, title: str = "", critical=None,
                   points: int = 2001) -> Path:
    """f(t), reference positions and velocities (mm, mm/s) into PNG ``path``."""
    c = reference.coefficients
    t = np.linspace(0.0, reference.duration, points)
    x = reference.state(t) * 1e3
    f = reference.gap(t) * 1e3
    fig, (a0, a1, a2) = _figure(3)
    a0.plot(t, f, "r--", label="reference gap f(t) = x_r1 - x_r2")
    if c.contact_distance > 0:
        a0.axhline(c.contact_distance * 1e3, color="k", lw=1, ls=":",
                   label=f"contact r1 + r2 = {c.contact_distance * 1e3:.3g} mm")
    for g in critical if isinstance(critical, list) else []:
        if 0.5 * f.min() <= g * 1e3 <= 2 * f.max():
            a0.axhline(g * 1e3, color="m", lw=1, ls="-.",
                       label=f"critical gap f* = {g * 1e3:.3g} mm (9)")
    a0.set_ylabel("gap f [mm]")
    a0.legend(loc="best", fontsize=8)
    a1.plot(t, x[:, 0], "r:", lw=2, label="x_r1 (robot 1)")
    a1.plot(t, x[:, 1], "c--", lw=2, label="x_r2 (robot 2)")
    a1.set_ylabel("position [mm]")
    a1.legend(loc="best", fontsize=8)
    a2.plot(t, x[:, 2], "r:", lw=2, label="xdot_r1 (robot 1)")
    a2.plot(t, x[:, 3], "c--", lw=2, label="xdot_r2 (robot 2)")
    a2.set_ylabel("velocity [mm/s]")
    a2.set_xlabel("time t [s]")
    a2.legend(loc="best", fontsize=8)
    fig.suptitle(title or "Admissible reference of Lemma 1")
    path = save_figure(fig, path, dpi=110)
    return path


def plot_input(reference: Reference, path, *, u_max=None, title: str = "",
               points: int = 2001) -> Path:
    """u_r(t) of (16) against +-u_max into PNG ``path``."""
    t = np.linspace(0.0, reference.duration, points)
    u = reference.input(t)
    fig, (ax,) = _figure(1, height=3.2)
    ax.plot(t, u, "b-", label="reference input u_r(t), eq. (16)")
    if u_max is not None:
        ax.axhline(u_max, color="k", ls="--", lw=1, label=f"+/- u_max = {u_max:.3g} T/m")
        ax.axhline(-u_max, color="k", ls="--", lw=1)
        over = np.abs(u) > u_max
        if over.any():
            idx = np.flatnonzero(over)
            runs = np.split(idx, np.flatnonzero(np.diff(idx) > 1) + 1)
            for k, run in enumerate(runs):
                ax.axvspan(t[run[0]], t[run[-1]], color="orange", alpha=0.35,
                           label=(f"|u_r| > u_max ({t[runs[0][0]]:.3g} to "
                                  f"{t[runs[0][-1]]:.3g} s"
                                  + (", ..." if len(runs) > 1 else "") + ")") if k == 0
                           else None)
    ax.set_ylabel("field gradient u_r [T/m]")
    ax.set_xlabel("time t [s]")
    ax.legend(loc="lower right", fontsize=8, framealpha=0.9)
    fig.suptitle(title or "Reference input")
    path = save_figure(fig, path, dpi=110)
    return path


def plot_det(result: ControllabilityResult, path, *, title: str = "") -> Path:
    """|det Gamma(t)| numeric and closed form (13), log axis, and their relative difference."""
    t = result.t
    det, cf = np.abs(result.det), np.abs(result.det_closed_form)
    tiny = np.finfo(float).tiny
    fig, (a0, a1) = _figure(2, height=2.8)
    a0.semilogy(t, np.maximum(det, tiny), "k-", lw=2,
                label="|det Gamma(t)|, Silverman-Meadows recursion on A(t), B")
    a0.semilogy(t, np.maximum(cf, tiny), "r--", lw=1.5, label="closed form (13)")
    a0.set_ylabel("|det Gamma| [SI units]")
    a0.legend(loc="best", fontsize=8)
    denom = np.maximum(np.maximum(cf, det), tiny)
    rel = np.abs(result.det - result.det_closed_form) / denom
    a1.semilogy(t, np.maximum(rel, 1e-18), "b.-", ms=3,
                label="|numeric - (13)| / |(13)|")
    a1.axhline(np.finfo(float).eps, color="k", ls=":", lw=1, label="machine epsilon")
    a1.set_ylabel("relative difference [-]")
    a1.set_xlabel("time t [s]")
    a1.legend(loc="best", fontsize=8)
    fig.suptitle(title or "Determinant of the Silverman-Meadows matrix")
    path = save_figure(fig, path, dpi=110)
    return path


def plot_gramians(result: ControllabilityResult, scaled: ScaledGramians | None, path, *,
                  title: str = "") -> Path:
    """Sliding-window Gramian eigenvalues (SI and scaled, log axes) and condition numbers."""
    rows = 3 if scaled is not None and scaled.sliding_t is not None else 2
    fig, axes = _figure(rows, height=2.6)
    t = result.sliding_t
    h = result.window
    colors = ("tab:blue", "tab:orange", "tab:green", "tab:red")
    ev = np.asarray(result.sliding_eigenvalues)
    ok = np.asarray(result.sliding.resolved) if result.sliding is not None else ev > 0
    for k in range(ev.shape[1]):
        axes[0].semilogy(t, np.where(ok[:, k] & (ev[:, k] > 0), ev[:, k], np.nan), ".-",
                         color=colors[k], label=f"eigenvalue {k + 1} (resolved)")
    axes[0].set_ylabel("eigenvalue, SI\n[m^2 or (m/s)^2 per (T/m)^2 s]", fontsize=8)
    axes[0].legend(loc="best", fontsize=7, ncol=4)
    axes[0].set_title(f"reachability Gramian W(t, t + {h:.3g} s), state in m, m/s", fontsize=9)
    cond_ax = axes[-1]
    cond_ax.semilogy(t, result.sliding_condition, "k.-",
                     label="condition number, SI (gaps: not resolved)")
    if rows == 3:
        evs = np.asarray(scaled.sliding_eigenvalues)
        oks = np.asarray(scaled.sliding.resolved) if scaled.sliding is not None else evs > 0
        for k in range(evs.shape[1]):
            axes[1].semilogy(t, np.where(oks[:, k] & (evs[:, k] > 0), evs[:, k], np.nan), ".-",
                             color=colors[k], label=f"eigenvalue {k + 1} (resolved)")
        axes[1].set_ylabel("eigenvalue, mm\n[mm^2 or (mm/s)^2 per (T/m)^2 s]", fontsize=8)
        axes[1].legend(loc="best", fontsize=7, ncol=4)
        axes[1].set_title("same, state in mm and mm/s (uniform scaling: eigenvalues x 1e6)",
                          fontsize=9)
        cond_ax.semilogy(t, scaled.sliding_condition, "m--", label="condition number, mm")
    cond_ax.set_ylabel("condition number [-]")
    cond_ax.set_xlabel(f"window start t [s] (window length {h:.3g} s)")
    cond_ax.legend(loc="best", fontsize=8)
    fig.suptitle(title or "Gramians over sliding windows")
    path = save_figure(fig, path, dpi=110)
    return path


# ---------------------------------------------------------------------------
# Markdown reports


def _coefficients_md(scenario: Scenario) -> str:
    c = scenario.coefficients
    rows = [["a_i [1/s]", f"{c.a[0]:.6g}", f"{c.a[1]:.6g}"],
            ["alpha_i [m/s^2 per T/m]", f"{c.alpha[0]:.6g}", f"{c.alpha[1]:.6g}"],
            ["e_i [m^5/s^2]", f"{c.e[0]:.6g}", f"{c.e[1]:.6g}"]]
    text = markdown_table(["coefficient of (6)", "robot 1", "robot 2"], rows)
    c1, c2, c3, c4 = c.chi
    text += (f"\nchi1 = {c1:.6g}, chi2 = {c2:.6g}, chi3 = {c3:.6g}, chi4 = {c4:.6g}"
             + ("" if c.same_sensitivity else f", chi4/chi3 = {c4 / c3:.6g} 1/s") + ".\n")
    return text


def _initial_state_md(scenario: Scenario, reference: Reference) -> str:
    x0 = reference.state(np.array([0.0]))[0]
    f0, fd0 = reference.gap.jet(np.array([0.0]), 1)[:, 0]
    text = ("Planned x_r(0) (contract: x_r2(0) = x_r1(0) - f(0), xdot_r2(0) = xdot_r1(0) - "
            f"f'(0); here f(0) = {f0 * 1e3:.5g} mm, f'(0) = {fd0 * 1e3:.5g} mm/s"
            + ("; chi3 = 0, so xdot_r1(0) is fixed by f: -(alpha1 f'' + alpha1 a2 f' + "
               "chi1 f^-4)/chi4 at t = 0" if reference.coefficients.same_sensitivity else
               "; xdot_r1(0) is the scenario's v1")
            + "):\n\n")
    header = ["", "x_r1(0) [mm]", "x_r2(0) [mm]", "xdot_r1(0) [mm/s]", "xdot_r2(0) [mm/s]"]
    rows = [["planned (Lemma 1)"] + [f"{v * 1e3:.4g}" for v in x0]]
    paper = PAPER_X_R0.get(scenario.name) if scenario.source in PAPER_X_R0 else None
    if paper is not None:
        rows.append(["Table I of the paper"] + [f"{v * 1e3:.4g}" for v in paper])
        rows.append(["planned - Table I"] + [f"{(a - b) * 1e3:+.3g}" for a, b in zip(x0, paper,
                                                                                     strict=True)])
    text += markdown_table(header, rows)
    if paper is not None:
        text += ("\nTable I's x_r2(0) = -x_r1(0) is not x_r1(0) - f(0) for the gap the paper "
                 f"gives (that would need f(0) = {(paper[0] - paper[1]) * 1e3:.4g} mm, the "
                 f"formula gives {f0 * 1e3:.4g} mm), and Table I's xdot_r2(0) is not "
                 "xdot_r1(0) - f'(0) either"
                 + (" (nor is its xdot_r1(0) the value fixed by f)"
                    if reference.coefficients.same_sensitivity else "")
                 + ". We follow the contract: the gap formula and x_r1(0)"
                 + ("" if reference.coefficients.same_sensitivity else ", xdot_r1(0)")
                 + " are kept, the rest follows.\n")
    return text


def write_plan_report(scenario: Scenario, reference: Reference, out, points: int, *,
                      stem: str | None = None) -> list[Path]:
    """``plan --out DIR``: ``<stem>_plan.json``, ``_plan.md``, ``_plan_reference.png``,
    ``_plan_input.png`` (without the ``<stem>_`` prefix when ``stem`` is None)."""
    out = prepare_out(out)
    u_max = scenario.controller.u_max
    d = plan_dict(reference, points, name=scenario.name, u_max=u_max)
    files = [output_path(out, stem, "plan", "json"), output_path(out, stem, "plan", "md")]
    write_json(files[0], d, indent=1)
    from .controllability import critical_gaps

    figs = [plot_reference(reference, output_path(out, stem, "plan_reference", "png"),
                           title=f"{scenario.name}: admissible reference of Lemma 1",
                           critical=critical_gaps(reference.coefficients)),
            plot_input(reference, output_path(out, stem, "plan_input", "png"), u_max=u_max,
                       title=f"{scenario.name}: reference input (16)")]
    md = [f"# Reference of scenario `{scenario.name}` (Lemma 1)\n",
          f"{scenario.description}\n",
          f"Horizon [0, {reference.duration:.6g}] s, {points} samples in {files[0].name} "
          "(SI units).\n",
          "## Coefficients\n", _coefficients_md(scenario),
          "## Initial reference state\n", _initial_state_md(scenario, reference),
          "## Reference\n",
          f"Largest relative residual of the nonlinear model (6) along (x_r, u_r): "
          f"**{d['residual_max']:.3g}**.\n",
          f"![gap, positions and velocities]({figs[0].name})\n",
          f"![reference input]({figs[1].name})\n",
          "## Planner warnings\n",
          "\n".join(f"- {w}" for w in d["warnings"]) or "None.", ""]
    write_text(files[1], "\n".join(md) + "\n")
    return files + figs


def _cross_check_md(runs_si, runs_mm) -> str:
    rows = []
    for label, runs in (("SI", runs_si), ("mm", runs_mm)):
        for r in runs:
            ev = [f"{v:.4g}" if ok else f"not resolved (< {b:.2g})" for v, ok, b in
                  zip(r["eigenvalues_computed"], r["resolved"], r["eigenvalue_upper_bounds"],
                      strict=True)]
            rows.append([label, r["method"], f"{r['rtol']:.0e}", ", ".join(ev),
                         r["condition"],
                         ", ".join(f"{v:.1f}" for v in r["eigenvalue_digits"])])
    return markdown_table(["units", "integrator", "rtol", "eigenvalues (ascending)",
                           "condition number", "digits resolved (per eigenvalue)"], rows)


def write_controllability_report(scenario: Scenario, reference: Reference,
                                 result: ControllabilityResult, out, *,
                                 scaled: ScaledGramians | None = None, cross_check: bool = True,
                                 replay_horizon: float | None = None,
                                 stem: str | None = None) -> list[Path]:
    """``controllability --out DIR``: ``<stem>_controllability.md``, ``.json`` and four PNG
    figures ``<stem>_controllability_<what>.png`` (no ``<stem>_`` when ``stem`` is None).

    Parameters
    ----------
    scenario, reference, result
        What was analysed (``result`` in SI units).
    out : path
        Directory (created).
    scaled : ScaledGramians, optional
        mm-scaled Gramians with sliding windows (computed if omitted).
    cross_check : bool
        Also integrate the whole-horizon Gramian with other integrators and
        tolerances (a table of what is resolved).
    replay_horizon : float, optional
        Horizon [s] of the open-loop replay check of the plan; default
        ``min(duration, 5 / max(growth rate, 1/duration))`` (a rounding error
        is amplified at most about e^5 = 150 times).
    stem : str, optional
        File name prefix (sanitised; the CLI passes the scenario name). None:
        the bare names, for one scenario per directory (``reports/sim1/``).
    """
    out = prepare_out(out)
    name = scenario.name
    if scaled is None or scaled.sliding_t is None:
        scaled = scaled_gramians(reference, result)
    runs_si = gramian_cross_check(reference, main=result.gramian) if cross_check else None
    runs_mm = (gramian_cross_check(reference, MM_SCALING, main=scaled.gramian,
                                   runs=(("LSODA", 1e-13), ("DOP853", 1e-10)))
               if cross_check else None)
    d = controllability_dict(result, scaled=scaled, warnings=reference.warnings, name=name,
                             cross_check=runs_si)
    if runs_mm is not None:
        d["gramian_cross_check_mm"] = runs_mm
    c = reference.coefficients
    T = reference.duration
    frozen = linearize_reference(reference).A(np.linspace(0, T, 201))
    growth = float(np.max(np.real(np.linalg.eigvals(frozen))))
    if replay_horizon is None:
        replay_horizon = min(T, 5.0 / max(growth, 1.0 / T))
    replay = replay_open_loop(reference, replay_horizon)
    plan = plan_dict(reference, result.t.size, name=name, u_max=scenario.controller.u_max)
    d["plan"] = {k: plan[k] for k in ("residual_max", "x_r0", "max_abs_ur", "u_max")}
    d["replay"] = {"horizon": replay["horizon"],
                   "max_abs_error": replay["max_abs_error"].tolist(),
                   "max_rel_error": replay["max_rel_error"].tolist()}
    d["max_frozen_eigenvalue"] = growth
    files = [output_path(out, stem, "controllability", "json"),
             output_path(out, stem, "controllability", "md")]
    write_json(files[0], d, indent=1)
    figs = [
        plot_reference(reference, output_path(out, stem, "controllability_reference", "png"),
                       title=f"{name}: admissible reference of Lemma 1",
                       critical=result.critical_gaps),
        plot_input(reference, output_path(out, stem, "controllability_input", "png"),
                   u_max=scenario.controller.u_max, title=f"{name}: reference input (16)"),
        plot_det(result, output_path(out, stem, "controllability_det", "png"),
                 title=f"{name}: det Gamma(t) along the reference"),
        plot_gramians(result, scaled, output_path(out, stem, "controllability_gramian", "png"),
                      title=f"{name}: Gramians over sliding windows"),
    ]
    # --- Markdown -----------------------------------------------------------
    det = np.abs(result.det)
    i_min = int(np.argmin(det))
    rel = np.asarray(d["det_relative_difference"])
    scale = det_gamma_scale(c, reference.gap.jet(result.t, 1))
    f = reference.gap(result.t)
    md = [f"# Controllability along the reference: scenario `{name}`\n",
          f"{scenario.description}\n",
          "Paper sections III (Proposition 1) and IV (Lemma 1). Generated by "
          "`lti_microbots.controllability_report` "
          f"({result.t.size} samples on [0, {T:.6g}] s; "
          f"the data are in `{files[0].name}`, SI units).\n",
          "## Coefficients\n", _coefficients_md(scenario),
          "## Reference (Lemma 1)\n", _initial_state_md(scenario, reference),
          f"\nGap f(t): {f.min() * 1e3:.4g} to {f.max() * 1e3:.4g} mm"
          + (f" (contact at r1 + r2 = {c.contact_distance * 1e3:.4g} mm)"
             if c.contact_distance > 0 else "") + ".\n",
          "Checks of the plan:\n",
          f"- largest relative residual of (6) along (x_r, u_r), on 10001 points: "
          f"**{plan['residual_max']:.3g}**;",
          f"- independent replay: (6) integrated by solve_ivp (LSODA, rtol 1e-12) from "
          f"x_r(0) with u = u_r(t) over [0, {replay['horizon']:.3g}] s stays on x_r(t) to a "
          f"relative {np.max(replay['max_rel_error']):.2g}"
          + (f" (the open loop is only marginally stable, its frozen-time A(t) has "
             f"eigenvalues up to {growth:.3g} 1/s, so a longer replay drifts away by "
             "amplified rounding, not by a planning error).\n"
             if replay["horizon"] < T else
             f" over the whole horizon (frozen-time eigenvalues of A(t) up to "
             f"{growth:.3g} 1/s).\n"),
          f"![gap, positions and velocities]({figs[0].name})\n",
          f"Reference input u_r(t) of (16): |u_r| <= {plan['max_abs_ur']:.4g} T/m"
          + (f" against u_max = {scenario.controller.u_max:.3g} T/m"
             if scenario.controller.u_max is not None else "") + ".\n",
          f"![reference input]({figs[1].name})\n",
          "Planner warnings:\n",
          "\n".join(f"- {w}" for w in reference.warnings) or "None.", "",
          "## Proposition 1\n"]
    rows = [[k, "holds" if result.conditions.satisfied[k] else "**fails**",
             result.conditions.reasons[k].replace("|", "\\|")] for k in ("C1", "C2", "C3")]
    md.append(markdown_table(["condition", "status", "reason"], rows))
    md.append(f"\ndet Gamma(t) from the Silverman-Meadows recursion (exact jets of A(t), no "
              f"finite differences) against the closed form (13): largest relative "
              f"difference **{rel.max():.2g}**. Smallest |det Gamma| = {det[i_min]:.4g} "
              f"(SI) at t = {result.t[i_min]:.4g} s. Smallest ratio of |det Gamma| to the "
              f"size of the terms of (13): {np.min(det / scale):.3g} (1 means no "
              "cancellation; C3 fails where it falls below 1e-9 or det changes sign). "
              "Rank of Gamma(t): "
              f"{int(result.rank.min())} to {int(result.rank.max())}.\n")
    md.append(f"![det Gamma]({figs[2].name})\n")
    md.append("### Critical gaps\n")
    gaps = result.critical_gaps
    if gaps == "all":
        md.append("Every constant gap solves (9) (chi2 chi4 = 0 and chi1 chi3^2 = 0).\n")
    elif gaps:
        md.append("Constant gaps f* with det Gamma = 0, from (9) with f' = 0, i.e. "
                  "chi2 chi4 f^5 = 4 chi1 chi3^2: "
                  + ", ".join(f"**f* = {g * 1e3:.5g} mm**" for g in gaps)
                  + f". The reference stays between {f.min() * 1e3:.4g} and "
                  f"{f.max() * 1e3:.4g} mm, away from it; a reference held at f = f* would "
                  "lose controllability of (8) at every instant (C3 fails).\n")
    else:
        md.append("None: (9) has no constant positive solution "
                  + ("(chi3 = 0: it reduces to chi2 chi4 f^5 = 0)."
                     if c.same_sensitivity else "(chi2 chi4 and chi1 chi3^2 differ in sign).")
                  + "\n")
    md.append("## Gramians\n")
    g, gs = result.gramian, scaled.gramian
    md.append(markdown_table(
        ["Gramian on [0, T]", "eigenvalues (ascending)", "condition number", "digits resolved"],
        [["SI (m, m/s)", ", ".join(g.eigenvalue_texts()), g.condition_text(),
          ", ".join(f"{v:.1f}" for v in g.eigenvalue_digits)],
         ["mm (mm, mm/s)", ", ".join(gs.eigenvalue_texts()), gs.condition_text(),
          ", ".join(f"{v:.1f}" for v in gs.eigenvalue_digits)]]))
    md.append(
        "\nReachability Gramian W(0, T) = int Phi(T, s) B B^T Phi(T, s)^T ds of (8), computed "
        "in factored form W = L L^T (transition matrix by LSODA at rtol "
        f"{g.rtol:.0e}, composite Gauss-Legendre quadrature; `lti_microbots.gramians`), so it "
        "is symmetric positive semidefinite by construction and its eigenvalues are never "
        "negative. Each eigenvalue carries an error bound from the integration (a second "
        "pass at 10 x rtol), the quadrature and rounding; it is *resolved* when the bound is "
        "below a tenth of it, and the condition number is a number only when every "
        "eigenvalue is resolved (the JSON key `gramian` is the SI row, with `null` for an "
        "unresolved eigenvalue).\n")
    md.append(f"**Verdict: {gramian_verdict(g)}.**\n")
    if runs_si is not None:
        main = gramian_json(g)
        bad = cross_check_agreement(main, runs_si)
        bad_mm = cross_check_agreement(gramian_json(gs), runs_mm)
        md.append(
            "Cross-check of the whole-horizon Gramian with other integrators and tolerances "
            "(mm rows are in mm units, i.e. 1e6 times SI). Each run states its own "
            "resolution; an unresolved eigenvalue is shown by its upper bound:\n")
        md.append(_cross_check_md(runs_si, runs_mm))
        n_res = [sum(r["resolved"]) for r in runs_si + runs_mm]
        if not bad and not bad_mm:
            md.append(
                f"\nAll {len(runs_si) + len(runs_mm)} runs agree with the main figure within "
                "their stated error bounds (every pair of eigenvalue intervals overlaps); "
                + (f"each resolves all {len(g.eigenvalues)} eigenvalues.\n"
                   if min(n_res) == len(g.eigenvalues) else
                   f"they resolve {min(n_res)} to {max(n_res)} of the {len(g.eigenvalues)} "
                   "eigenvalues. A run that resolves fewer eigenvalues is not in conflict: it "
                   "only bounds the smallest ones from above.\n"))
        else:
            md.append("\n**The runs disagree beyond their stated error bounds**: "
                      + "; ".join(bad + [f"mm {b}" for b in bad_mm])
                      + ". The error bounds of these runs are too optimistic; read the "
                      "Gramian as not resolved.\n")
    sl = result.sliding
    md.append(
        f"\nSliding windows W(t, t + {result.window:.3g} s), {len(sl.windows)} window starts "
        f"(LSODA at rtol {sl.windows[0].rtol:.0e}, each window integrated on its own, "
        f"factored): condition number {_sliding_range(sl)} (SI), "
        f"{_sliding_range(scaled.sliding)} (mm); digits resolved "
        f"{np.min(sl.digits):.1f} to {np.max(sl.digits):.1f}. Every eigenvalue of every "
        f"window resolved: {'yes' if np.all(sl.resolved) else 'no'}.\n")
    md.append(f"![sliding-window Gramians]({figs[3].name})\n")
    md.append("## How to regenerate\n")
    import shlex

    again = shlex.quote(scenario.source or name)  # a file path or a built-in name
    md.append(f"`lti-microbots controllability {again} --out DIR` or "
              "`python analysis/controllability_reports.py --out reports`.\n")
    write_text(files[1], "\n".join(md))
    return files + figs


# ---------------------------------------------------------------------------
# end to end and the subcommands


def controllability_report(scenario: Scenario, *, points: int = 501, window=None, out=None,
                           cross_check: bool = True, stem: str | None = None):
    """Plan, analyse and (with ``out``) write the report of one scenario.

    Returns
    -------
    (Reference, ControllabilityResult, ScaledGramians, dict)
        The dict is :func:`controllability_dict` of the analysis.
    """
    points = _check_points(points)
    measured = scenario.reference.start == "measured"
    if measured:  # Proposition 1 is about f(t): analyse the Lemma 1 reference of f
        scenario = scenario.with_reference(start="reference")
    reference = plan_scenario(scenario)
    warnings = list(reference.warnings)
    if measured:
        warnings.append("start = 'measured': analysed along the Lemma 1 reference of f(t) "
                        "from [reference] x1, v1 (the coast and join of the simulated "
                        "reference have no gap formula to differentiate)")
    try:
        result = analyze_controllability(reference, points, window=window,
                                         sliding_points=min(SLIDING_WINDOWS, points))
    except ComputationError as exc:  # the Gramian failed: keep C1-C3 and det Gamma
        pw = pointwise_controllability(reference.coefficients, reference.gap,
                                       np.linspace(0.0, reference.duration, points))
        raise ComputationError(str(exc), partial=pointwise_dict(
            pw, name=scenario.name, warnings=warnings, gramian_error=str(exc))) from None
    scaled = scaled_gramians(reference, result, sliding=out is not None)
    d = controllability_dict(result, scaled=scaled, warnings=tuple(warnings),
                             name=scenario.name)
    if out is not None:
        write_controllability_report(scenario, reference, result, out, scaled=scaled,
                                     cross_check=cross_check, stem=stem)
    return reference, result, scaled, d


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
        From :func:`~lti_microbots.controllability.pointwise_controllability`.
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
    from .json_units import CONTROLLABILITY_UNITS, units_for

    controllable, verdict = _pointwise_verdict(pw, gramian_error)
    gaps = pw.critical_gaps
    out = {
        "t": np.asarray(pw.t, float).tolist(),
        "det": [_finite_or_none(v) for v in np.asarray(pw.det, float)],
        "det_closed_form": [_finite_or_none(v) for v in np.asarray(pw.det_closed_form, float)],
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
    """Readable form of :func:`pointwise_dict` (C1-C3, det Gamma, rank, verdict)."""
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
    lines.append(f"rank Gamma(t): {min(d['rank'])} to {max(d['rank'])}")
    lines.append("verdict: " + d["verdict"])
    if d["warnings"]:
        lines.append("warnings:")
        lines += [f"  - {w}" for w in d["warnings"]]
    return "\n".join(lines) + "\n"


def _identical_robots_dict(scenario: Scenario, points: int) -> dict:
    """The answer for identical robots: no reference (Lemma 1), C2 fails."""
    T = scenario.simulation.duration
    pw = pointwise_controllability(scenario.coefficients, scenario.gap,
                                   np.linspace(0.0, T, points))
    return pointwise_dict(pw, name=scenario.name, warnings=[
        "identical robots: chi3 = chi4 = 0, Lemma 1 plans no reference, so C1-C3, det Gamma "
        "and its rank are evaluated along the gap f(t) of [gap] (Gamma(t) depends on f only)"])


def _emit(obj) -> None:
    emit_json(obj)


def plan_command(args) -> int:
    """``lti-microbots plan SCENARIO [--json] [--out DIR] [--points N]``."""
    scenario = load_scenario(args.scenario)
    points = _check_points(getattr(args, "points", 501))
    reference = plan_scenario(scenario)
    u_max = scenario.controller.u_max
    if args.json:
        _emit(plan_dict(reference, points, name=scenario.name, u_max=u_max))
    else:
        sys.stdout.write(plan_text(reference, points, name=scenario.name, u_max=u_max))
    if args.out:
        write_plan_report(scenario, reference, args.out, points, stem=scenario.name)
    return 0


def controllability_command(args) -> int:
    """``lti-microbots controllability SCENARIO [--json] [--out DIR] [--points N] [--window S]``."""
    scenario = load_scenario(args.scenario)
    points = _check_points(getattr(args, "points", 501))
    failed = None
    if identical_robots(scenario.coefficients):  # an answer (C2 fails), exit 0
        d = _identical_robots_dict(scenario, points)
    else:
        try:
            _, result, scaled, d = controllability_report(
                scenario, points=points, window=getattr(args, "window", None), out=args.out,
                stem=scenario.name)
        except ComputationError as exc:
            if not (isinstance(exc.partial, dict) and "conditions" in exc.partial):
                raise
            d, failed = exc.partial, str(exc)
    if "gramian_error" in d:  # no Gramian: the pointwise answer, JSON file with --out
        if args.json:
            _emit(d)
        else:
            sys.stdout.write(pointwise_text(d))
        if args.out:
            write_json(output_path(prepare_out(args.out), scenario.name, "controllability",
                                   "json"), d)
        if failed is None:
            return 0
        sys.stderr.write(" ".join(f"lti-microbots: failed: {failed}".split()) + "\n")
        return 1
    if args.json:
        _emit(d)
    else:
        sys.stdout.write(controllability_text(result, scaled=scaled, warnings=d["warnings"],
                                              name=scenario.name))
    return 0
