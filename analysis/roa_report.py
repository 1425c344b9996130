"""Regions of attraction of the controllers on 2-D slices around x_r(0) (issue 19, item 5).

Run from the repository root::

    python analysis/roa_report.py                         # sim1 and sim2 into reports/nonlinear/
    python analysis/roa_report.py --tiny --out /tmp/x     # smoke run (tests): 3x3, 0.5 s

Writes ``roa.json``, ``roa.md`` and one PNG per (scenario, slice),
``roa_<scenario>_<slice>.png``, with one panel per controller. The study is
:func:`lti_microbots.studies.attraction.attraction_grid` (noise-free runs; the
batched kinds run as one batch on one plan; the optimal join plans once per
initial state and nmpc simulates each point, on coarser grids).
"""

from __future__ import annotations

import argparse
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]

from lti_microbots.base.progress import progress_bar, set_enabled  # noqa: E402
from lti_microbots.reports.markdown import markdown_table  # noqa: E402
from lti_microbots.reports.outputs import (  # noqa: E402
    agg_figure,
    command_recorded,
    save_figure,
    script_command,
    write_json,
    write_text,
)
from lti_microbots.scenario.load import load_scenario  # noqa: E402
from lti_microbots.studies.attraction import (  # noqa: E402
    DEFAULT_SETTINGS,
    SLICES,
    STANDARD_BOX,
    STATUSES,
    attraction_grid,
)

#: Marker style per status: (marker, colour, label).
STYLE = {
    "converged": ("o", "tab:green", "converged"),
    "not converged": ("x", "tab:orange", "not converged"),
    "diverged": ("x", "tab:red", "diverged"),
    "estimator diverged": ("x", "tab:pink", "estimator diverged"),
    "contact": ("^", "black", "contact"),
    "planning failed": ("s", "tab:purple", "planning failed"),
    "refused": ("+", "tab:gray", "refused (robots touch at x0)"),
}
TINY_DURATION = 0.5  # [s] horizon of --tiny


def _settings(points, coarse):
    """The study's controllers: batched kinds on ``points``, the others on ``coarse``."""
    return tuple(s if s.batched else replace(s, points=coarse) for s in DEFAULT_SETTINGS)


def _scale(slice_name):
    """(factor SI -> shown, unit shown) of a slice's axes."""
    return (1e3, "mm") if slice_name == "position" else (1e3, "mm/s")


def table_offsets(scenario, x_ref0, slice_name):
    """Table I's x0 on the slice: (delta of the difference, delta of the mean) [SI]."""
    d = np.asarray(scenario.simulation.x0, float) - x_ref0
    i = SLICES[slice_name][1]
    return float(d[i] - d[i + 1]), float((d[i] + d[i + 1]) / 2)


def figure(grids, scenario, slice_name, path):
    """One panel per controller: markers per status, invariant exclusions, x_r(0), Table I's x0."""
    f, unit = _scale(slice_name)
    names = SLICES[slice_name][0]
    fig = agg_figure((4.2 * len(grids), 4.4), layout="constrained")
    axes = fig.subplots(1, len(grids), squeeze=False)[0]
    for ax, g in zip(axes, grids, strict=True):
        X, Y = np.meshgrid(g.gx * f, g.gy * f)
        for status in STATUSES:
            sel = g.status == status
            if sel.any():
                m, c, lab = STYLE[status]
                ax.scatter(X[sel], Y[sel], marker=m, c=c, s=28, label=lab, linewidths=1.2)
        if g.excluded.any():
            ax.scatter(X[g.excluded], Y[g.excluded], marker="s", s=110, facecolors="none",
                       edgecolors="tab:red", linewidths=1.0,
                       label="no controller can succeed (invariant)")
        ax.plot(0, 0, marker="*", ms=15, mfc="none", mec="tab:blue", ls="none", label="x_r(0)")
        tx, ty = table_offsets(scenario, g.x_ref0, slice_name)
        ax.plot(tx * f, ty * f, marker="D", ms=8, mfc="none", mec="tab:blue", ls="none",
                label="Table I x0 (on the slice)")
        num, den = g.converged
        ax.set_title(f"{g.setting.label}: {num}/{den} converged", fontsize=10)
        ax.set_xlabel(f"{names[0]} [{unit}]")
        ax.set_ylabel(f"{names[1]} [{unit}]")
        ax.grid(alpha=0.3)
    handles, labels = {}, []
    for ax in axes:
        for h, lab in zip(*ax.get_legend_handles_labels(), strict=True):
            if lab not in handles:
                handles[lab] = h
                labels.append(lab)
    fig.legend([handles[k] for k in labels], labels, loc="outside lower center",
               ncol=min(5, len(labels)), fontsize=8)
    fig.suptitle(f"{scenario.name}: regions of attraction, {slice_name} slice "
                 f"(T = {grids[0].duration:g} s, noise free)")
    save_figure(fig, path, dpi=100)


def _summary_rows(grids):
    rows = []
    for g in grids:
        c = g.counts()
        num, den = g.converged
        rows.append([str(v) for v in [
                     g.setting.label, f"{g.gx.size}x{g.gy.size}", f"{g.sample_time * 1e3:g} ms",
                     f"{num}/{den} ({100 * num / den:.1f} %)", c["not converged"], c["diverged"],
                     c["contact"], c["planning failed"], c["refused"], int(g.excluded.sum()),
                     g.excluded_but_converged, f"{g.elapsed:.1f}"]])
    return rows


HEAD = ["controller", "grid", "Ts", "converged", "not converged", "diverged", "contact",
        "planning failed", "refused", "excluded by invariant", "excluded but converged",
        "time [s]"]


def _failure_statuses(grids):
    """Planning-failure reasons per controller, grouped by the solver's status."""
    out = {}
    for g in grids:
        for _, _, why in g.notes:
            if why.startswith("planning failed"):
                key = why.split("(")[1].split(":")[0] if "(" in why else why
                out.setdefault(g.setting.label, {}).setdefault(key, 0)
                out[g.setting.label][key] += 1
    return out


def markdown(results, command):
    """The Markdown report."""
    text = ["# Regions of attraction of the controllers", "",
            f"Command: `{command}`. Noise-free runs from initial states on a regular grid "
            "about the reference's x_r(0) (`lti_microbots.studies.attraction`). A point "
            "converges when the run completes and max_i |p_i - p_ri| <= 1 mm at the last "
            "sample. Fractions are counts over the whole grid.", "",
            "Slices: **position**: delta(p1 - p2) x delta((p1 + p2)/2), velocities at the "
            "reference's, box +-{:g} mm x +-{:g} mm; **velocity**: delta(v1 - v2) x "
            "delta((v1 + v2)/2), positions at the reference's, box +-{:g} mm/s x +-{:g} mm/s "
            "(the box holds Table I's x0 offsets of both scenarios).".format(
                *(1e3 * np.array(STANDARD_BOX["position"])),
                *(1e3 * np.array(STANDARD_BOX["velocity"]))), "",
            "'excluded by invariant': the pair's input-free W = q1 - (k1/k2) q2 cannot reach "
            "the W of any final state within 1 mm of x_r(T) by T under |u| <= u_max "
            "(`convergence_excluded`): no controller can succeed there.", ""]
    for sc in results["scenarios"]:
        text += [f"## {sc['name']}", "",
                 "x_r(0) = [{:.4g} mm, {:.4g} mm, {:.4g} mm/s, {:.4g} mm/s]; Table I's x0 "
                 "offsets: position slice ({:.3g} mm, {:.3g} mm), velocity slice "
                 "({:.3g} mm/s, {:.3g} mm/s).".format(*(1e3 * np.array(sc["x_ref0"])),
                                                       *(1e3 * np.array(sc["table_offsets"]
                                                                        ["position"])),
                                                       *(1e3 * np.array(sc["table_offsets"]
                                                                        ["velocity"]))), ""]
        for sl in sc["slices"]:
            text += [f"### {sl['slice']} slice", "", f"![{sl['figure']}]({sl['figure']})", "",
                     markdown_table(HEAD, sl["rows"]), ""]
            fails = sl["planning_failures"]
            if fails:
                text += ["Planning failures (solver status: points): " + "; ".join(
                    f"{k}: " + ", ".join(f"{s} {n}" for s, n in v.items())
                    for k, v in fails.items()) + ".", ""]
    text += [f"Total wall time {results['elapsed']:.0f} s."]
    return "\n".join(text) + "\n"


def main(argv=None):
    """Run the script with ``argv`` (default ``sys.argv[1:]``); the files it writes name it.

    Every Markdown, JSON and PNG file is written through :mod:`lti_microbots.reports.outputs`
    (atomically, with the provenance line naming ``python analysis/roa_report.py ARGS``).
    """
    with command_recorded(script_command("analysis/roa_report.py", argv)) as command:
        return _main(argv, command)


def _main(argv, command):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--scenario", choices=("sim1", "sim2"), action="append",
                   help="scenario (repeatable; default both)")
    p.add_argument("--points", type=int, default=15,
                   help="grid points per axis of the batched kinds (default 15)")
    p.add_argument("--coarse-points", type=int, default=5,
                   help="grid points per axis of the optimal join and nmpc (default 5)")
    p.add_argument("--tiny", action="store_true", help=f"smoke run: 3x3 points, "
                   f"T = {TINY_DURATION} s")
    p.add_argument("--out", default=str(ROOT / "reports" / "nonlinear"), help="output directory")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    args = p.parse_args(argv)
    if args.quiet:
        set_enabled(False)
    points, coarse = (3, 3) if args.tiny else (args.points, args.coarse_points)
    duration = TINY_DURATION if args.tiny else None
    settings = _settings(points, coarse)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    started = time.perf_counter()
    results = {"command": command, "box": {k: list(v) for k, v in STANDARD_BOX.items()},
               "duration_override": duration, "scenarios": [], "grids": []}
    names = args.scenario or ["sim1", "sim2"]
    total = len(names) * len(SLICES) * sum((s.points or points) ** 2 for s in settings)
    with progress_bar(total=total, unit="point", desc="roa") as bar:
        for name in names:
            scenario = load_scenario(name)
            sc = {"name": name, "slices": [], "table_offsets": {}}
            for slice_name in SLICES:
                grids = []
                for st in settings:
                    bar(f"{name} {slice_name} {st.label}")
                    g = attraction_grid(scenario, st, slice=slice_name, points=points,
                                        duration=duration, progress=bar)
                    grids.append(g)
                    results["grids"].append(g.to_dict())
                sc["x_ref0"] = grids[0].x_ref0.tolist()
                sc["table_offsets"][slice_name] = table_offsets(scenario, grids[0].x_ref0,
                                                                slice_name)
                fig_name = f"roa_{name}_{slice_name}.png"
                figure(grids, scenario, slice_name, out / fig_name)
                sc["slices"].append({"slice": slice_name, "figure": fig_name,
                                     "rows": _summary_rows(grids),
                                     "planning_failures": _failure_statuses(grids)})
            results["scenarios"].append(sc)
    results["elapsed"] = time.perf_counter() - started
    write_json(out / "roa.json", results, indent=1)
    write_text(out / "roa.md", markdown(results, command))
    return results


if __name__ == "__main__":
    main()
