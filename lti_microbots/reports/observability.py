"""Observability reports: JSON summary, Markdown section, figure and files.

Renders :class:`lti_microbots.estimation.observability.ObservabilityAnalysis` (reports
layer); :func:`observability_report` analyses a scenario and builds the JSON
object of the ``observability`` command (:func:`lti_microbots.cli.commands.observability`).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..base.json_units import OBSERVABILITY_UNITS, units_for
from ..base.jsonable import finite_or_none
from ..estimation.filter_design import (
    FilterDesign,
    ObserverOptions,
    design_filter,
    observer_options,
)
from ..estimation.measurement import MEASUREMENT_MODELS
from ..estimation.observability import (
    ObservabilityAnalysis,
    analyze_observability,
    observer_warnings,
    std_mm_text,
)
from ..planning.trajectory import plan_reference
from .markdown import markdown_table
from .outputs import DOCS, agg_figure, output_path, prepare_out, save_figure, write_json, write_text

__all__ = ["observability_dict", "observability_verdict", "observability_markdown",
           "plot_observability",
           "observability_report", "write_observability_files", "observability_text"]


def observability_verdict(entry: dict, min_gap: float | None = None) -> str:
    """The verdict on one measurement model, accounting for Ts and the measurement noise.

    ``no``: the dual Silverman-Meadows rank drops along the reference.
    ``not shown``: an eigenvalue of the observability Gramian is not resolved
    (the computation cannot tell it from zero: "yes" would be a guess).
    ``weakly``: resolved, but from a sliding window of samples at the
    scenario's Ts with the model's noise std the Cramer-Rao std of p1 or p2
    exceeds :data:`~lti_microbots.estimation.observability.WEAK_FRACTION` x
    the smallest reference gap (the EKF cannot place the robots).
    ``yes``: otherwise. :func:`observability_dict` then makes the verdicts
    monotone: a model that measures a function of another's outputs
    (:data:`RICHER`: centroid and single of positions, positions of full) is
    never shown better than that one.

    Parameters
    ----------
    entry : dict
        One model of :func:`observability_dict` (``observable``, ``gramian``,
        ``sliding_crlb`` [m, m, m/s, m/s]).
    min_gap : float, optional
        Smallest reference gap [m] (the weak test needs it).

    Returns
    -------
    str
        ``"yes"``, ``"weakly"``, ``"not shown"`` or ``"no"``.
    """
    from ..estimation.observability import WEAK_FRACTION

    if not entry["observable"]:
        return "no"
    g = entry.get("gramian")
    if g is not None and not all(g["resolved"]):
        return "not shown"
    if min_gap is not None and entry.get("sliding_crlb"):
        sl = np.array([[np.inf if v is None else v for v in row[:2]]
                       for row in entry["sliding_crlb"]], float)
        if np.any(sl > WEAK_FRACTION * min_gap):
            return "weakly"
    return "yes"


def observability_dict(result: ObservabilityAnalysis, min_gap: float | None = None) -> dict:
    """JSON-safe summary of an observability analysis (SI; ``None`` for infinity).

    Parameters
    ----------
    result : ObservabilityAnalysis
        What :func:`lti_microbots.estimation.observability.analyze_observability` returned.
    min_gap : float, optional
        Smallest reference gap [m], for the ``weakly`` verdict
        (:func:`observability_verdict`).

    Returns
    -------
    dict
        ``window`` [s], ``sample_time`` [s] and per model (``models[name]``)
        the rank, conditioning, noise std, ``verdict`` and, with Gramians,
        the Gramian eigenvalues (mm, mm/s), Cramer-Rao stds (SI) and warnings.
    """
    out = {"window": result.window, "sample_time": result.sample_time, "models": {}}
    for name, e in result.models.items():
        prof = e.profile
        worst, at = prof.worst()
        d = {"observable": prof.observable, "rank_min": int(prof.rank.min()),
             "rank_deficient_times": prof.deficient_times,
             "condition_max": finite_or_none(worst), "condition_max_at": at,
             "condition_median": finite_or_none(np.median(prof.condition)),
             "noise_std": e.std.tolist()}
        if e.gramian is not None:
            g = e.gramian
            d["gramian"] = {"t0": g.t0, "t1": g.t1, "scaling": [float(v) for v in g.scaling],
                            "eigenvalues": g.resolved_eigenvalues,
                            "eigenvalues_computed": [float(v) for v in g.eigenvalues],
                            "eigenvalue_upper_bounds": [float(v)
                                                        for v in g.eigenvalue_upper_bounds],
                            "resolved": [bool(v) for v in g.resolved],
                            "digits": float(g.digits),
                            "condition_number": finite_or_none(g.condition_number),
                            "condition_at_least": float(g.condition_at_least)}
            d["crlb_x0"] = [finite_or_none(v) for v in e.crlb_x0]
            lo, hi = e.crlb_x0_bounds.lower, e.crlb_x0_bounds.upper
            d["crlb_x0_bounds"] = [[finite_or_none(a), finite_or_none(b)]
                                   for a, b in zip(lo, hi, strict=True)]
            d["warnings"] = list(e.warnings)
            d["info_condition_x0"] = finite_or_none(e.info_condition_x0)
            d["sliding_t0"] = [float(v) for v in result.starts]
            d["sliding_crlb"] = [[finite_or_none(v) for v in row] for row in e.sliding_crlb]
            d["sliding_condition"] = [finite_or_none(v) for v in e.sliding_condition]
        d["verdict"] = observability_verdict(d, min_gap)
        out["models"][name] = d
    _monotone_verdicts(out["models"])
    return out


#: Each model's richer model: it measures a linear function of what the richer one measures,
#: with the same noise per output, so its information is no larger (Loewner order).
RICHER = {"centroid": "positions", "single": "positions", "positions": "full"}
_RANK = {"yes": 0, "weakly": 1, "not shown": 2, "no": 3}


def _monotone_verdicts(models: dict) -> None:
    """A model cannot be shown better observable than one that measures more (RICHER)."""
    for name in ("positions", "centroid", "single"):
        richer = models.get(RICHER[name])
        e = models.get(name)
        if e is None or richer is None or _RANK[richer["verdict"]] <= _RANK[e["verdict"]]:
            continue
        rs, es = np.asarray(richer["noise_std"], float), np.asarray(e["noise_std"], float)
        floor = {"centroid": 0.5 * np.hypot(rs[0], rs[1]) if rs.size >= 2 else np.inf,
                 "single": rs[0], "positions": max(rs[0], rs[1]) if rs.size >= 2 else np.inf
                 }[name]
        if not np.all(es >= floor * (1 - 1e-12)):  # it may then know more: no order
            continue
        if richer["verdict"] in ("not shown", "no"):
            e["verdict"] = richer["verdict"]
            e["verdict_reason"] = (f"'{RICHER[name]}' measures more (with the same noise) and "
                                   f"is {richer['verdict']}")


def observability_markdown(name: str, result: ObservabilityAnalysis,
                           plot: str | None = None, min_gap: float | None = None) -> str:
    """Markdown section for one scenario: rank, conditioning, Gramian, Cramer-Rao bounds.

    Parameters
    ----------
    name : str
        Scenario name (the section title).
    result : ObservabilityAnalysis
        The analysis.
    plot : str, optional
        Relative path of the figure to embed.
    min_gap : float, optional
        Smallest reference gap [m], for the ``weakly`` verdict.

    Returns
    -------
    str
        The section (stds in mm and mm/s).
    """
    d = observability_dict(result, min_gap)
    rows = []
    for model, e in d["models"].items():
        row = [f"`{model}`", ", ".join(f"{v:.3g}" for v in e["noise_std"]),
               e["verdict"] if e["verdict"] == "yes" else f"**{e['verdict']}**",
               f"{e['rank_min']}",
               e["rank_deficient_times"], _fmt_g(e["condition_median"]),
               f"{_fmt_g(e['condition_max'])} at {e['condition_max_at']:.3g} s"]
        if "crlb_x0" in e:
            crlb = e["crlb_x0"]
            sl = np.array([[np.nan if v is None else v for v in r] for r in e["sliding_crlb"]])
            worst = np.max(np.where(np.isnan(sl[:, :2]), np.inf, sl[:, :2]), axis=1)
            k = int(np.argmax(worst))
            row += [", ".join(std_mm_text(v) for v in crlb[:2]) + " mm; "
                    + ", ".join(std_mm_text(v) for v in crlb[2:]) + " mm/s",
                    ", ".join(std_mm_text(v) for v in sl[k, :2]) + f" mm at t0 = "
                    f"{e['sliding_t0'][k]:.3g} s",
                    ", ".join(std_mm_text(v) for v in np.nanmin(
                        np.where(np.isnan(sl[:, :2]), np.inf, sl[:, :2]), axis=0)) + " mm",
                    " ".join(f"{v:.3g}" if ok else f"not resolved (< {b:.2g})" for v, ok, b in
                             zip(e["gramian"]["eigenvalues_computed"], e["gramian"]["resolved"],
                                 e["gramian"]["eigenvalue_upper_bounds"], strict=True))]
        rows.append(row)
    header = ["model", "noise std (SI)",
              f"observable along the reference at Ts = {d['sample_time'] * 1e3:.3g} ms", "min rank",
              "rank deficient at", "equilibrated cond O(t), median",
              "equilibrated cond O(t), worst (at)"]
    if rows and len(rows[0]) > len(header):
        header += ["CRLB std of x(0) from all samples of [0, T]",
                   f"CRLB std of p1, p2 from a {d['window']:.3g} s window: worst (start)",
                   "... best", "Gramian eigenvalues on [0, T] (states in mm, mm/s)"]
    lines = [f"## {name}", "", markdown_table(header, rows),
             "`observable`: `no` the rank drops; `not shown` a Gramian eigenvalue is not "
             "resolved; `weakly` the Cramer-Rao std of p1 or p2 from a window of samples at "
             "this Ts and noise exceeds 0.1 x the smallest gap; `yes` otherwise. The "
             "eigenvalues' `resolved` flag comes from two integrations agreeing "
             "(docs/gramians.md), "
             "not from an a-priori bound, and it is per model: an eigenvalue far below its "
             "largest (a ratio under 1e-17) can pass for one model and fail for another. A "
             "model that measures a function of another's outputs (centroid, single: of "
             "positions) carries no more information, so it is never shown better.", ""]
    if plot:
        lines += [f"![observability {name}]({plot})", ""]
    return "\n".join(lines) + "\n"


def _fmt_g(v, digits=3):
    return "inf" if v is None else f"{v:.{digits}g}"


def plot_observability(name: str, result: ObservabilityAnalysis, path) -> None:
    """Equilibrated condition of O(t) and sliding Cramer-Rao std of the positions, per model.

    Parameters
    ----------
    name : str
        Scenario name (the title).
    result : ObservabilityAnalysis
        The analysis.
    path : str or Path
        PNG file to write (atomically, :func:`lti_microbots.reports.outputs.save_figure`).
    """
    fig = agg_figure((7.5, 7.5))
    axes = fig.subplots(2, 1, sharex=True)
    for model, e in result.models.items():
        prof = e.profile
        cond = np.where(np.isfinite(prof.condition), prof.condition, np.nan)
        line, = axes[0].semilogy(prof.t, cond, lw=1.2, label=model)
        bad = prof.rank < prof.n
        if bad.any():
            axes[0].plot(prof.t[bad], np.full(int(bad.sum()), 1.0), "x", ms=3,
                         color=line.get_color(), label=f"{model}: rank deficient (plotted at 1)")
        if e.sliding_crlb is not None:
            crlb = np.where(np.isfinite(e.sliding_crlb), e.sliding_crlb, np.nan) * 1e3
            axes[1].semilogy(result.starts, crlb[:, 0], "-o", ms=3, color=line.get_color(),
                             label=f"{model}: p1")
            axes[1].semilogy(result.starts, crlb[:, 1], "--s", ms=3, color=line.get_color(),
                             label=f"{model}: p2")
    vf = " (state augmented with vf)" if result.estimate_vf else ""
    axes[0].set_ylabel("equilibrated cond O(t)")
    axes[0].set_title(f"{name}: observability of (8) along the reference{vf}")
    axes[1].set_ylabel("Cramer-Rao std of p(t0) [mm]")
    axes[1].set_xlabel(f"time t; window start t0 (window {result.window:.3g} s) [s]")
    for a in axes:
        a.grid(alpha=0.3, which="both")
        a.legend(fontsize=7, loc="best")
    fig.tight_layout()
    save_figure(fig, path, dpi=110)


def observability_report(scenario, *, measure: str | None = None,
                         measure_std: float | None = None, points: int = 501,
                         window: float | None = None) -> tuple[ObservabilityAnalysis, dict]:
    """Observability of the scenario's reference and the JSON object of ``observability``.

    Plans the reference (:func:`lti_microbots.planning.trajectory.plan_reference`),
    builds each measurement model as the EKF would (the scenario's
    ``[observer]`` options for its own model) and analyses them at the
    scenario's sample time
    (:func:`lti_microbots.estimation.observability.analyze_observability`).

    Parameters
    ----------
    scenario : lti_microbots.scenario.load.Scenario
        A two-robot scenario.
    measure : str, optional
        One measurement model of :data:`lti_microbots.estimation.measurement.MEASUREMENT_MODELS`
        (default: all of them).
    measure_std : float, optional
        Measurement noise std [m] (default: the noise rule of
        :func:`lti_microbots.estimation.filter_design.design_filter`).
    points : int, optional
        Times along [0, T] where rank and condition are evaluated (default 501).
    window : float, optional
        Length [s] of the sliding Cramer-Rao window (default: the analysis's).

    Returns
    -------
    result : ObservabilityAnalysis
        The analysis.
    obj : dict
        :func:`observability_dict` plus ``t`` [s], per model ``rank`` and
        ``condition`` at every time, ``warnings`` and ``units``.

    Raises
    ------
    InputError
        A bad model or std.
    """
    s = scenario
    names = [measure] if measure else list(MEASUREMENT_MODELS)
    plan_ts = s.simulation.sample_time
    ref = plan_reference(s.coefficients, s.gap, x1_0=s.reference.x1, v1_0=s.reference.v1,
                         duration=s.simulation.duration, u_max=s.controller.u_max)
    options = (observer_options(s.extensions["observer"]) if "observer" in s.extensions
               else ObserverOptions())
    models = [design_filter(s, None, measure=n, measure_std=measure_std,
                            options=options if n == (options.model or "full") else
                            ObserverOptions()).measurement for n in names]
    res = analyze_observability(ref, models, sample_time=plan_ts, points=points, window=window)
    min_gap = float(np.min(ref.gap.jet(res.t, 0)[0]))
    out = observability_dict(res, min_gap)
    out["min_gap"] = min_gap
    out["t"] = res.t.tolist()
    for name, e in res.models.items():
        out["models"][name]["rank"] = e.profile.rank.tolist()
        out["models"][name]["condition"] = [finite_or_none(v) for v in e.profile.condition]
    out["warnings"] = [w for m in models for w in observer_warnings(
        ref, FilterDesign(m, plan_ts, (0.0, 0.0)))]
    out["warnings"] += [w for e in out["models"].values() for w in e.get("warnings", [])]
    out["units"] = units_for(out, OBSERVABILITY_UNITS)
    return res, out


@DOCS
def write_observability_files(name: str, result: ObservabilityAnalysis, obj: dict,
                              out) -> list[Path]:
    """``<scenario>_observability.png``, ``.md`` and ``.json`` into ``out``.

    Parameters
    ----------
    name : str
        Scenario name (file stem and title).
    result : ObservabilityAnalysis
        The analysis (figure and Markdown).
    obj : dict
        The JSON object (:func:`observability_report`).
    %(out)s

    %(files_written)s
    """
    d = prepare_out(out)
    png = output_path(d, name, "observability", "png")
    plot_observability(name, result, png)
    return [png,
            write_text(output_path(d, name, "observability", "md"),
                       f"# Observability of `{name}`\n\n"
                       + observability_markdown(name, result, png.name, obj.get("min_gap"))),
            write_json(output_path(d, name, "observability", "json"), obj, indent=None)]


def observability_text(name: str, result: ObservabilityAnalysis, obj: dict) -> str:
    """The terminal output of ``observability`` (without ``--json``).

    Parameters
    ----------
    name : str
        Scenario name.
    result : ObservabilityAnalysis
        The analysis.
    obj : dict
        The JSON object (:func:`observability_report`), for its ``warnings``.

    Returns
    -------
    str
        :func:`observability_markdown` and one ``warning:`` line per warning.
    """
    return observability_markdown(name, result, min_gap=obj.get("min_gap")) + "".join(
        f"warning: {w}\n" for w in obj["warnings"])
