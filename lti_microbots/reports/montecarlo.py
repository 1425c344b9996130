"""Rendering of Monte Carlo studies: terminal text, Markdown, PNG figures, CSV and JSON files.

The studies themselves are computed by :mod:`lti_microbots.studies.montecarlo.study`;
everything here only reads a :class:`~lti_microbots.studies.montecarlo.study.StudyResult`.
Figures are :class:`matplotlib.figure.Figure` objects on an Agg canvas (no
pyplot state), saved through :func:`lti_microbots.reports.outputs.save_figure`.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from ..studies.montecarlo.results import RunRecord, StudyResult
from .markdown import file_stem
from .outputs import (
    DOCS,
    agg_figure,
    atomic_open,
    output_path,
    prepare_out,
    save_figure,
    write_json,
    write_text,
)

__all__ = [
    "study_text",
    "study_markdown",
    "study_stem",
    "plot_histograms",
    "plot_success_vs_spread",
    "write_study_files",
]


def _mm(v, digits=3):
    return "n/a" if v is None or not math.isfinite(v) else f"{v * 1e3:.{digits}g}"


def _states(result: StudyResult) -> list[tuple[str, str]]:
    """``(name, unit)`` of the 2N states: ``p1..pN`` in mm, then ``v1..vN`` in mm/s."""
    from ..model.row import state_names

    n = result.inputs.n_robots
    return [(name, "mm" if k < n else "mm/s") for k, name in enumerate(state_names(n))]


def study_text(result: StudyResult) -> str:
    """Human summary of a study for the terminal (mm, mm/s, %).

    Parameters
    ----------
    result : StudyResult
        The study, as :func:`~lti_microbots.studies.montecarlo.study.run_study`
        returns it.

    Returns
    -------
    str
        Settings, success rate with its 95 % interval, distributions, worst
        runs, notes and timing, one per line.
    """
    r = result
    lo, hi = r.success_interval
    ts = r.tracking_std
    lines = [
        f"Monte Carlo study of {r.scenario}: {r.runs} runs, spread {r.spread:g}, "
        f"x0 spread {r.x0_spread:g}, seed {r.seed} (Ts = {r.sample_time * 1e3:.4g} ms, "
        f"{r.duration:.4g} s)",
        f"distribution: {r.distribution}",
        f"success rule: {r.success_rule}",
        f"success rate: {100 * r.success_rate:.1f} % ({r.n_success}/{r.runs}; 95 % interval "
        f"{100 * lo:.1f} to {100 * hi:.1f} %); contact in {r.n_contact} run(s)",
    ] + ([
        f"gap rule: {r.gap_success_rule}",
        f"gap-rule success rate: {100 * r.gap_success_rate:.1f} % ({r.n_gap_success}/{r.runs}; "
        f"95 % interval {100 * r.gap_success_interval[0]:.1f} to "
        f"{100 * r.gap_success_interval[1]:.1f} %)",
    ] if r.gap_success_rate is not None else []) + [
        f"final position error (completed runs): median {_mm(r.final_position_error.median)} "
        f"mm, 5-95 % {_mm(r.final_position_error.p5)} to {_mm(r.final_position_error.p95)} mm",
        "verdicts: " + (", ".join(f"{k} {n}" for k, n in r.verdicts.items()) or "none"),
        "tracking std, with the bias (mean error: the std hides it) and RMS beside it, over "
        "the stats window (completed runs), median [5 %, 95 %]:",
    ]

    def q(stat, k):
        if stat is None or not stat.count:
            return "n/a"
        return f"{_mm(stat.median[k], 4)} [{_mm(stat.p5[k], 4)}, {_mm(stat.p95[k], 4)}]"

    for k, (name, unit) in enumerate(_states(r)):
        lines.append(f"  {name}: bias {q(r.tracking_bias, k)}  std {q(ts, k)}  "
                     f"RMS {q(r.tracking_rms, k)} {unit}")
    s = r.saturation
    lines.append(f"saturation fraction: mean {s['mean']:.4f}, median {s['median']:.4f}, "
                 f"5-95 % {s['p5']:.4f} to {s['p95']:.4f}, max {s['max']:.4f}")
    lines.append("worst runs:")
    for w in r.worst:
        what = (f"contact at t = {w.contact_time:.4g} s" if not w.completed
                else f"final position error {_mm(w.final_position_error, 4)} mm")
        lines.append(f"  run {w.index} (noise seed {w.noise_seed}): {what}; "
                     + _params_short(w))
    for note in r.notes:
        lines.append(f"note: {note}")
    lines.append(f"elapsed {r.elapsed:.2f} s ({r.workers} worker(s), chunks of {r.chunk_size})")
    return "\n".join(lines) + "\n"


def _params_short(w: RunRecord) -> str:
    """The run's true parameters in one line (N values per robot quantity)."""
    def vec(values, scale=1.0):
        return "[" + ", ".join(f"{v * scale:.4g}" for v in values) + "]"

    if w.design is not None:
        d = w.design
        parts = [("r", vec(d["radius"], 1e3) + " mm"), ("tau", vec(d["magnetic_ratio"])),
                 ("beta", vec(d["wall_ratio"])), ("eta", f"{d['viscosity']:.4g} Pa.s")]
    else:
        c = w.coefficients
        parts = [("a", vec(c["a"])), ("alpha", vec(c["alpha"]))]
        if "e" in c:  # two robots
            parts.append(("e", vec(c["e"])))
        else:  # a row: the off-diagonal e_ij, row-major
            parts.append(("e_ij", vec([v for i, r in enumerate(c["e_matrix"])
                                       for j, v in enumerate(r) if i != j])))
    return ", ".join(f"{name} = {value}" for name, value in parts)


def study_stem(result: StudyResult) -> str:
    """File name stem of a study: ``<scenario>_s<spread>`` (plus x0 spread and seed if set).

    Parameters
    ----------
    result : StudyResult
        The study (its scenario name, spread, x0 spread and seed).

    Returns
    -------
    str
        ``<file stem of the scenario>_s<spread>[_x<x0 spread>][_k<seed>]``.
    """
    stem = f"{file_stem(result.scenario)}_s{result.spread:g}"
    if result.x0_spread:
        stem += f"_x{result.x0_spread:g}"
    if result.seed:
        stem += f"_k{result.seed}"
    return stem


@DOCS
def plot_histograms(result: StudyResult, path: Path) -> Path:
    """Histograms: tracking std of p1..pN, final position error, saturation fraction.

    Parameters
    ----------
    result : StudyResult
        The study (tracking std and final position error of the completed runs, in mm).
    %(png)s

    %(png_written)s
    """
    out = result.outputs
    done = out["completed"]
    n = result.inputs.n_robots
    fig = agg_figure((max(9, 3 * n), 6.5), layout="constrained")
    grid = fig.add_gridspec(2, 2 * n)  # N robots above (two columns each), two panels below
    fig.suptitle(f"{result.scenario}: {result.runs} runs, spread {result.spread:g} "
                 f"(success {100 * result.success_rate:.1f} %)")
    for k in range(n):
        ax = fig.add_subplot(grid[0, 2 * k:2 * k + 2])
        v = out["tracking_std"][done, k] * 1e3
        v = v[np.isfinite(v)]
        _log_hist(ax, v)
        ax.set_xlabel(f"tracking std of p{k + 1} [mm]")
        ax.set_ylabel("runs")
    fpe = np.max(np.abs(out["final_error"][done, :n]), axis=1) * 1e3
    ax = fig.add_subplot(grid[1, :n])
    _log_hist(ax, fpe[np.isfinite(fpe)])
    ax.axvline(result.position_bound * 1e3, color="k", ls="--", lw=1,
               label=f"bound {result.position_bound * 1e3:g} mm")
    ax.set_xlabel("final position error max_i |p_i - p_ri| [mm]")
    ax.set_ylabel("runs")
    ax.legend(loc="best", fontsize=8)
    ax = fig.add_subplot(grid[1, n:])
    ax.hist(out["saturation_fraction"], bins=30, color="C1")
    ax.set_xlabel("saturation fraction")
    ax.set_ylabel("runs")
    if result.n_contact:
        ax.set_title(f"{result.n_contact} run(s) touched", fontsize=9)
    return save_figure(fig, path, dpi=110)


def _log_hist(ax, v):
    v = v[v > 0]
    if v.size == 0:
        ax.text(0.5, 0.5, "no completed run", ha="center", transform=ax.transAxes)
        return
    lo, hi = np.min(v), np.max(v)
    if hi <= lo * 1.0001:
        ax.hist(v, bins=10)
        return
    ax.hist(v, bins=np.geomspace(lo, hi, 31))
    ax.set_xscale("log")


@DOCS
def plot_success_vs_spread(studies, path: Path, *, title: str = "") -> Path:
    """Success rate (Wilson 95 % bars) against the spread, one line per scenario.

    Parameters
    ----------
    studies : sequence of StudyResult or dict
        The studies, or their :meth:`~lti_microbots.studies.montecarlo.results.StudyResult.summary`
        dicts (keys ``scenario``, ``spread``, ``runs``, ``success_rate``,
        ``success_interval95``, ``position_bound`` [m]).
    %(png)s
    title : str
        Axes title (none when empty).

    %(png_written)s
    """
    rows = [s.summary(timing=False) if isinstance(s, StudyResult) else s for s in studies]
    fig = agg_figure((6.5, 4.2), layout="constrained")
    ax = fig.subplots()
    for name in sorted({r["scenario"] for r in rows}):
        sel = sorted((r for r in rows if r["scenario"] == name), key=lambda r: r["spread"])
        x = np.array([r["spread"] for r in sel]) * 100
        y = np.array([r["success_rate"] for r in sel]) * 100
        lo = np.array([r["success_interval95"][0] for r in sel]) * 100
        hi = np.array([r["success_interval95"][1] for r in sel]) * 100
        bound = sel[0]["position_bound"] * 1e3
        yerr = np.clip([y - lo, hi - y], 0.0, None)
        ax.errorbar(x, y, yerr=yerr, marker="o", capsize=3,
                    label=f"{name} (bound {bound:g} mm, {sel[0]['runs']} runs)")
    ax.set_xlabel("relative spread of the plant parameters [%]")
    ax.set_ylabel("success rate [%]")
    ax.set_ylim(-3, 103)
    ax.grid(alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    if title:
        ax.set_title(title)
    return save_figure(fig, path, dpi=110)


def study_markdown(result: StudyResult, *, images: dict | None = None) -> str:
    """Markdown report of one study.

    Parameters
    ----------
    result : StudyResult
        The study.
    images : dict, optional
        Figures to embed: label -> path relative to the Markdown file.

    Returns
    -------
    str
        The report (success rate by bound, distributions in mm, worst runs
        with their replay TOML, notes).
    """
    from .markdown import markdown_table

    r = result
    s = r.summary()
    lo, hi = r.success_interval
    lines = [f"# Monte Carlo study: {r.scenario}, spread {r.spread:g}", "",
             f"* Runs: {r.runs}, study seed {r.seed}, x0 spread {r.x0_spread:g}; "
             f"Ts = {r.sample_time * 1e3:.4g} ms over {r.duration:.4g} s.",
             f"* Distribution: {r.distribution}.",
             f"* Success rule: {r.success_rule}.",
             f"* **Success rate: {100 * r.success_rate:.1f} %** ({r.n_success}/{r.runs}, "
             f"Wilson 95 % interval {100 * lo:.1f} to {100 * hi:.1f} %); "
             f"{r.n_contact} run(s) touched.",
             *([f"* Gap rule: {r.gap_success_rule}.",
                f"* **Gap-rule success rate: {100 * r.gap_success_rate:.1f} %** "
                f"({r.n_gap_success}/{r.runs}, Wilson 95 % interval "
                f"{100 * r.gap_success_interval[0]:.1f} to "
                f"{100 * r.gap_success_interval[1]:.1f} %)."]
               if r.gap_success_rate is not None else []),
             f"* Elapsed {r.elapsed:.1f} s ({r.workers} worker(s), chunks of {r.chunk_size}).",
             ""]
    lines += ["## Success rate by position bound", "",
              markdown_table(["bound [mm]", "success rate"],
                             [[f"{b['bound'] * 1e3:g}", f"{100 * b['success_rate']:.1f} %"]
                              for b in s["success_rate_by_bound"]]), ""]
    ts = r.tracking_std
    rows = []
    for k, (name, unit) in enumerate(_states(r)):
        if ts.count:
            rows.append([name, _mm(ts.median[k], 4), _mm(ts.p5[k], 4), _mm(ts.p95[k], 4),
                         unit])
        else:
            rows.append([name, "n/a", "n/a", "n/a", unit])
    fpe = r.final_position_error
    rows.append(["final max_i abs(p_i - p_ri)", _mm(fpe.median, 4), _mm(fpe.p5, 4),
                 _mm(fpe.p95, 4), "mm"])
    sat = r.saturation
    lines += ["## Distributions (completed runs)", "",
              markdown_table(["quantity", "median", "5 %", "95 %", "unit"], rows), "",
              f"Saturation fraction over all runs: mean {sat['mean']:.4f}, median "
              f"{sat['median']:.4f}, 5-95 % {sat['p5']:.4f} to {sat['p95']:.4f}, max "
              f"{sat['max']:.4f}.", ""]
    for label, rel in (images or {}).items():
        lines += [f"![{label}]({rel})", ""]
    lines += ["## Worst runs", "",
              "Contact runs first (earliest first), then the largest final position errors. "
              "Each TOML block is the run's true plant; replay it under the nominal "
              "controller with "
              "`lti_microbots.studies.montecarlo.study.replay_run(nominal, toml)`.", ""]
    wrows = []
    for w in r.worst:
        wrows.append([str(w.index), str(w.noise_seed),
                      f"contact at {w.contact_time:.4g} s" if not w.completed else "completed",
                      _mm(w.final_position_error, 4), f"{w.saturation_fraction:.3f}",
                      _params_short(w)])
    if wrows:
        lines += [markdown_table(["run", "noise seed", "outcome", "final pos. error [mm]",
                                  "saturation", "parameters"], wrows), ""]
    for w in r.worst[:3]:
        lines += [f"### Run {w.index}", "", "```toml", w.scenario_toml.rstrip(), "```", ""]
    for note in r.notes:
        lines += [f"Note: {note}.", ""]
    return "\n".join(lines)


def write_study_files(result: StudyResult, out: Path, *, replays: int = 3,
                      csv: bool = True) -> list[Path]:
    """Write the files of ``montecarlo --out DIR`` (docs/outputs.md).

    ``<stem>_montecarlo.md`` and ``.json``, ``<stem>_runs.csv`` (per run,
    when ``csv``), ``<stem>_hist.png``, the TOML of the ``replays`` worst runs
    and ``<scenario>_success_vs_spread.png`` (over every study JSON of that
    scenario in ``out``), with ``<stem>`` from :func:`study_stem`.

    Parameters
    ----------
    result : StudyResult
        The study.
    out : path
        Directory (created).
    replays : int
        Number of worst runs written as replayable TOML.
    csv : bool
        Also write the per-run CSV (SI units in the column names).

    Returns
    -------
    list of Path
        The Markdown, JSON, (CSV,) histogram, sweep figure and TOML files.
    """
    out = prepare_out(out)
    stem = study_stem(result)
    paths = []
    hist = output_path(out, stem, "hist", "png")
    plot_histograms(result, hist)
    data = write_json(output_path(out, stem, "montecarlo", "json"), result.summary())
    csv_path = output_path(out, stem, "runs", "csv")
    if csv:
        _write_csv(result, csv_path)
    for w in result.worst[:replays]:
        paths.append(write_text(output_path(out, stem, f"run{w.index}", "toml"),
                                w.scenario_toml))
    studies = _collect_studies(out, result)
    sweep = output_path(out, result.scenario, "success_vs_spread", "png")
    plot_success_vs_spread(studies, sweep, title=f"{result.scenario}: success rate vs spread")
    md = write_text(output_path(out, stem, "montecarlo", "md"),
                    study_markdown(result, images={"histograms": hist.name,
                                                   "success rate vs spread": sweep.name}))
    return [md, data] + ([csv_path] if csv else []) + [hist, sweep] + paths


def _collect_studies(out: Path, result: StudyResult) -> list[dict]:
    """Summaries of the studies in ``out`` comparable with ``result`` (same scenario, x0
    spread, seed and bound; unreadable files skipped), one per spread, ``result``'s own
    included."""
    found = {}
    for p in sorted(out.glob(f"{file_stem(result.scenario)}_s*_montecarlo.json")):
        try:
            d = json.loads(p.read_text())
            if (d["scenario"], d["x0_spread"], d["seed"], d["position_bound"]) == (
                    result.scenario, result.x0_spread, result.seed, result.position_bound):
                found[float(d["spread"])] = {k: d[k] for k in (
                    "scenario", "spread", "runs", "success_rate", "success_interval95",
                    "position_bound")}
        except (OSError, ValueError, TypeError, KeyError, AttributeError):
            continue
    found[result.spread] = result.summary(timing=False)
    return list(found.values())


def _write_csv(result: StudyResult, path: Path) -> None:
    import csv

    inp, out = result.inputs, result.outputs
    n = inp.n_robots
    states = [f"{name}_{'m' if unit == 'mm' else 'm_s'}" for name, unit in _states(result)]
    robots = range(1, n + 1)
    row_e = inp.e.ndim == 3  # a row: e_ij (i != j) and the N-1 contact distances
    off = ~np.eye(n, dtype=bool)
    header = (["run", "noise_seed", "success", "completed", "contact_time_s"]
              + [f"final_error_{s}" for s in states] + [f"std_{s}" for s in states]
              + ["saturation_fraction", "max_abs_u_T_m"] + [f"x0_{s}" for s in states]
              + [f"a{i}" for i in robots] + [f"alpha{i}" for i in robots]
              + ([f"e{i}_{j}" for i in robots for j in robots if i != j] if row_e
                 else ["e1", "e2"])
              + ([f"contact_distance{i}_m" for i in range(1, n)] if row_e
                 else ["contact_distance_m"]))
    if inp.design is not None:
        header += ([f"radius{i}_m" for i in robots] + [f"magnetic_ratio{i}" for i in robots]
                   + [f"wall_ratio{i}" for i in robots] + ["viscosity_Pa_s"])
    with atomic_open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(header)
        for i in range(result.runs):
            row = [i, int(inp.noise_seed[i]), int(out["success"][i]), int(out["completed"][i]),
                   out["contact_time"][i], *out["final_error"][i], *out["tracking_std"][i],
                   out["saturation_fraction"][i], out["max_abs_u"][i], *inp.x0[i], *inp.a[i],
                   *inp.alpha[i], *(inp.e[i][off] if row_e else inp.e[i]),
                   *np.atleast_1d(inp.contact_distance[i])]
            if inp.design is not None:
                d = inp.design
                row += [*d["radius"][i], *d["magnetic_ratio"][i], *d["wall_ratio"][i],
                        d["viscosity"][i]]
            w.writerow(["" if isinstance(v, float) and not math.isfinite(v) else
                        (repr(float(v)) if isinstance(v, (float, np.floating)) else v)
                        for v in row])
