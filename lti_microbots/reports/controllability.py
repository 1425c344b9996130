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
* :func:`controllability_report`: plan, analyse and write one scenario.

The computations (planning, the open-loop replay, scaled Gramians, the
cross-check) are in :mod:`lti_microbots.studies.controllability`; the
subcommands in :mod:`lti_microbots.cli.commands`.

JSON never holds NaN or infinity: a reference that is not finite is refused
with :class:`~lti_microbots.base.errors.InputError`; a condition number of a
numerically singular Gramian is written as ``null``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..base.errors import ComputationError, InputError
from ..ltv.controllability import (
    ControllabilityResult,
    analyze_controllability,
    det_gamma_scale,
    pointwise_controllability,
)
from ..planning.trajectory import Reference
from ..scenario.load import Scenario
from ..studies.controllability import (
    MM_SCALING,
    ScaledGramians,
    default_replay_horizon,
    frozen_growth_rate,
    gramian_cross_check,
    plan_scenario,
    replay_open_loop,
    scaled_gramians,
)
from .gramian import (
    cross_check_agreement,
    cross_check_json,
    gramian_json,
    gramian_verdict,
    sliding_json,
    sliding_range,
)
from .markdown import markdown_table
from .outputs import DOCS, output_path, prepare_out, write_json, write_text
from .plan import (  # noqa: F401 - plan_text, write_plan_report re-exported
    _figure,
    _save_titled,
    check_points,
    coefficients_markdown,
    initial_state_markdown,
    plan_dict,
    plan_text,
    plot_input,
    plot_reference,
    write_plan_report,
)
from .pointwise import (  # noqa: F401
    identical_robots_dict,
    pointwise_dict,
    pointwise_text,
    rank_line,
)

__all__ = [
    "SLIDING_WINDOWS",
    "UNRESOLVED_HINT",
    "controllability_dict",
    "controllability_text",
    "plot_det",
    "plot_gramians",
    "write_controllability_report",
    "controllability_report",
]

#: Sliding windows of the controllability command: ``min(SLIDING_WINDOWS, N)``.
SLIDING_WINDOWS = 41


def controllability_dict(result: ControllabilityResult, *, scaled: ScaledGramians | None = None,
                         warnings=None, name: str | None = None, ivp_method: str = "LSODA",
                         cross_check: list | None = None) -> dict:
    """JSON object of ``lti-microbots controllability`` (docs/contract.md section 3, plus extras).

    Parameters
    ----------
    result : ControllabilityResult
        From :func:`~lti_microbots.ltv.controllability.analyze_controllability`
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
        "gramian": dict(gramian_json(result.gramian), ivp_method=ivp_method,
                        units="SI: x = [m, m, m/s, m/s], u in T/m"),
        "name": name,
        "reasons": dict(result.conditions.reasons),
        "rank": [int(r) for r in result.rank],
        "det_relative_difference": rel.tolist(),
        "sliding": dict(sliding_json(result.sliding), window=float(result.window)),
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
              "gramian": gramian_json(scaled.gramian)}
        if scaled.sliding is not None:
            sc["sliding"] = sliding_json(scaled.sliding)
        out["scaling"] = sc
    if cross_check is not None:
        out["gramian_cross_check"] = cross_check
    from ..base.json_units import CONTROLLABILITY_UNITS, units_for

    out["units"] = units_for(out, CONTROLLABILITY_UNITS)
    return out


def controllability_text(result: ControllabilityResult, *, scaled: ScaledGramians | None = None,
                         warnings=(), name: str = "", nonlinear: dict | None = None) -> str:
    """Readable summary of Proposition 1 along the reference (gaps in mm).

    Parameters
    ----------
    result : ControllabilityResult
        The SI analysis.
    scaled : ScaledGramians, optional
        The Gramians in mm and mm/s.
    warnings : sequence of str
        The planner's warnings.
    name : str
        Scenario name.
    nonlinear : dict, optional
        The command's object with ``accessibility`` and ``invariants``
        (:func:`lti_microbots.reports.nonlinear.add_nonlinear_keys`): adds
        their section.

    Returns
    -------
    str
        C1-C3, det Gamma, rank, critical gaps [mm], Gramians, verdict, one per line.
    """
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
    lines.append(rank_line(result.rank, result.conditions.satisfied["C3"]))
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
    if not g.all_resolved:
        lines.append(UNRESOLVED_HINT)
    lines.append(f"sliding windows of {result.window:.4g} s ({len(result.sliding.windows)}): "
                 f"condition number {sliding_range(result.sliding)}")
    if warnings:
        lines.append("planner warnings:")
        lines += [f"  - {w}" for w in warnings]
    text = "\n".join(lines) + "\n"
    return text + (_nonlinear_lines(nonlinear, result) if nonlinear else "")


def _nonlinear_lines(d: dict, result: ControllabilityResult) -> str:
    """The nonlinear section, set against Silverman-Meadows and the Gramian of ``result``."""
    from .nonlinear import nonlinear_text

    c3 = result.conditions.satisfied["C3"]
    linear = (f"rank Gamma(t) {int(result.rank.min())} to {int(result.rank.max())} at the "
              f"{result.rank.size} samples, C3 {'holds' if c3 else 'fails'}; "
              + gramian_verdict(result.gramian))
    return nonlinear_text(d["accessibility"], d["invariants"], linear=linear,
                          linear_controllable=bool(np.all(result.gramian.resolved)))


# ---------------------------------------------------------------------------
# figures (matplotlib Figure objects on an Agg canvas: no global pyplot state)


@DOCS
def plot_det(result: ControllabilityResult, path, *, title: str = "") -> Path:
    """|det Gamma(t)| numeric and closed form (13), log axis, and their relative difference.

    Parameters
    ----------
    result : ControllabilityResult
        The analysis (det in SI units).
    %(png)s
    title : str
        Figure title (default "Determinant of the Silverman-Meadows matrix").

    %(png_written)s
    """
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
    return _save_titled(fig, path, title or "Determinant of the Silverman-Meadows matrix")


@DOCS
def plot_gramians(result: ControllabilityResult, scaled: ScaledGramians | None, path, *,
                  title: str = "") -> Path:
    """Sliding-window Gramian eigenvalues (SI and scaled, log axes) and condition numbers.

    Parameters
    ----------
    result : ControllabilityResult
        The SI analysis with its sliding windows.
    scaled : ScaledGramians or None
        The same in mm and mm/s (a third panel when it has sliding windows).
    %(png)s
    title : str
        Figure title (default "Gramians over sliding windows").

    %(png_written)s
    """
    rows = 3 if scaled is not None and scaled.sliding_t is not None else 2
    fig, axes = _figure(rows, height=2.6)
    t = result.sliding_t
    h = result.window
    _eigenvalue_panel(axes[0], t, result, "eigenvalue, SI\n[m^2 or (m/s)^2 per (T/m)^2 s]",
                      f"reachability Gramian W(t, t + {h:.3g} s), state in m, m/s")
    cond_ax = axes[-1]
    cond_ax.semilogy(t, result.sliding_condition, "k.-",
                     label="condition number, SI (gaps: not resolved)")
    if rows == 3:
        _eigenvalue_panel(axes[1], t, scaled, "eigenvalue, mm\n[mm^2 or (mm/s)^2 per (T/m)^2 s]",
                          "same, state in mm and mm/s (uniform scaling: eigenvalues x 1e6)")
        cond_ax.semilogy(t, scaled.sliding_condition, "m--", label="condition number, mm")
    cond_ax.set_ylabel("condition number [-]")
    cond_ax.set_xlabel(f"window start t [s] (window length {h:.3g} s)")
    cond_ax.legend(loc="best", fontsize=8)
    return _save_titled(fig, path, title or "Gramians over sliding windows")


def _eigenvalue_panel(ax, t, gramians, ylabel: str, title: str) -> None:
    """Sliding-window eigenvalues of ``gramians`` on a log axis, each where it is resolved.

    ``gramians`` is a ControllabilityResult or ScaledGramians: its
    ``sliding_eigenvalues`` and, when it has them, the ``sliding`` windows'
    ``resolved`` flags (else every positive eigenvalue is drawn).
    """
    colors = ("tab:blue", "tab:orange", "tab:green", "tab:red")
    ev = np.asarray(gramians.sliding_eigenvalues)
    ok = np.asarray(gramians.sliding.resolved) if gramians.sliding is not None else ev > 0
    for k in range(ev.shape[1]):
        ax.semilogy(t, np.where(ok[:, k] & (ev[:, k] > 0), ev[:, k], np.nan), ".-",
                    color=colors[k], label=f"eigenvalue {k + 1} (resolved)")
    ax.set_ylabel(ylabel, fontsize=8)
    ax.legend(loc="best", fontsize=7, ncol=4)
    ax.set_title(title, fontsize=9)


# ---------------------------------------------------------------------------
# Markdown reports


def _cross_check_md(runs_si, runs_mm) -> str:
    """Markdown table of the cross-check runs, SI rows then mm rows."""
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
    scenario : Scenario
        The scenario analysed.
    reference : Reference
        Its reference.
    result : ControllabilityResult
        The analysis (SI units).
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

    Returns
    -------
    list of Path
        The JSON and Markdown files, then the four figures.
    """
    out = prepare_out(out)
    name = scenario.name
    if scaled is None or scaled.sliding_t is None:
        scaled = scaled_gramians(reference, result)
    runs_si = (cross_check_json(gramian_cross_check(reference, main=result.gramian))
               if cross_check else None)
    runs_mm = (cross_check_json(gramian_cross_check(reference, MM_SCALING, main=scaled.gramian,
                                                    runs=(("LSODA", 1e-13), ("DOP853", 1e-10))))
               if cross_check else None)
    d = _nonlinear(controllability_dict(result, scaled=scaled, warnings=reference.warnings,
                                        name=name, cross_check=runs_si), reference, result)
    if runs_mm is not None:
        d["gramian_cross_check_mm"] = runs_mm
    growth = frozen_growth_rate(reference)
    if replay_horizon is None:
        replay_horizon = default_replay_horizon(reference, growth)
    replay = replay_open_loop(reference, replay_horizon)
    plan = plan_dict(reference, result.t.size, name=name, u_max=scenario.controller.u_max)
    d["plan"] = {k: plan[k] for k in ("residual_max", "x_r0", "max_abs_ur", "u_max")}
    d["replay"] = {"horizon": replay.horizon,
                   "max_abs_error": replay.max_abs_error.tolist(),
                   "max_rel_error": replay.max_rel_error.tolist()}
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
    md = (_reference_markdown(scenario, reference, result, plan, replay, growth, files[0].name,
                              figs)
          + _proposition_markdown(reference, result, d, figs[2])
          + _gramians_markdown(result, scaled, runs_si, runs_mm, figs[3])
          + _closing_markdown(scenario, result, d))
    write_text(files[1], "\n".join(md))
    return files + figs


def _reference_markdown(scenario: Scenario, reference: Reference,
                        result: ControllabilityResult, plan: dict, replay, growth: float,
                        json_name: str, figs: list[Path]) -> list[str]:
    """Title, coefficients and the Lemma 1 reference with the checks of the plan."""
    c = reference.coefficients
    T = reference.duration
    f = reference.gap(result.t)
    return [f"# Controllability along the reference: scenario `{scenario.name}`\n",
            f"{scenario.description}\n",
            "Paper sections III (Proposition 1) and IV (Lemma 1) "
            f"({result.t.size} samples on [0, {T:.6g}] s; "
            f"the data are in `{json_name}`, SI units).\n",
            "## Coefficients\n", coefficients_markdown(scenario),
            "## Reference (Lemma 1)\n", initial_state_markdown(scenario, reference),
            f"\nGap f(t): {f.min() * 1e3:.4g} to {f.max() * 1e3:.4g} mm"
            + (f" (contact at r1 + r2 = {c.contact_distance * 1e3:.4g} mm)"
               if c.contact_distance > 0 else "") + ".\n",
            "Checks of the plan:\n",
            f"- largest relative residual of (6) along (x_r, u_r), on 10001 points: "
            f"**{plan['residual_max']:.3g}**;",
            f"- independent replay: (6) integrated by solve_ivp (LSODA, rtol 1e-12) from "
            f"x_r(0) with u = u_r(t) over [0, {replay.horizon:.3g}] s stays on x_r(t) to a "
            f"relative {np.max(replay.max_rel_error):.2g}"
            + (f" (the open loop is only marginally stable, its frozen-time A(t) has "
               f"eigenvalues up to {growth:.3g} 1/s, so a longer replay drifts away by "
               "amplified rounding, not by a planning error).\n"
               if replay.horizon < T else
               f" over the whole horizon (frozen-time eigenvalues of A(t) up to "
               f"{growth:.3g} 1/s).\n"),
            f"![gap, positions and velocities]({figs[0].name})\n",
            f"Reference input u_r(t) of (16): |u_r| <= {plan['max_abs_ur']:.4g} T/m"
            + (f" against u_max = {scenario.controller.u_max:.3g} T/m"
               if scenario.controller.u_max is not None else "") + ".\n",
            f"![reference input]({figs[1].name})\n",
            "Planner warnings:\n",
            "\n".join(f"- {w}" for w in reference.warnings) or "None.", ""]


def _proposition_markdown(reference: Reference, result: ControllabilityResult, d: dict,
                          det_figure: Path) -> list[str]:
    """Proposition 1: C1-C3, det Gamma against (13), the critical gaps of (9)."""
    det = np.abs(result.det)
    i_min = int(np.argmin(det))
    rel = np.asarray(d["det_relative_difference"])
    scale = det_gamma_scale(reference.coefficients, reference.gap.jet(result.t, 1))
    rows = [[k, "holds" if result.conditions.satisfied[k] else "**fails**",
             result.conditions.reasons[k].replace("|", "\\|")] for k in ("C1", "C2", "C3")]
    return ["## Proposition 1\n",
            markdown_table(["condition", "status", "reason"], rows),
            f"\ndet Gamma(t) from the Silverman-Meadows recursion (exact jets of A(t), no "
            f"finite differences) against the closed form (13): largest relative "
            f"difference **{rel.max():.2g}**. Smallest |det Gamma| = {det[i_min]:.4g} "
            f"(SI) at t = {result.t[i_min]:.4g} s. Smallest ratio of |det Gamma| to the "
            f"size of the terms of (13): {np.min(det / scale):.3g} (1 means no "
            "cancellation; C3 fails where it falls below 1e-9 or det changes sign). "
            "Rank of Gamma(t): "
            f"{int(result.rank.min())} to {int(result.rank.max())}.\n",
            f"![det Gamma]({det_figure.name})\n",
            "### Critical gaps\n",
            _critical_gaps_markdown(reference, result)]


def _critical_gaps_markdown(reference: Reference, result: ControllabilityResult) -> str:
    """The constant gaps solving (9) (det Gamma = 0), set against the reference's range."""
    c = reference.coefficients
    gaps = result.critical_gaps
    if gaps == "all":
        return "Every constant gap solves (9) (chi2 chi4 = 0 and chi1 chi3^2 = 0).\n"
    if gaps:
        f = reference.gap(result.t)
        return ("Constant gaps f* with det Gamma = 0, from (9) with f' = 0, i.e. "
                "chi2 chi4 f^5 = 4 chi1 chi3^2: "
                + ", ".join(f"**f* = {g * 1e3:.5g} mm**" for g in gaps)
                + f". The reference stays between {f.min() * 1e3:.4g} and "
                f"{f.max() * 1e3:.4g} mm, away from it; a reference held at f = f* would "
                "lose controllability of (8) at every instant (C3 fails).\n")
    return ("None: (9) has no constant positive solution "
            + ("(chi3 = 0: it reduces to chi2 chi4 f^5 = 0)."
               if c.same_sensitivity else "(chi2 chi4 and chi1 chi3^2 differ in sign).")
            + "\n")


def _gramians_markdown(result: ControllabilityResult, scaled: ScaledGramians, runs_si, runs_mm,
                       gramian_figure: Path) -> list[str]:
    """The whole-horizon Gramians (SI and mm), their verdict and cross-check, sliding windows."""
    g, gs = result.gramian, scaled.gramian
    md = ["## Gramians\n"]
    md.append(markdown_table(
        ["Gramian on [0, T]", "eigenvalues (ascending)", "condition number", "digits resolved"],
        [["SI (m, m/s)", ", ".join(g.eigenvalue_texts()), g.condition_text(),
          ", ".join(f"{v:.1f}" for v in g.eigenvalue_digits)],
         ["mm (mm, mm/s)", ", ".join(gs.eigenvalue_texts()), gs.condition_text(),
          ", ".join(f"{v:.1f}" for v in gs.eigenvalue_digits)]]))
    md.append(
        "\nReachability Gramian W(0, T) = int Phi(T, s) B B^T Phi(T, s)^T ds of (8), computed "
        "in factored form W = L L^T (transition matrix by LSODA at rtol "
        f"{g.rtol:.0e}, composite Gauss-Legendre quadrature; `lti_microbots.ltv.gramians`), so it "
        "is symmetric positive semidefinite by construction and its eigenvalues are never "
        "negative. Each eigenvalue carries an error bound from the integration (a second "
        "pass at 10 x rtol), the quadrature and rounding; it is *resolved* when the bound is "
        "below a tenth of it, and the condition number is a number only when every "
        "eigenvalue is resolved (the JSON key `gramian` is the SI row, with `null` for an "
        "unresolved eigenvalue).\n")
    md.append(f"**Verdict: {gramian_verdict(g)}.**\n")
    if runs_si is not None:
        md += _cross_check_paragraphs(g, gs, runs_si, runs_mm)
    sl = result.sliding
    md.append(
        f"\nSliding windows W(t, t + {result.window:.3g} s), {len(sl.windows)} window starts "
        f"(LSODA at rtol {sl.windows[0].rtol:.0e}, each window integrated on its own, "
        f"factored): condition number {sliding_range(sl)} (SI), "
        f"{sliding_range(scaled.sliding)} (mm); digits resolved "
        f"{np.min(sl.digits):.1f} to {np.max(sl.digits):.1f}. Every eigenvalue of every "
        f"window resolved: {'yes' if np.all(sl.resolved) else 'no'}.\n")
    md.append(f"![sliding-window Gramians]({gramian_figure.name})\n")
    return md


def _cross_check_paragraphs(g, gs, runs_si: list, runs_mm: list) -> list[str]:
    """The cross-check table of the Gramians ``g`` (SI), ``gs`` (mm) and whether the runs agree."""
    bad = cross_check_agreement(gramian_json(g), runs_si)
    bad_mm = cross_check_agreement(gramian_json(gs), runs_mm)
    md = ["Cross-check of the whole-horizon Gramian with other integrators and tolerances "
          "(mm rows are in mm units, i.e. 1e6 times SI). Each run states its own "
          "resolution; an unresolved eigenvalue is shown by its upper bound:\n",
          _cross_check_md(runs_si, runs_mm)]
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
    return md


def _closing_markdown(scenario: Scenario, result: ControllabilityResult, d: dict) -> list[str]:
    """The nonlinear section (accessibility, invariant) and how to regenerate the report."""
    import shlex

    again = shlex.quote(scenario.source or scenario.name)  # a file path or a built-in name
    return ["## Nonlinear (6): accessibility and the input-free invariant\n",
            "```\n" + _nonlinear_lines(d, result) + "```\n",
            "## How to regenerate\n",
            f"`lti-microbots controllability {again} --out DIR` or "
            "`python analysis/controllability_reports.py --out reports`.\n"]


# ---------------------------------------------------------------------------
# end to end and the subcommands


def _nonlinear(d: dict, reference: Reference, result) -> dict:
    """``d`` with ``accessibility`` and ``invariants`` along the reference at result's samples."""
    from .nonlinear import add_nonlinear_keys

    t = np.asarray(result.t, float)
    return add_nonlinear_keys(d, reference.coefficients, t, reference.state(t),
                              reference.input(t), sm_rank=result.rank)


#: What to try when an eigenvalue of the Gramian is not resolved.
UNRESOLVED_HINT = ("to resolve it, try: the scaled Gramian (states in mm, mm/s) or your own "
                   "`scaling` in lti_microbots.ltv.gramians.controllability_gramian; a smaller "
                   "rtol (1e-12); a shorter horizon or --window (fewer decades of drag "
                   "between the ends); a gap that stays away from the critical gaps")


def controllability_report(scenario: Scenario, *, points: int = 501, window=None, out=None,
                           cross_check: bool = True, stem: str | None = None, progress=None):
    """Plan, analyse and (with ``out``) write the report of one scenario.

    Parameters
    ----------
    scenario : Scenario
        The scenario (``start = "measured"`` is analysed along the Lemma 1
        reference of its gap).
    points : int
        N >= 2 samples on ``[0, duration]``.
    window : float, optional
        Sliding Gramian window [s] (default duration / 10).
    out : path, optional
        Directory of the report (none written when omitted).
    cross_check : bool
        With ``out``: also the Gramian cross-check by other integrators.
    stem : str, optional
        File name prefix (sanitised); None: the bare names.
    progress : callable, optional
        Called with the name of each step (:mod:`lti_microbots.base.progress`).

    Raises
    ------
    InputError
        ``points < 2``, or a reference that is not finite.
    ComputationError
        The Gramian failed; ``partial`` is :func:`pointwise_dict` (C1-C3,
        det Gamma) with ``gramian_error``.

    Returns
    -------
    (Reference, ControllabilityResult, ScaledGramians, dict)
        The dict is :func:`controllability_dict` of the analysis.
    """
    points = check_points(points)
    measured = scenario.reference.start == "measured"
    if measured:  # Proposition 1 is about f(t): analyse the Lemma 1 reference of f
        scenario = scenario.with_reference(start="reference")
    from ..base.progress import report

    report(progress, "planning the reference")
    reference = plan_scenario(scenario)
    warnings = list(reference.warnings)
    if measured:
        warnings.append("start = 'measured': analysed along the Lemma 1 reference of f(t) "
                        "from [reference] x1, v1 (the coast and join of the simulated "
                        "reference have no gap formula to differentiate)")
    try:
        report(progress, "det Gamma, C1-C3, Gramians")
        result = analyze_controllability(reference, points, window=window,
                                         sliding_points=min(SLIDING_WINDOWS, points))
    except ComputationError as exc:  # the Gramian failed: keep C1-C3 and det Gamma
        pw = pointwise_controllability(reference.coefficients, reference.gap,
                                       np.linspace(0.0, reference.duration, points))
        partial = pointwise_dict(pw, name=scenario.name, warnings=warnings,
                                 gramian_error=str(exc))
        raise ComputationError(str(exc), partial=_nonlinear(partial, reference, pw)) from None
    report(progress, "scaled Gramians")
    scaled = scaled_gramians(reference, result, sliding=out is not None)
    d = controllability_dict(result, scaled=scaled, warnings=tuple(warnings),
                             name=scenario.name)
    report(progress, "Lie brackets and invariants")
    _nonlinear(d, reference, result)
    if out is not None:
        report(progress, "writing the report")
        write_controllability_report(scenario, reference, result, out, scaled=scaled,
                                     cross_check=cross_check, stem=stem)
    return reference, result, scaled, d
