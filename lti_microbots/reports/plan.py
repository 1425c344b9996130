"""The ``plan`` report: the admissible reference of Lemma 1 as JSON, text, PNG and Markdown.

* :func:`plan_dict` / :func:`plan_text`: ``lti-microbots plan`` in JSON
  (docs/contract.md section 3, SI units) or text (mm, mm/s).
* :func:`plot_reference` / :func:`plot_input`: the gap, positions,
  velocities and the input u_r (matplotlib Figure on an Agg canvas).
* :func:`write_plan_report`: ``plan --out DIR``.

The reference itself is planned by
:func:`lti_microbots.studies.controllability.plan_scenario`. JSON never holds
NaN or infinity: a reference that is not finite is refused with
:class:`~lti_microbots.base.errors.InputError`.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..base.docstrings import Fragments
from ..base.errors import InputError
from ..model.paper import TABLE_I_X_R0
from ..planning.trajectory import Reference
from ..scenario.load import Scenario
from .markdown import markdown_table
from .outputs import DOCS as OUTPUT_DOCS
from .outputs import output_path, prepare_out, save_figure, write_json, write_text

__all__ = [
    "PAPER_X_R0",
    "RESIDUAL_CHECK_POINTS",
    "check_points",
    "plan_dict",
    "plan_text",
    "plot_reference",
    "plot_input",
    "coefficients_markdown",
    "initial_state_markdown",
    "write_plan_report",
]

#: Docstring fragments: the writers' (reports.outputs) and the planned reference.
DOCS = Fragments(OUTPUT_DOCS, reference="""
    reference : Reference
        The planned reference.""")

#: Table I of the paper: x_r(0) = [p1, p2, v1, v2] [m, m, m/s, m/s] of the two simulations.
PAPER_X_R0 = TABLE_I_X_R0
#: Points of the fine grid on which ``residual_max`` is checked (plus the N output points).
RESIDUAL_CHECK_POINTS = 10001


def check_points(points) -> int:
    """The number of samples N, refused unless an integer >= 2.

    Parameters
    ----------
    points : int
        The requested number of samples.

    Returns
    -------
    int
        ``points`` as an int.

    Raises
    ------
    InputError
        Not an integer >= 2.
    """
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
        From :func:`~lti_microbots.planning.trajectory.plan_reference`.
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
    n = check_points(points)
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


@DOCS
def plan_text(reference: Reference, points: int, *, name: str = "", u_max=None,
              rows: int = 11) -> str:
    """Readable summary of the plan (mm, mm/s, T/m) with a table of up to ``rows`` samples.

    Parameters
    ----------
    %(reference)s
    points : int
        N >= 2 samples on ``[0, duration]`` (as :func:`plan_dict`).
    name : str
        Scenario name.
    u_max : float, optional
        Actuator limit [T/m].
    rows : int
        Largest number of samples in the table.

    Returns
    -------
    str
        The summary, one item per line.
    """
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


# ---------------------------------------------------------------------------
# figures (matplotlib Figure objects on an Agg canvas: no global pyplot state)


def _figure(rows, height=2.4, width=7.5):
    """A Figure of ``rows`` gridded panels sharing the time axis (this module and
    :mod:`.controllability`)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width, height * rows + 0.6), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(rows, 1, sharex=True, squeeze=False)[:, 0]
    for ax in axes:
        ax.grid(True, alpha=0.3)
    return fig, axes


def _save_titled(fig, path, title: str) -> Path:
    """Give ``fig`` its title and write it as a PNG at 110 dpi (every report figure)."""
    fig.suptitle(title)
    return save_figure(fig, path, dpi=110)


@DOCS
def plot_reference(reference: Reference, path, *, title: str = "", critical=None,
                   points: int = 2001) -> Path:
    """f(t), reference positions and velocities (mm, mm/s) into PNG ``path``.

    Parameters
    ----------
    %(reference)s
    %(png)s
    title : str
        Figure title (default "Admissible reference of Lemma 1").
    critical : list of float, optional
        Critical gaps f* [m] of (9) drawn when near the reference's range.
    points : int
        Samples of the curves.

    %(png_written)s
    """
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
    return _save_titled(fig, path, title or "Admissible reference of Lemma 1")


@DOCS
def plot_input(reference: Reference, path, *, u_max=None, title: str = "",
               points: int = 2001) -> Path:
    """u_r(t) of (16) against +-u_max into PNG ``path``.

    Parameters
    ----------
    %(reference)s
    %(png)s
    u_max : float, optional
        Actuator limit [T/m] (drawn, with the spans where |u_r| exceeds it).
    title : str
        Figure title (default "Reference input").
    points : int
        Samples of the curve.

    %(png_written)s
    """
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
    return _save_titled(fig, path, title or "Reference input")


# ---------------------------------------------------------------------------
# Markdown reports


def coefficients_markdown(scenario: Scenario) -> str:
    """Markdown table of the coefficients of (6) and the chi of the scenario.

    Parameters
    ----------
    scenario : Scenario
        A two-robot scenario (its ``coefficients``).

    Returns
    -------
    str
        a_i [1/s], alpha_i [m/s^2 per T/m], e_i [m^5/s^2] per robot, then chi1-chi4.
    """
    c = scenario.coefficients
    rows = [["a_i [1/s]", f"{c.a[0]:.6g}", f"{c.a[1]:.6g}"],
            ["alpha_i [m/s^2 per T/m]", f"{c.alpha[0]:.6g}", f"{c.alpha[1]:.6g}"],
            ["e_i [m^5/s^2]", f"{c.e[0]:.6g}", f"{c.e[1]:.6g}"]]
    text = markdown_table(["coefficient of (6)", "robot 1", "robot 2"], rows)
    c1, c2, c3, c4 = c.chi
    text += (f"\nchi1 = {c1:.6g}, chi2 = {c2:.6g}, chi3 = {c3:.6g}, chi4 = {c4:.6g}"
             + ("" if c.same_sensitivity else f", chi4/chi3 = {c4 / c3:.6g} 1/s") + ".\n")
    return text


def initial_state_markdown(scenario: Scenario, reference: Reference) -> str:
    """Markdown of the planned x_r(0) beside Table I of the paper (for sim1 and sim2).

    Parameters
    ----------
    scenario : Scenario
        The scenario (Table I is shown for the built-in sim1 and sim2).
    reference : Reference
        Its planned reference.

    Returns
    -------
    str
        The contract's rule for x_r(0), a table in mm and mm/s, and what differs.
    """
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
    ``_plan_input.png`` (without the ``<stem>_`` prefix when ``stem`` is None).

    Parameters
    ----------
    scenario : Scenario
        The scenario planned.
    reference : Reference
        Its reference.
    out : path
        Directory (created).
    points : int
        N >= 2 samples in the JSON.
    stem : str, optional
        File name prefix (sanitised); None: the bare names.

    Returns
    -------
    list of Path
        The JSON, Markdown and two PNG files.
    """
    out = prepare_out(out)
    u_max = scenario.controller.u_max
    d = plan_dict(reference, points, name=scenario.name, u_max=u_max)
    files = [output_path(out, stem, "plan", "json"), output_path(out, stem, "plan", "md")]
    write_json(files[0], d, indent=1)
    from ..ltv.controllability import critical_gaps

    figs = [plot_reference(reference, output_path(out, stem, "plan_reference", "png"),
                           title=f"{scenario.name}: admissible reference of Lemma 1",
                           critical=critical_gaps(reference.coefficients)),
            plot_input(reference, output_path(out, stem, "plan_input", "png"), u_max=u_max,
                       title=f"{scenario.name}: reference input (16)")]
    md = [f"# Reference of scenario `{scenario.name}` (Lemma 1)\n",
          f"{scenario.description}\n",
          f"Horizon [0, {reference.duration:.6g}] s, {points} samples in {files[0].name} "
          "(SI units).\n",
          "## Coefficients\n", coefficients_markdown(scenario),
          "## Initial reference state\n", initial_state_markdown(scenario, reference),
          "## Reference\n",
          f"Largest relative residual of the nonlinear model (6) along (x_r, u_r): "
          f"**{d['residual_max']:.3g}**.\n",
          f"![gap, positions and velocities]({figs[0].name})\n",
          f"![reference input]({figs[1].name})\n",
          "## Planner warnings\n",
          "\n".join(f"- {w}" for w in d["warnings"]) or "None.", ""]
    write_text(files[1], "\n".join(md) + "\n")
    return files + figs
