"""Readable atlases: heatmaps (PNG), a Markdown report and the ``atlas`` subcommand.

* :func:`plot_atlas`: one PNG of heatmaps over two varied keys (or curves over
  one): the Proposition 1 verdict, min |det Gamma| scaled, the smallest
  Gramian eigenvalue and the condition number (unresolved cells hatched), the
  peak |u_r| against u_max, and the energy of the standard gap change; every
  panel hatches the designs where C1-C3 fail and marks the scenario's own.
  A row of N >= 3 robots (``AtlasResult.n_robots``) gets its own panels: the
  N-robot verdict along the probe, the resolved Gramian rank, the smallest
  eigenvalue, the condition, the clearance and the energy of every gap +1 mm.
* :func:`atlas_markdown`: the same as tables, with the definitions.
* :func:`write_atlas_files` and :func:`atlas_text`: the files and the terminal
  summary of ``lti-microbots atlas`` (handled by :func:`lti_microbots.cli.commands.atlas`).

Values are shown in mm, mm/s where people read; JSON stays SI.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from ..base.errors import InputError
from ..studies.atlas.figures import GAP_CHANGE
from ..studies.atlas.grid_runner import AtlasResult
from .markdown import file_stem, markdown_table
from .outputs import agg_figure, output_path, prepare_out, save_figure, write_json, write_text

__all__ = ["display_unit", "plot_atlas", "atlas_markdown", "write_atlas_files",
           "atlas_text"]

#: (unit shown, factor from SI) per key name; anything else is shown in SI.
_DISPLAY = {"radius": ("mm", 1e3), "magnetic_ratio": ("-", 1.0), "wall_ratio": ("-", 1.0),
            "density": ("kg/m^3", 1.0), "magnetization": ("A/m", 1.0),
            "viscosity": ("mPa s", 1e3), "a": ("1/s", 1.0), "alpha": ("m/s^2 per T/m", 1.0),
            "e": ("m^5/s^2", 1.0), "x1": ("mm", 1e3), "v1": ("mm/s", 1e3),
            "u_max": ("T/m", 1.0), "duration": ("s", 1.0), "join_time": ("s", 1.0)}


def display_unit(axis) -> tuple[str, float]:
    """The unit and factor in which an axis is shown: e.g. a radius in mm (factor 1e3).

    Parameters
    ----------
    axis : VaryAxis
        The axis.

    Returns
    -------
    unit : str
        Display unit (``"mm"``, ``"s"``, ...).
    factor : float
        Display value = factor x SI value.
    """
    return _DISPLAY.get(axis.name, ("SI", 1.0))


def _with_unit(value: float, axis) -> str:
    unit, factor = display_unit(axis)
    return f"{value * factor:.4g}" + ("" if unit == "-" else f" {unit}")


def _label(axis) -> str:
    unit, _ = display_unit(axis)
    return f"{axis.key} [{unit}]"


def _field(result: AtlasResult, key: str, fn=None) -> np.ndarray:
    """Per-point value as a float array shaped like the grid (NaN where None)."""
    shape = tuple(ax.n for ax in result.axes)
    out = np.full(len(result.points), np.nan)
    for i, p in enumerate(result.points):
        v = fn(p) if fn is not None else p.get(key)
        if v is not None and not isinstance(v, bool):
            out[i] = float(v)
        elif isinstance(v, bool):
            out[i] = float(v)
    return out.reshape(shape)


def _log10(a):
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(a > 0, np.log10(np.where(a > 0, a, 1.0)), np.nan)


def _verdict(p) -> float:
    """0 controllable, 1 C3 fails, 2 C2 fails, 3 C1 fails, NaN not computed."""
    if not p.get("checked"):
        return math.nan
    if not p["C1"]:
        return 3.0
    if not p["C2"]:
        return 2.0
    return 0.0 if p["C3"] else 1.0


_VERDICTS = ("C1-C3 hold (controllable)", "C3 fails (det Gamma = 0 somewhere)",
             "C2 fails (identical robots)", "C1 fails (no interaction)")


def _verdict_names(result: AtlasResult) -> list[str]:
    """Tick labels of the verdict panel (the row's C3 is its Gramian rank)."""
    if _is_row(result):
        return ["C1-C3 hold", "C3: rank < 2N", "C2: identical", "C1: no interaction"]
    return ["C1-C3 hold", "C3 fails", "C2 fails", "C1 fails"]


def _is_row(result: AtlasResult) -> bool:
    return getattr(result, "n_robots", 2) > 2


def _row_panels(result: AtlasResult):
    n = result.n_robots
    return [
        ("verdict", f"N-robot conditions along the probe (C3: Gramian rank {2 * n})", "verdict",
         _field(result, "", _verdict)),
        ("rank", f"resolved Gramian rank along the probe (of {2 * n})", "rank [-]",
         _field(result, "gramian_rank")),
        ("lmin", "smallest Gramian eigenvalue W_r(0, T) (hatched: not resolved)",
         "log10 [mm^2/((T/m)^2 s)]", _log10(_field(result, "gramian_min_eigenvalue"))),
        ("cond", "Gramian condition number (hatched: not resolved)", "log10 [-]",
         _log10(_field(result, "gramian_condition"))),
        ("clear", "smallest clearance gap - (r_i + r_i+1) along the probe", "[mm]",
         _field(result, "min_clearance") * 1e3),
        ("energy", f"min energy of every gap +{GAP_CHANGE * 1e3:.3g} mm, rest free",
         "log10 [(T/m)^2 s]", _log10(_field(result, "energy_gap_free"))),
    ]


def _panels(result: AtlasResult):
    if _is_row(result):
        return _row_panels(result)
    u_max = next((p.get("u_max") for p in result.points if p.get("u_max") is not None), None)
    ur_label = "log10 peak |u_r| / u_max [-]" if u_max else "log10 peak |u_r| [T/m]"
    return [
        ("verdict", "Proposition 1 along the reference", "verdict",
         _field(result, "", _verdict)),
        ("det", "min_t |det Gamma| / size of the terms of (13)", "log10 [-]",
         _log10(_field(result, "min_det_scaled"))),
        ("lmin", "smallest Gramian eigenvalue W_r(0, T) (hatched: not resolved)",
         "log10 [mm^2/((T/m)^2 s)]", _log10(_field(result, "gramian_min_eigenvalue"))),
        ("cond", "Gramian condition number (hatched: not resolved)", "log10 [-]",
         _log10(_field(result, "gramian_condition"))),
        ("ur", "peak |u_r| of the reference" + (f" (red: = u_max {u_max:.3g} T/m)"
                                                 if u_max else ""), ur_label,
         _log10(_field(result, "peak_ur") / (u_max or 1.0))),
        ("energy", f"min energy of a {GAP_CHANGE * 1e3:.3g} mm gap change, rest free",
         "log10 [(T/m)^2 s]", _log10(_field(result, "energy_gap_free"))),
    ]


def _edges(v: np.ndarray) -> np.ndarray:
    """Cell edges around the grid values (midpoints; half a step beyond the ends)."""
    if v.size == 1:
        d = abs(v[0]) * 0.05 or 0.5
        return np.array([v[0] - d, v[0] + d])
    mid = 0.5 * (v[1:] + v[:-1])
    return np.concatenate([[2 * v[0] - mid[0]], mid, [2 * v[-1] - mid[-1]]])


def _hatch_cells(ax, x, y, mask, hatch: str) -> None:
    """Hatch the grid cells where ``mask`` holds (one rectangle per cell)."""
    from matplotlib.patches import Rectangle

    ex, ey = _edges(x), _edges(y)
    for i, j in zip(*np.nonzero(mask), strict=True):
        ax.add_patch(Rectangle((ex[i], ey[j]), ex[i + 1] - ex[i], ey[j + 1] - ey[j],
                               fill=False, hatch=hatch, lw=0, edgecolor="k", alpha=0.6))


def plot_atlas(result: AtlasResult, path) -> Path:
    """Heatmaps (two axes) or curves (one axis) of the atlas into PNG ``path`` (Agg).

    Parameters
    ----------
    result : lti_microbots.studies.atlas.grid_runner.AtlasResult
        The atlas.
    path : str or Path
        Target PNG file.

    Returns
    -------
    Path
        ``path``.

    Raises
    ------
    OutputError
        The file cannot be written.
    """
    from matplotlib import colormaps
    from matplotlib.colors import BoundaryNorm, ListedColormap

    axes = result.axes
    if len(axes) not in (1, 2):
        raise InputError("--vary", len(axes), "plots need one or two axes (JSON takes more)")
    panels = _panels(result)
    ok = _field(result, "", lambda p: p["controllable"] if p.get("checked") else None)
    names = _verdict_names(result)
    fig = agg_figure((13.5, 8.2), layout="constrained")
    grid = fig.subplots(2, 3, squeeze=False).ravel()
    unit0, f0 = display_unit(axes[0])
    x = axes[0].values * f0
    nom0 = result.nominal[0] * f0
    for ax, (kind, title, clabel, data) in zip(grid, panels, strict=True):
        ax.set_title(title, fontsize=9)
        if len(axes) == 1:
            ax.plot(x, data, "o-", ms=3)
            ex = _edges(x)
            fails = (ok == 0)
            for i in np.flatnonzero(fails):
                ax.axvspan(ex[i], ex[i + 1], color="r", alpha=0.15, lw=0,
                           label="C1-C3 fail" if i == np.flatnonzero(fails)[0] else None)
            if kind in ("lmin", "cond"):
                unres = np.isnan(_field(result, "gramian_min_eigenvalue")) & np.isfinite(
                    _field(result, "gramian_condition_limit"))
                for i in np.flatnonzero(unres):
                    ax.axvspan(ex[i], ex[i + 1], facecolor="none", hatch="//", edgecolor="0.4",
                               label="not resolved" if i == np.flatnonzero(unres)[0] else None)
            if kind == "verdict":
                ax.set_yticks([0, 1, 2, 3], names, fontsize=7)
                ax.set_ylim(-0.5, 3.5)
            ax.axvline(nom0, color="k", ls=":", label="scenario's design")
            ax.set_xlim(ex[0], ex[-1])
            ax.set_xlabel(_label(axes[0]))
            ax.set_ylabel(clabel)
            ax.grid(True, alpha=0.3)
            ax.legend(fontsize=7)
            continue
        unit1, f1 = display_unit(axes[1])
        y = axes[1].values * f1
        X, Y = np.meshgrid(x, y, indexing="ij")
        if kind == "verdict":
            cmap = ListedColormap(["#4daf4a", "#ff7f00", "#984ea3", "#e41a1c"]).with_extremes(
                bad="#bbbbbb")
            mesh = ax.pcolormesh(X, Y, np.ma.masked_invalid(data), cmap=cmap,
                                 norm=BoundaryNorm([-0.5, 0.5, 1.5, 2.5, 3.5], 4),
                                 shading="nearest")
            cb = fig.colorbar(mesh, ax=ax, ticks=[0, 1, 2, 3])
            cb.ax.set_yticklabels(names, fontsize=7)
            cb.set_label("verdict (grey: not computed, see report)", fontsize=8)
        else:
            masked = np.ma.masked_invalid(data)
            if masked.count() == 0:
                ax.text(0.5, 0.5, "no value on the grid", transform=ax.transAxes,
                        ha="center")
                mesh = None
            else:
                cmap = colormaps["viridis"].with_extremes(bad="#dddddd")
                lo, hi = float(masked.min()), float(masked.max())
                if kind == "ur":  # beyond 1000 u_max the colour says "far too large"
                    lo, hi = max(lo, -2.0), min(max(hi, -1.0), 3.0)
                    lo = min(lo, hi - 1.0)
                mesh = ax.pcolormesh(X, Y, masked, cmap=cmap, shading="nearest",
                                     vmin=lo, vmax=hi)
                cb = fig.colorbar(mesh, ax=ax, extend="max" if kind == "ur" and
                                  float(masked.max()) > hi else "neither")
                cb.set_label(clabel, fontsize=8)
            if kind in ("lmin", "cond"):
                unres = np.isnan(_field(result, "gramian_min_eigenvalue")) & np.isfinite(
                    _field(result, "gramian_condition_limit"))
                _hatch_cells(ax, x, y, unres, "//")
            if kind == "ur" and masked.count() and np.nanmax(data) >= 0.0 >= np.nanmin(data) \
                    and any(p.get("u_max") for p in result.points) and min(x.size, y.size) > 1:
                ax.contour(X, Y, np.nan_to_num(data, nan=np.nanmax(data)), levels=[0.0],
                           colors="r", linewidths=1.5)
        fails = ~(ok == 1) & np.isfinite(ok)
        if kind != "verdict":
            _hatch_cells(ax, x, y, fails, "xx")
        ax.set_xlim(*_edges(x)[[0, -1]])
        ax.set_ylim(*_edges(y)[[0, -1]])
        ax.plot([nom0], [result.nominal[1] * f1], marker="*", ms=14, color="w",
                markeredgecolor="k", ls="none")
        ax.set_xlabel(_label(axes[0]))
        ax.set_ylabel(_label(axes[1]))
    marks = ("White star: the scenario's own design; xx: C1-C3 fail; //: Gramian eigenvalue "
             "not resolved; grey: not computed (see the report)") if len(axes) == 2 else (
        "dotted: the scenario's own design; red: C1-C3 fail; //: Gramian eigenvalue not "
        "resolved; gaps: not computed (see the report)")
    fig.suptitle(f"Design atlas of {result.scenario}: {len(result.points)} designs. " + marks,
                 fontsize=10)
    return save_figure(fig, path, dpi=100)


def _fmt(v, digits=3) -> str:
    if v is None:
        return "-"
    if isinstance(v, bool):
        return "yes" if v else "no"
    return f"{v:.{digits}g}"


def _grid_table(result: AtlasResult, fn) -> str:
    a0, a1 = result.axes
    u0, f0 = display_unit(a0)
    u1, f1 = display_unit(a1)
    head = [f"{a0.key} [{u0}] \\ {a1.key} [{u1}]"] + [f"{v * f1:.4g}" for v in a1.values]
    rows = []
    for i, v0 in enumerate(a0.values):
        row = [f"{v0 * f0:.4g}"]
        for j in range(a1.n):
            row.append(fn(result.points[i * a1.n + j]))
        rows.append(row)
    return markdown_table(head, rows)


def _verdict_cell(p) -> str:
    v = _verdict(p)
    if math.isnan(v):
        return "n/c"
    return ("ok", "C3", "C2", "C1")[int(v)]


def atlas_markdown(result: AtlasResult, *, image: str | None = None) -> str:
    """The atlas as a Markdown report (summary, definitions, grid tables, failures).

    Parameters
    ----------
    result : lti_microbots.studies.atlas.grid_runner.AtlasResult
        The atlas.
    image : str, optional
        File name of the PNG to link (none linked by default).

    Returns
    -------
    str
        The report (display units: mm, mm/s, ...).
    """
    pts = result.points
    n = len(pts)
    computed, ctrl, resolved, failed = _tally(pts)
    within = [p for p in pts if p.get("ur_within_limit")]
    md = [f"# Design atlas: {result.scenario}", ""]
    axes_txt = ", ".join(
        f"`{a.key}` from {_with_unit(a.lo, a)} to {_with_unit(a.hi, a)} ({a.n} values)"
        for a in result.axes)
    nominal = ", ".join(f"`{a.key}` = {_with_unit(v, a)}"
                        for a, v in zip(result.axes, result.nominal, strict=True))
    if _is_row(result):
        md += _row_markdown(result, axes_txt, nominal, image)
    else:
        md += [f"Grid: {axes_txt}; {n} designs. The scenario's own design: {nominal}.", "",
               "Every design is the scenario's file with the varied keys set, validated by the "
               "scenario loader and planned as `plan` would (the reference of Lemma 1 from the "
               "scenario's [gap] and [reference]).", "",
               "## Summary", "",
               f"- C1-C3 checked on {len(computed)} designs; they hold (controllable along the "
               f"reference, Proposition 1) on **{len(ctrl)}**.",
               f"- Smallest Gramian eigenvalue resolved on {len(resolved)} designs.",
               f"- Reference input within u_max on {len(within)} designs.",
               f"- {len(failed)} designs with a reason (planning or analysis failed, see the end).",
               *_summary_end(result, image),
               "- **C1, C2, C3**: Proposition 1 on 501 samples of [0, T] (C3: det Gamma(t) of the "
               "Silverman-Meadows recursion is not negligible against the size of the terms of "
               "(13) and keeps its sign).",
               "- **min det scaled**: min over t of |det Gamma(t)| divided by the size of the "
               "terms of (13): 1 without cancellation, 0 on a critical gap.",
               "- **Gramian**: reachability Gramian W_r(0, T) of the linearization (8) with the "
               "state in mm and mm/s, in mm^2/((T/m)^2 s). " + result.criterion + ". An "
               "eigenvalue below that is not reported, nor is the condition number then.",
               "- **peak |u_r|**: max over 2001 samples of |u_r(t)| (16) [T/m], against u_max.",
               f"- **energy (gap change)**: minimum input energy int du^2 dt [(T/m)^2 s] that "
               f"steers (8) from the reference start (zero deviation at t = 0) to a gap "
               f"{GAP_CHANGE * 1e3:.3g} mm wider at t = T: *rest free* = (1 mm)^2 / (c^T W c), "
               "c = [1, -1, 0, 0]; *full* = d^T W^-1 d with d = [+0.5, -0.5, 0, 0] mm "
               "(centroid and velocities on the reference), only when every eigenvalue is "
               "resolved.",
               ""]
        md += _figure_tables(
            result, lambda: [*_lmin_grid(result), "## Peak |u_r| [T/m] (`*`: beyond u_max)",
                             "", _grid_table(result, _ur_cell), ""],
            f"a {GAP_CHANGE * 1e3:.3g} mm gap change",
            ["min det scaled", "lambda_min", "cond", "peak |u_r| [T/m]"],
            lambda p: [_fmt(p.get("min_det_scaled")), _fmt(p.get("gramian_min_eigenvalue")),
                       _fmt(p.get("gramian_condition")), _fmt(p.get("peak_ur"))])
    if failed:
        md += ["## Designs with a reason", ""]
        rows = [[", ".join(_value_cells(result, p)), p["reason"][:160]] for p in failed]
        md += [markdown_table(["values", "reason"], rows), ""]
    return "\n".join(md) + "\n"


def _row_markdown(result: AtlasResult, axes_txt: str, nominal: str,
                  image: str | None) -> list[str]:
    """Summary, definitions and grid tables of a row atlas (N >= 3, along the probe)."""
    from ..studies.atlas.row import ROW_PROBE_DURATION, ROW_PROBE_GAP, ROW_PROBE_INPUT

    pts = result.points
    n = result.n_robots
    computed, ctrl, resolved, failed = _tally(pts)
    probe = ", ".join(f"{u:g}" for u in ROW_PROBE_INPUT)
    md = [f"Grid: {axes_txt}; {len(pts)} designs of {n} robots. The scenario's own design: "
          f"{nominal}.", "",
          "There is no Lemma 1 or Proposition 1 for N > 2: every design is the scenario's "
          "file with the varied keys set, validated by the scenario loader, and driven by "
          f"the fixed open-loop probe u = [{probe}] T/m, held on {len(ROW_PROBE_INPUT)} equal "
          f"pieces of [0, {ROW_PROBE_DURATION:g} s], from rest with neighbour gaps "
          f"{ROW_PROBE_GAP * 1e3:g} mm (the probe of reports/design/nrobots.md); the "
          "figures are those of the row's linearization along that response.", "",
          "## Summary", "",
          f"- Gramian computed on {len(computed)} designs; C1-C3 (N-robot analogues) hold, "
          f"i.e. controllable along the probe, on **{len(ctrl)}**.",
          f"- Smallest Gramian eigenvalue resolved (rank {2 * n}) on {len(resolved)} designs.",
          f"- {len(failed)} designs with a reason (probe or analysis failed, see the end).",
          *_summary_end(result, image),
          "- **C1**: interaction present (some e_ij > 0); necessary (without it the N-1 "
           "differences of w_i = (v_i + a_i p_i)/alpha_i are invariant under u).",
           "- **C2**: not all robots identical (not all a_i equal, or not all alpha_i "
           "equal); necessary (identical robots have an autonomous relative motion).",
           f"- **C3**: the Gramian along the probe has rank {2 * n}: all {2 * n} eigenvalues "
           "resolved (sufficient for controllability of the linearization along the probe).",
           "- **Gramian**: reachability Gramian W_r(0, T) of the row's linearization along "
           "the probe, state in mm and mm/s, in mm^2/((T/m)^2 s). " + result.criterion + ". "
           "An eigenvalue below that is not reported, nor is the condition number then.",
           "- **clearance**: min over 20 samples per piece of gap - (r_i + r_{i+1}) [mm]; "
           "the robots touch when it is <= 0 (a `planning` reason).",
           f"- **energy (gap change)**: minimum input energy [(T/m)^2 s] that steers the "
           f"linearization from zero deviation at t = 0 to every gap "
           f"{GAP_CHANGE * 1e3:.3g} mm wider at t = T: *rest free* = g^T (C W C^T)^-1 g "
           "(C the gap operator, g 1 mm per gap); *full* = d^T W^-1 d with mean position "
           "and velocities on the probe, only when every eigenvalue is resolved.",
           "- min det Gamma, critical gaps and u_r have no closed form for N > 2: null.",
           ""]
    return md + _figure_tables(
        result, lambda: [
            f"## Resolved Gramian rank (of {2 * n})", "",
            _grid_table(result, lambda p: _fmt(p.get("gramian_rank"))), "",
            *_lmin_grid(result),
            "## log10 of the Gramian condition number (`-`: not resolved)", "",
            _grid_table(result, lambda p: _log_cell(p.get("gramian_condition"))), "",
            "## Smallest clearance along the probe [mm]", "",
            _grid_table(result, _clearance_cell), ""],
        f"every gap +{GAP_CHANGE * 1e3:.3g} mm",
        ["rank", "lambda_min", "cond", "clearance [mm]"],
        lambda p: [_fmt(p.get("gramian_rank")), _fmt(p.get("gramian_min_eigenvalue")),
                   _fmt(p.get("gramian_condition")), _clearance_cell(p)])


def _tally(pts) -> tuple[list, list, list, list]:
    """The designs checked, controllable (of those), with lambda_min resolved, with a reason."""
    computed = [p for p in pts if p.get("checked")]
    return (computed, [p for p in computed if p.get("controllable")],
            [p for p in pts if p.get("gramian_min_eigenvalue") is not None],
            [p for p in pts if p.get("reason")])


def _summary_end(result: AtlasResult, image: str | None) -> list[str]:
    """The summary's wall-time line, the heatmaps' link and the Definitions heading."""
    md = [f"- Wall time {result.elapsed:.1f} s with {result.workers} worker(s), chunks of "
          f"{result.chunk_size}; {result.cpu_seconds_per_point:.3f} s per design in a worker.",
          ""]
    if image:
        md += [f"![atlas heatmaps]({image})", ""]
    return md + ["## Definitions", ""]


def _lmin_grid(result: AtlasResult) -> list[str]:
    """log10 of the smallest Gramian eigenvalue over two axes (heading, table)."""
    return ["## log10 of the smallest Gramian eigenvalue [mm^2/((T/m)^2 s)] "
            "(`>cN`: not resolved, condition at least 1eN)", "",
            _grid_table(result, _lmin_cell), ""]


def _value_cells(result: AtlasResult, p: dict) -> list[str]:
    """The varied values of the point ``p``, in display units."""
    return [f"{v * display_unit(a)[1]:.4g}" for a, v in zip(result.axes, p["values"],
                                                             strict=True)]


def _figure_tables(result: AtlasResult, grids, gap_change: str, columns, cells) -> list[str]:
    """The figures of every design: heatmap-like grids over two axes, else one table.

    Over two axes: the verdict, then ``grids()`` (Markdown lines), then the rest-free
    energy of ``gap_change`` (its words). Otherwise one row per design: its
    varied values, the verdict, ``cells(p)`` under ``columns``, and the two energies.
    """
    if len(result.axes) == 2:
        return ["## Verdict (ok: C1-C3 hold; C1/C2/C3: the first that fails; n/c: not "
                "computed)", "", _grid_table(result, _verdict_cell), "", *grids(),
                f"## log10 of the energy of {gap_change}, rest free [(T/m)^2 s]", "",
                _grid_table(result, lambda p: _log_cell(p.get("energy_gap_free"))), ""]
    head = ([f"{a.key} [{display_unit(a)[0]}]" for a in result.axes]
            + ["verdict", *columns, "energy rest free", "energy full"])
    rows = [_value_cells(result, p) + [_verdict_cell(p), *cells(p),
                                       _fmt(p.get("energy_gap_free")),
                                       _fmt(p.get("energy_gap_change"))]
            for p in result.points]
    return ["## Designs", "", markdown_table(head, rows), ""]


def _clearance_cell(p) -> str:
    v = p.get("min_clearance")
    return "-" if v is None else f"{v * 1e3:.3g}"


def _log_cell(v) -> str:
    return "-" if v is None or not v > 0 else f"{math.log10(v):.2f}"


def _lmin_cell(p) -> str:
    if p.get("gramian_min_eigenvalue") is not None:
        return _log_cell(p["gramian_min_eigenvalue"])
    lim = p.get("gramian_condition_limit")
    return f">c{math.log10(lim):.0f}" if lim else "-"


def _ur_cell(p) -> str:
    v = p.get("peak_ur")
    if v is None:
        return "-"
    return f"{v:.3g}" + ("*" if p.get("ur_within_limit") is False else "")


def write_atlas_files(result: AtlasResult, out) -> list[Path]:
    """``<scenario>_atlas_<axes>.json``, ``.md`` and (one or two axes) ``.png`` into ``out``.

    Parameters
    ----------
    result : AtlasResult
        The atlas.
    out : str or Path
        Output directory (created if missing; every file is written atomically
        inside it, see :mod:`lti_microbots.reports.outputs`).

    Returns
    -------
    list of Path
        The files written.
    """
    out = prepare_out(out)
    what = "atlas_" + "_x_".join(
        file_stem(a.key.replace("[", "").replace("]", "")) for a in result.axes)
    paths = [write_json(output_path(out, result.scenario, what, "json"), result.to_dict(),
                        indent=1)]
    image = None
    if len(result.axes) <= 2:
        image = plot_atlas(result, output_path(out, result.scenario, what, "png")).name
        paths.append(out / image)
    paths.append(write_text(output_path(out, result.scenario, what, "md"),
                            atlas_markdown(result, image=image)))
    return paths


def atlas_text(result: AtlasResult) -> str:
    """The terminal summary of ``lti-microbots atlas`` (without ``--json``).

    Parameters
    ----------
    result : AtlasResult
        The atlas (:func:`lti_microbots.studies.atlas.grid_runner.run_atlas`).

    Returns
    -------
    str
        One line counting the designs where C1-C3 hold, where the smallest
        Gramian eigenvalue is resolved and where a reason is given, with the
        run time [s]; over two axes the verdict grid as a Markdown table
        (axis values in mm where people read). Ends with a newline.
    """
    pts = result.points
    ok = sum(1 for p in pts if p.get("controllable"))
    res = sum(1 for p in pts if p.get("gramian_min_eigenvalue") is not None)
    bad = sum(1 for p in pts if p.get("reason"))
    text = (f"atlas of {result.scenario} over {', '.join(result.keys)}: {len(pts)} designs, "
            f"C1-C3 hold on {ok}, smallest Gramian eigenvalue resolved on {res}, "
            f"{bad} with a reason; {result.elapsed:.1f} s ({result.workers} worker(s))\n")
    if len(result.axes) == 2:
        text += _grid_table(result, _verdict_cell) + "\n"
    return text
