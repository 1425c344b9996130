"""Reports of the sampled-data closed loop: ``simulate`` and ``reproduce``.

Rendering only: one run of :func:`lti_microbots.studies.closed_loop.run_closed_loop`
as text, Markdown, CSV, JSON and PNG; the :class:`~lti_microbots.studies.reproduction.Reproduction`
of :func:`lti_microbots.studies.reproduction.run_reproduction` as the paper's Figure 2
and Table II regenerated from scratch (sim1 and sim2 as shipped), with the
assumptions we had to make, what differs from the paper and why, and
sensitivity tables over the controller period, the noise model and the seed.
Figures are :class:`matplotlib.figure.Figure` objects on an Agg canvas (no
pyplot state).
"""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

from ..engine.simulation import LoopPlan, SimulationResult, convergence_time  # noqa: F401 - re-export
from ..model.paper import TABLE_I_X_R0, TABLE_II
from ..scenario.load import Scenario
from ..studies.closed_loop import ClosedLoopRun
from ..studies.reproduction import Reproduction, error_at
from .markdown import markdown_table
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
    "PAPER_TABLE_II",
    "TABLE_I_REFERENCE",
    "STATE_LABELS",
    "UNITS_MM",
    "run_label",
    "run_stem",
    "simulation_text",
    "simulation_notes",
    "write_simulation_files",
    "plot_run",
    "plot_figure2",
    "write_reproduction",
    "reproduction_summary",
    "reproduction_text",
]

#: Table II of the paper: std of x - x_r over [3, 5] s, [mm, mm, mm/s, mm/s].
PAPER_TABLE_II = {name: tuple(round(v * 1e3, 9) for v in row)
                  for name, row in TABLE_II.items()}
#: Table I's x_r(0) [mm, mm, mm/s, mm/s], for comparison with what Lemma 1 gives.
TABLE_I_REFERENCE = {name: tuple(round(v * 1e3, 9) for v in row)
                     for name, row in TABLE_I_X_R0.items()}
#: Names of the four states.
STATE_LABELS = ("p1", "p2", "v1", "v2")
#: Units the states are shown in.
UNITS_MM = ("mm", "mm", "mm/s", "mm/s")


def _labels(n_robots: int) -> tuple[tuple, tuple]:
    """State labels ``p1 .. pN, v1 .. vN`` and their units in mm for N robots."""
    if n_robots == 2:
        return STATE_LABELS, UNITS_MM
    from ..model.row import state_names

    return tuple(state_names(n_robots)), ("mm",) * n_robots + ("mm/s",) * n_robots


def _mm(v):
    return np.asarray(v, float) * 1e3


def _integral(scenario: Scenario, kind: str) -> bool:
    """Integral action ran: asked for, and the kind applies it (the registry says)."""
    from ..controllers.registry import get_kind, kind_names

    return bool(scenario.controller.integral) and kind in kind_names() and \
        get_kind(kind).integral


def run_label(scenario: Scenario, result: SimulationResult) -> str:
    """What ran, in words: controller, feedback/measurement, periods, delay, start, seed.

    Parameters
    ----------
    scenario : Scenario
        The scenario as run (Ts [s], noise std, seed, reference start).
    result : SimulationResult
        The run (``extra`` keys ``controller``, ``observer``, ``measure``,
        ``measure_period`` [s], ``delay``, ``vf`` [m/s] when present).

    Returns
    -------
    str
        One line, e.g. ``sim1: backstepping, EKF on positions, Ts = 1 ms, measured
        every 1 ms, delay 0, start reference, seed 0``.
    """
    sim, ex = scenario.simulation, result.extra
    kind = ex.get("controller", scenario.controller.kind)
    integral = " + integral" if _integral(scenario, kind) else ""
    obs, measure = ex.get("observer", "none"), ex.get("measure", "full")
    feedback = {"none": "full-state feedback (noisy state)", "ekf": f"EKF on {measure}",
                "kalman": f"its Kalman filter on {measure}"}.get(obs, f"{obs} on {measure}")
    period = ex.get("measure_period", sim.sample_time) or sim.sample_time
    parts = [f"{kind}{integral}", feedback, f"Ts = {sim.sample_time * 1e3:.4g} ms",
             f"measured every {period * 1e3:.4g} ms", f"delay {ex.get('delay', 0)}",
             f"start {ex.get('start', scenario.start or 'reference')}"
             + (f" (joined at {ex['join_time']:g} s)" if "join_time" in ex else ""),
             f"seed {sim.seed}"]
    if ex.get("vf"):
        parts.append(f"vf {ex['vf'] * 1e3:.4g} mm/s")
    return f"{scenario.name}: " + ", ".join(parts)


def run_stem(scenario: Scenario, result: SimulationResult) -> str:
    """File stem of a run under ``--out``: scenario, controller, measurement, Ts, delay, start.

    Parameters
    ----------
    scenario : Scenario
        The scenario as run.
    result : SimulationResult
        The run (its ``extra`` names the controller and the measurement).

    Returns
    -------
    str
        E.g. ``sim1_backstepping_ekf-positions_ts1ms`` (``_dN`` with a delay,
        ``_pT`` with a slower measurement period, ``_measured`` or ``_optimal`` for a
        reference planned from x0, ``_vfV`` with blood flow [mm/s]); distinct runs get
        distinct stems.
    """
    sim, ex = scenario.simulation, result.extra
    kind = ex.get("controller", scenario.controller.kind)
    if _integral(scenario, kind):
        kind += "-int"
    obs, measure = ex.get("observer", "none"), ex.get("measure", "full")

    def num(v):  # 0.5 -> "0p5": no dot in a file stem
        return f"{v:g}".replace(".", "p")

    parts = [scenario.name, kind, "state" if obs == "none" else
             f"{'ekf' if obs == 'ekf' else 'kf'}-{measure}", f"ts{num(sim.sample_time * 1e3)}ms"]
    period = ex.get("measure_period")
    if period and abs(period - sim.sample_time) > 1e-12:
        parts.append(f"p{num(period * 1e3)}ms")
    if ex.get("delay"):
        parts.append(f"d{ex['delay']}")
    start = ex.get("start", scenario.start or "reference")
    if start != "reference":
        parts.append(start)
    if ex.get("vf"):
        parts.append(f"vf{num(ex['vf'] * 1e3)}")
    return "_".join(parts)


def simulation_text(scenario: Scenario, result: SimulationResult) -> str:
    """Human summary of one run (mm and mm/s), its verdict on the first line.

    Parameters
    ----------
    scenario : Scenario
        The scenario run (:func:`run_label` says what ran).
    result : SimulationResult
        The run.

    Returns
    -------
    str
        The verdict (:mod:`lti_microbots.engine.verdicts`), what ran, the stop,
        saturation, max |u| [T/m], then per state the tracking bias, std and RMS
        over the stats window and the final error [mm, mm/s], one per line.
    """
    from ..engine.simulation import final_position_error
    from ..engine.verdicts import verdict_line

    sim = scenario.simulation
    v = result.verdict
    lines = [
        verdict_line(v, final_error=final_position_error(result),
                     detail="" if result.completed else result.message.split(";")[0]),
        f"run {run_label(scenario, result)}; noise std = "
        f"{', '.join(f'{x:.3g}' for x in sim.noise_std)} (SI)",
        f"t_end = {result.t[-1]:.6g} s, samples = {result.t.size}"
        + ("" if result.completed else f" (stopped: {result.message})"),
        f"saturation fraction = {result.saturation_fraction:.4f}, "
        f"max |u| = {np.max(np.abs(result.u)):.4g} T/m",
    ]
    std, bias, rms = result.tracking_std, result.tracking_bias, result.tracking_rms
    err = result.error[-1]
    labels, units = _labels(result.n_robots)
    lo, hi = result.stats_window
    if not np.all(np.isfinite(std)):  # no sample in the window: no rows of nan
        lines.append(f"no tracking statistics: no sample in the stats window [{lo:.4g}, "
                     f"{hi:.4g}] s (the run stopped at t = {result.t[-1]:.6g} s)")
        lines.append("final error: " + ", ".join(
            f"{n} {e * 1e3:.4g} {u}" for n, e, u in zip(labels, err, units, strict=True)))
        return "\n".join(lines) + "\n"
    lines.append(f"tracking error x - x_r over [{lo:.4g}, {hi:.4g}] s (bias = mean; "
                 "std hides the bias, RMS does not):")
    for i, name in enumerate(labels):
        u = units[i]
        lines.append(f"  {name}: bias {bias[i] * 1e3:10.4g}  std {std[i] * 1e3:10.4g}  RMS "
                     f"{rms[i] * 1e3:10.4g} {u:5s}  final error {err[i] * 1e3:10.4g} {u}")
    return "\n".join(lines) + "\n"


def write_simulation_files(scenario: Scenario, result: SimulationResult, plan: LoopPlan,
                           out: Path, *, notes: str = "") -> list[Path]:
    """CSV of t, x, x_r, u_cmd, u; JSON summary; PNG plot; Markdown; into directory ``out``.

    Parameters
    ----------
    scenario : Scenario
        The scenario run (names the files ``<stem>_simulation.*``, the stem
        :func:`run_stem`: scenario, controller, measurement, Ts, delay, start).
    result : SimulationResult
        The run (CSV columns in SI units, named with their unit).
    plan : LoopPlan
        The loop it ran (kept for callers; not written).
    out : path
        Directory (created).
    notes : str
        The rest of the terminal report (:func:`simulation_notes`: Lyapunov
        exponent, observer RMSE and NEES/NIS, warnings), put in the Markdown
        after the summary.

    Returns
    -------
    list of Path
        The CSV, JSON, PNG and Markdown files.
    """
    out = prepare_out(out)
    stem = run_stem(scenario, result)
    csv_path = output_path(out, stem, "simulation", "csv")
    with atomic_open(csv_path, "w", newline="") as fh:
        w = csv.writer(fh)
        labels, _ = _labels(result.n_robots)
        cols = [f"{name}_{'m' if name[0] == 'p' else 'm_s'}" for name in labels]
        w.writerow(["t_s", *cols, *(c.replace("_m", "_ref_m", 1) for c in cols),
                    "u_cmd_T_m", "u_T_m", "saturated"])
        for k in range(result.t.size):
            w.writerow([f"{result.t[k]:.9g}", *(f"{v:.12g}" for v in result.x[k]),
                        *(f"{v:.12g}" for v in result.x_ref[k]), f"{result.u_cmd[k]:.12g}",
                        f"{result.u[k]:.12g}", int(result.saturated[k])])
    json_path = write_json(output_path(out, stem, "simulation", "json"),
                           result.summary())
    png = output_path(out, stem, "simulation", "png")
    plot_run(scenario, result, png)
    md = write_text(output_path(out, stem, "simulation", "md"),
                    f"# Closed loop of `{scenario.name}`: {result.verdict}\n\n"
                    f"{run_label(scenario, result)}\n\n```\n"
                    f"{simulation_text(scenario, result)}{notes}```\n\n"
                    f"![closed loop]({png.name})\n")
    return [csv_path, json_path, png, md]


def _contact_distances(scenario: Scenario) -> tuple:
    """Contact distance of each neighbour gap [m] (r_i + r_{i+1}; zeros if not given)."""
    if scenario.n_robots > 2:
        return tuple(scenario.row.contact_distances)
    return (scenario.coefficients.contact_distance,)


def _axes_run(axes, scenario: Scenario, result: SimulationResult, title: str = ""):
    """Fill a column of 4 axes (gaps, positions, velocities, input) with one run of N robots."""
    t, x, xr = result.t, result.x, result.x_ref
    n = result.n_robots
    colors = ("k", "b", "g", "m", "tab:orange", "tab:brown")
    ax = axes[0]
    for i, dc in enumerate(_contact_distances(scenario)):
        c = colors[i % len(colors)]
        gap = f"x_{i + 1} - x_{i + 2}"
        ax.plot(t, _mm(x[:, i] - x[:, i + 1]), "-", color=c, lw=1.2, label=f"real gap ${gap}$")
        ax.plot(t, _mm(xr[:, i] - xr[:, i + 1]), "--", color="r" if n == 2 else c, lw=1.0,
                label="reference $f(t)$" if n == 2 else f"reference ${gap}$")
        if dc > 0 and (i == 0 or n > 2):
            ax.axhline(_mm(dc), color="0.5", ls=":", lw=1,
                       label="contact $r_1 + r_2$" if n == 2 else
                       ("contact $r_i + r_{i+1}$" if i == 0 else None))
    ax.set_ylabel("gap [mm]")
    ax.set_title(title, fontsize=8)
    for ax, offset, width, unit in ((axes[1], 0, 1.2, "position [mm]"),
                                    (axes[2], n, 0.8, "velocity [mm/s]")):
        for i in range(n):
            c = colors[i % len(colors)]
            ax.plot(t, _mm(x[:, offset + i]), "-", color=c, lw=width,
                    label=f"robot {i + 1} real")
            ax.plot(t, _mm(xr[:, offset + i]), ":" if i % 2 == 0 else "--",
                    color="r" if c == "k" else "c" if c == "b" else c, lw=1.5 if i % 2 == 0
                    else 1.2, label=f"robot {i + 1} reference")
        ax.set_ylabel(unit)
    lo, hi = np.percentile(_mm(xr[:, n:]), [0, 100])
    span = max(hi - lo, 1.0)
    axes[2].set_ylim(min(lo - 2 * span, -250), max(hi + 2 * span, 250))
    ax = axes[3]
    ax.plot(t, result.u, "k-", lw=0.8, label="applied $u_a$")
    if result.u_ref is not None:
        ax.plot(t, result.u_ref, "r--", lw=1.0, label="reference $u_r$")
    if scenario.controller.u_max is not None:
        for sgn in (1, -1):
            ax.axhline(sgn * scenario.controller.u_max, color="0.5", ls=":", lw=1,
                       label="limit $\\pm u_{max}$" if sgn > 0 else None)
    ax.set_ylabel("gradient u [T/m]")
    ax.set_xlabel("time t [s]")
    for a in axes:
        a.grid(alpha=0.3)
        a.legend(fontsize=7, loc="best")


@DOCS
def plot_run(scenario: Scenario, result: SimulationResult, path: Path) -> Path:
    """Four stacked panels of one run (gap, positions, velocities, input) as PNG.

    Parameters
    ----------
    scenario : Scenario
        The scenario run (its contact distance [m] and u_max [T/m] are drawn).
    result : SimulationResult
        The run (positions in mm, velocities in mm/s, input in T/m on the axes).
    %(png)s

    %(png_written)s
    """
    fig = agg_figure((7, 10))
    axes = fig.subplots(4, 1, sharex=True)
    _axes_run(axes, scenario, result,
              title=f"{run_label(scenario, result)}\n{result.verdict}: real vs reference")
    fig.tight_layout()
    return save_figure(fig, path, dpi=110)


@DOCS
def plot_figure2(cases, path: Path) -> Path:
    """The paper's Figure 2: columns sim1, sim2; rows gap, positions, velocities, input.

    Parameters
    ----------
    cases : sequence of ReproductionCase
        One column per case (its seed-0 run).
    %(png)s

    %(png_written)s
    """
    fig = agg_figure((6.5 * len(cases), 11))
    axes = fig.subplots(4, len(cases), sharex="col", squeeze=False)
    axes = np.atleast_2d(axes).reshape(4, len(cases))
    letters = "abcdefgh"
    for j, case in enumerate(cases):
        sim = case.scenario.simulation
        _axes_run(axes[:, j], case.scenario, case.result,
                  title=f"{case.scenario.name}: Ts = {sim.sample_time * 1e3:.3g} ms, noise "
                        f"{sim.noise_std[0] * 1e3:.3g} mm / {sim.noise_std[2] * 1e3:.3g} mm/s")
        for i in range(4):
            axes[i, j].text(0.01, 0.97, f"({letters[2 * i + j]})", transform=axes[i, j].transAxes,
                            va="top", fontsize=9, weight="bold")
    fig.suptitle("Figure 2 regenerated: real (solid) vs reference (dashed), sampled-data loop")
    fig.tight_layout()
    return save_figure(fig, path, dpi=100)


def _stability_table(rows) -> str:
    header = ["scenario", "Ts [ms]", "largest exponent over the horizon [1/s]",
              "largest exponent per 1 s window [1/s]", "verdict"]
    out = []
    for r in rows:
        out.append([r.scenario, f"{r.sample_time * 1e3:.3g}", f"{r.largest:.3g}",
                    ", ".join(f"{v:.2g}" for v in r.windows),
                    "stable" if r.largest < 0 else "**unstable**"])
    return markdown_table(header, out)


def _basin_table(basin) -> str:
    header = ["scenario", "fraction of the paper's initial offset", "offset p1, p2 [mm]",
              "offset v1, v2 [mm/s]", "saturated", "max position error at 1 s / 2 s / 3 s [mm]",
              "converged (< 10 um for good) at [s]"]
    rows = []
    for b in basin:
        if b.offset is None:
            rows.append([b.scenario, b.fraction, "n/a", "n/a", "n/a", "robots touch",
                         "n/a"])
            continue
        o = np.asarray(b.offset) * 1e3
        errs = " / ".join(_fmt(None if v is None else v * 1e3) for v in b.error_at.values())
        tc = b.convergence_time
        rows.append([b.scenario, f"{b.fraction:g}", f"{o[0]:.3g}, {o[1]:.3g}",
                     f"{o[2]:.3g}, {o[3]:.3g}", f"{b.saturation_fraction:.3f}", errs,
                     "not within the horizon" if tc is None else f"{tc:.3g}"])
    return markdown_table(header, rows)


def _fmt(v, digits=3):
    return "n/a" if v is None or not np.isfinite(v) else f"{v:.{digits}g}"


def _table_ii(cases) -> str:
    header = ["quantity", "unit"]
    for c in cases:
        header += [f"{c.scenario.name} paper", f"{c.scenario.name} ours (seed 0)",
                   f"{c.scenario.name} ours, {c.seed_std.shape[0]} seeds (mean ± sd)",
                   f"{c.scenario.name} ratio ours/paper"]
    rows = []
    for i, name in enumerate(STATE_LABELS):
        row = [f"std of {name} - {name}_r", UNITS_MM[i]]
        for c in cases:
            paper = PAPER_TABLE_II.get(c.scenario.name, (np.nan,) * 4)[i]
            ours = c.result.tracking_std[i] * 1e3
            m, sd = c.seed_std[:, i].mean() * 1e3, c.seed_std[:, i].std() * 1e3
            row += [_fmt(paper), _fmt(ours, 4), f"{m:.3g} ± {sd:.2g}", _fmt(ours / paper)]
        rows.append(row)
    return markdown_table(header, rows)


def _sensitivity_table(sens) -> str:
    header = ["scenario", "Ts [ms]", "noise", "seeds", "std p1 [mm]", "std p2 [mm]",
              "std v1 [mm/s]", "std v2 [mm/s]", "|p1 - p1r| at 3 s [mm]", "saturated",
              "completed"]
    rows = []
    for r in sens:
        e3 = r.error_at_3s
        rows.append([r.scenario, f"{r.sample_time * 1e3:.3g}", r.noise, r.seeds,
                     *(f"{m * 1e3:.3g}" + (f" ± {sd * 1e3:.1g}" if r.seeds > 1 else "")
                       for m, sd in zip(r.std_mean, r.std_sd, strict=True)),
                     _fmt(None if e3 is None else abs(e3[0]) * 1e3),
                     f"{r.saturation_fraction:.3f}", "yes" if r.completed else "NO"])
    return markdown_table(header, rows)


def _reference_table(cases) -> str:
    rows = []
    for c in cases:
        xr0 = c.plan.x_ref[0] * 1e3
        tab = TABLE_I_REFERENCE.get(c.scenario.name)
        for i, name in enumerate(STATE_LABELS):
            paper = tab[i] if tab else np.nan
            rows.append([c.scenario.name, f"{name}_r(0)", UNITS_MM[i], _fmt(paper, 4),
                         f"{xr0[i]:.4g}", _fmt(xr0[i] - paper, 3)])
    return markdown_table(["scenario", "quantity", "unit", "Table I", "ours (Lemma 1)",
                           "difference"], rows)


def write_reproduction(run: Reproduction, out: Path, *,
                       elapsed: float | None = None) -> list[Path]:
    """Write Figure 2, Table II and the reproduction notes into ``out``.

    Parameters
    ----------
    run : Reproduction
        From :func:`lti_microbots.studies.reproduction.run_reproduction`.
    out : path
        Directory (created).
    elapsed : float, optional
        Run time of the whole command [s] (stated in the notes and the JSON).

    Returns
    -------
    list of Path
        ``figure2.png``, ``table2.md``, ``reproduction.md``, ``reproduction.json``.
    """
    out = prepare_out(out)
    cases = run.cases
    fig = output_path(out, None, "figure2", "png")
    plot_figure2(cases, fig)
    shipped = ", ".join(f"`{c.scenario.name}`: Ts = {c.scenario.simulation.sample_time * 1e3:g} ms"
                        for c in cases)
    table = write_text(output_path(out, None, "table2", "md"),
        "# Table II regenerated: tracking error standard deviations over the stats window\n\n"
        "Population std (ddof = 0) of x - x_r over the samples in the window (docs/contract.md "
        f"section 2), sampled-data loop as shipped ({shipped}; noise std 0.1 mm "
        "on positions and 0.1 mm/s on velocities, seed 0), beside the paper's Table II. The "
        "seed spread shows how much of the figure is the particular noise draw.\n\n"
        + _table_ii(cases))
    notes = write_text(output_path(out, None, "reproduction", "md"), _notes(run, elapsed))
    data = write_json(output_path(out, None, "reproduction", "json"),
                      reproduction_summary(run, elapsed))
    return [fig, table, notes, data]


def reproduction_summary(run: Reproduction, elapsed: float | None) -> dict:
    """JSON object of ``reproduce`` (``reproduction.json``, ``reproduce --json`` without ``files``).

    Parameters
    ----------
    run : Reproduction
        The reproduction.
    elapsed : float or None
        Run time [s] (key ``elapsed_s``).

    Returns
    -------
    dict
        ``elapsed_s`` and ``cases``: per scenario the ``simulate --json`` keys
        (SI) plus ``paper_table_ii_mm``, ``tracking_std_mm``,
        ``noise_free_tracking_std_mm``, ``seed_tracking_std_mm`` [mm, mm, mm/s, mm/s].
    """
    out = {"elapsed_s": elapsed, "cases": {}}
    for c in run.cases:
        d = c.result.summary()
        d["paper_table_ii_mm"] = list(PAPER_TABLE_II.get(c.scenario.name, ()))
        d["tracking_std_mm"] = [float(v * 1e3) for v in c.result.tracking_std]
        d["noise_free_tracking_std_mm"] = [float(v * 1e3) for v in c.noise_free.tracking_std]
        d["seed_tracking_std_mm"] = (c.seed_std * 1e3).tolist()
        out["cases"][c.scenario.name] = d
    return out


def _notes(run, elapsed) -> str:
    cases = run.cases
    by = {c.scenario.name: c for c in cases}
    lines = ["# Reproduction of the paper's Section VI (Figure 2, Table II)", ""]
    if elapsed is not None:
        lines += [f"Run time of the whole command: {elapsed:.1f} s on this machine.", ""]
    lines += ["![Figure 2](figure2.png)", "", "## Table II", "", _table_ii(cases), ""]
    lines += ["## What we assumed where the paper is silent", "",
              "* **Controller period.** The paper gives none. The shipped scenarios use "
              "Ts = 1 ms; the sensitivity table below shows 0.1 to 1 ms.",
              "* **Noise.** \"The state is affected by an additive Gaussian white noise with a "
              "0.1 mm standard deviation.\" We read it as independent noise on all four "
              "measured states, 0.1 mm on positions and 0.1 mm/s (1e-4 in SI) on velocities, "
              "drawn once per controller sample. The alternative readings (positions only; no "
              "noise) are in the sensitivity table.",
              "* **Saturation.** The time scaling u_a = u / max(1, |u|/u_sat) of Section VI is, "
              "for a scalar input, the clip to [-0.2, 0.2] T/m.",
              "* **Reference initial state.** Lemma 1 fixes the reference from f(t) and "
              "x_r1(0) (and xdot_r1(0) when chi3 != 0): x_r2(0) = x_r1(0) - f(0), "
              "xdot_r2(0) = xdot_r1(0) - f'(0); for chi3 = 0 (sim2) the velocity is fixed by f. "
              "We take x_r1(0) (and, for sim1, xdot_r1(0)) from Table I and derive the rest. "
              "Table I's other entries are not consistent with its own f(t):", "",
              _reference_table(cases), "",
              "* **Coefficients.** Derived from Table I's physics (eqs. 1, 2, 4); see "
              "`lti-microbots params sim1`. The wall ratios beta_i are taken as printed "
              "(the formula of ref. [27] is not in the paper).", ""]
    lines += ["## What differs from the paper, and why", ""]
    for c in cases:
        name = c.scenario.name
        paper = np.array(PAPER_TABLE_II.get(name, (np.nan,) * 4))
        ours = c.result.tracking_std * 1e3
        e3 = error_at(c.noise_free, 3.0)
        lines.append(
            f"* **{name}**: our tracking std is {_fmt(ours[0] / paper[0], 2)}x (p1) to "
            f"{_fmt(np.max(ours / paper), 2)}x the paper's. Without noise the error at t = 3 s "
            f"is still |p1 - p1r| = {_fmt(None if e3 is None else abs(e3[0]) * 1e3)} mm "
            f"(noise-free std over the window {_fmt(c.noise_free.tracking_std[0] * 1e3)} mm), "
            f"so the transient, not the noise, sets a floor"
            + (" and the run has not converged in the window." if e3 is not None
               and abs(e3[0]) > 1e-3 else "."))
    lines += [
        "* **The initial state is far outside the region where the linearization holds.** "
        "Both paper runs start 2 to 2.5 mm and 150 to 240 mm/s away from the reference; the "
        "input saturates and the dipole term (x1 - x2)^-4 is off by tens of percent (the paper "
        "says so in VI.A). Proposition 2 is local: from a small initial error the loop "
        "converges at the designed rate (tests: `tests/test_backstepping.py`, "
        "`tests/test_simulation.py`), but the far-off transient depends on details the paper "
        "does not give, and in our reproduction it lasts longer than the paper reports.",
        "* **The controller period matters a lot.** The gains make A + B K(t) strongly "
        "non-normal (entries of order 10^3 1/s while its eigenvalues are slow), so a zero-order "
        "hold of 1 ms is not a faithful discretisation of the continuous design: from the same "
        "initial state the sampled loop departs from the continuous one by millimetres, and "
        "the departure shrinks only like Ts (test: `test_converges_to_continuous_loop`).",
        "* **At 1 ms the sampled sim2 loop is unstable.** Linearized along the reference "
        "and sampled with a zero-order hold, the loop's largest Lyapunov exponent is "
        "positive at 1 ms for sim2 (table below): from a small initial error the 1 ms loop "
        "diverges into a saturated limit cycle (and without the limit, to infinity). We "
        "therefore ship sim2 with Ts = 0.2 ms, the largest of 1, 0.5, 0.2 ms at which that "
        "exponent is negative; sim1 is stable at 1 ms. Both loops amplify errors during "
        "the first second (positive exponent in the first window): even a run started "
        "exactly on the reference picks up the hold error of u_r and grows it to about "
        "1 mm (sim2) before contracting, which is why sim2 converges slowly in any case.",
        "", _stability_table(run.stability), "",
        "* **Noise sampled per controller period.** White noise drawn at each sample feeds "
        "the loop with a power proportional to Ts, so the noise part of the tracking std "
        "scales roughly like sqrt(Ts): a finer noise sampling in the paper's (unstated) "
        "simulation set-up would give smaller figures than ours.",
        "", "## Local convergence: how far from the reference may the loop start?", "",
        "Noise-free runs at the scenario's period from x_r(0) plus a fraction of the paper's "
        "initial offset x0 - x_r(0) (fraction 0: started exactly on the reference, so "
        "what remains is the effect of sampling). Proposition 2 is a local result; this "
        "table shows where it holds in practice.", "", _basin_table(run.basin), "",
        "## Sensitivity: controller period, noise model, seed", "",
        "Tracking std over the stats window (mean ± sd over the seeds shown), saturation "
        "fraction and the position error at 3 s.", "", _sensitivity_table(run.sensitivity),
        ""]
    if "sim2" in by and not by["sim2"].noise_free.completed:
        lines.append("**sim2 did not complete** in our reproduction: "
                     + by["sim2"].noise_free.message)
    return "\n".join(lines) + "\n"




def reproduction_text(run: Reproduction) -> str:
    """Per scenario one line: tracking std ours against the paper's, and the run's verdict.

    Parameters
    ----------
    run : Reproduction
        From :func:`~lti_microbots.studies.reproduction.run_reproduction`; each case's
        scenario name, tracking std and verdict are shown.

    Returns
    -------
    str
        One line per case, [mm, mm, mm/s, mm/s].
    """
    lines = []
    for c in run.cases:
        ours = c.result.tracking_std * 1e3
        paper = PAPER_TABLE_II.get(c.scenario.name, (np.nan,) * 4)
        lines.append(f"{c.scenario.name}: tracking std [mm, mm, mm/s, mm/s] ours "
                     f"{', '.join(f'{v:.3g}' for v in ours)} | paper "
                     f"{', '.join(f'{v:.3g}' for v in paper)} | verdict: {c.result.verdict}"
                     + ("" if c.result.completed else f" ({c.result.message.split(';')[0]})")
                     + "\n")
    return "".join(lines)


_CONSISTENCY_HINT = {
    "pessimistic": " (the filter's covariance is larger than its errors: it could trust its "
                   "measurements more, e.g. a smaller accel_std)",
    "optimistic": " (its errors are larger than its covariance says: raise accel_std or "
                  "the measurement std)",
}


def simulation_notes(run: ClosedLoopRun) -> str:
    """The lines after the summary of ``simulate``: the same on the terminal and in the Markdown.

    Parameters
    ----------
    run : ClosedLoopRun
        From :func:`lti_microbots.studies.closed_loop.run_closed_loop`.

    Returns
    -------
    str
        The sampled-loop exponent [1/s], the observer's description, RMSE
        [mm, mm/s] and NEES/NIS (with an EKF), and the warnings, one per line.
    """
    result, design = run.result, run.design
    notes = [f"sampled-loop Lyapunov exponent of the loop that ran ({run.exponent_of}; "
             f"linearized along the reference): {run.exponent:.3g} 1/s"
             + ("" if run.exponent_of.endswith("on the full state") else
                f"; the same controller on the full state: {run.full_state_exponent:.3g} 1/s")
             + "\n"]
    if design is not None:
        ex = result.extra
        rmse = ex["estimation_rmse"]
        notes.append(f"observer: {design.describe()}\n")
        if rmse[0] is not None:
            notes.append(
                f"estimation RMSE over [{result.stats_window[0]:.4g}, "
                f"{result.stats_window[1]:.4g}] s: "
                + ", ".join(f"{n} {v * 1e3:.4g} {u}" for n, v, u in
                            zip(STATE_LABELS, rmse, UNITS_MM, strict=True)) + "\n")
            notes.append(
                f"NEES mean {ex['nees_mean']:.3g} (95 % bounds "
                f"{ex['nees_bounds_95'][0]:.3g}-{ex['nees_bounds_95'][1]:.3g}): "
                f"{ex['nees_verdict']}; NIS mean "
                f"{ex['nis_mean']:.3g} ({ex['nis_bounds_95'][0]:.3g}-"
                f"{ex['nis_bounds_95'][1]:.3g}): {ex['nis_verdict']}"
                + _CONSISTENCY_HINT.get(ex["nees_verdict"], "") + "\n")
    learned = result.extra.get("learned")
    if learned:
        notes.append("learned by the adaptive filter (estimate +- std; truth; error):\n")
        for name, v in learned.items():
            if name == "vf":
                notes.append(f"  vf: {v['estimate'] * 1e3:.4g} +- {v['std'] * 1e3:.2g} mm/s; "
                             f"true {v['true'] * 1e3:.4g} mm/s; error "
                             f"{v['error'] * 1e3:+.3g} mm/s\n")
            else:
                err = v["relative_error"]
                notes.append(f"  {name}: {v['estimate']:.5g} +- {v['std']:.2g}; nominal "
                             f"{v['nominal']:.5g}, true {v['true']:.5g}; error "
                             + ("n/a" if err is None else f"{100 * err:+.2f} %") + "\n")
    notes += [f"warning: {w}\n" for w in run.warnings]
    return "".join(notes)
