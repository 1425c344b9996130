"""Design atlases of sim1's pair into ``reports/design/``, with the measured cost.

Runs :func:`lti_microbots.studies.atlas.grid_runner.run_atlas` over ``design.radius[1]`` x
``design.magnetic_ratio[1]`` of sim1 (robot 2: radius 0.30 to 0.50 mm, magnetic
ratio 0.50 to 1.00, ``--n`` values each) twice: with sim1's own gap formula
(which uses each design's chi4/chi3) and with that formula frozen at sim1's
design (the same maneuver for every design). Writes the atlas files (JSON,
PNG heatmaps, Markdown) and ``atlas.md``: what the atlases show, the wall
time, the cost per design and per stage (median and max over the designs,
measured in the workers) and the load of the machine while it ran.

``--atlas row3`` runs the three-robot atlas instead: ``analysis/scenarios/row3.toml``
over robot 3's radius (0.30 to 0.50 mm) x magnetic ratio (0.50 to 1.00), each
design along the fixed open-loop probe of :func:`lti_microbots.studies.atlas.row.row_figures`,
and writes its files and ``atlas_row3.md`` (what it shows, wall time, cost per
stage).

Run: ``python analysis/atlas_report.py [--out reports/design] [--n 20]
[--workers 2] [--atlas both|own|fixed|row3]``; ``--n 2 --atlas fixed`` is the quick
version used by the tests.
"""

from __future__ import annotations

import argparse
import copy
import os
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]

from dataclasses import replace  # noqa: E402

from lti_microbots.reports.atlas import display_unit, write_atlas_files  # noqa: E402
from lti_microbots.reports.markdown import markdown_table  # noqa: E402
from lti_microbots.reports.outputs import command_recorded, script_command, write_text  # noqa: E402
from lti_microbots.scenario.load import load_scenario  # noqa: E402
from lti_microbots.studies.atlas.grid import scenario_data  # noqa: E402
from lti_microbots.studies.atlas.grid_runner import run_atlas  # noqa: E402

#: The sim1 pair's axes: robot 2's radius [m] and magnetic ratio.
RADIUS = (0.30e-3, 0.50e-3)
RATIO = (0.50, 1.00)
#: The three-robot row's scenario and axes: robot 3's radius [m] and magnetic ratio.
ROW_SCENARIO = ROOT / "analysis" / "scenarios" / "row3.toml"
ROW_RADIUS = (0.30e-3, 0.50e-3)
ROW_RATIO = (0.50, 1.00)


def _stage_table(points) -> str:
    stages = ("scenario", "conditions", "gramian", "planning")
    rows = []
    for st in stages:
        v = np.array([p["timing"][st] for p in points if st in p.get("timing", {})])
        if v.size:
            rows.append([st, f"{np.median(v) * 1e3:.1f}", f"{np.max(v) * 1e3:.1f}",
                         f"{v.sum():.2f}", str(v.size)])
    tot = np.array([p["seconds"] for p in points])
    rows.append(["whole design", f"{np.median(tot) * 1e3:.1f}", f"{np.max(tot) * 1e3:.1f}",
                 f"{tot.sum():.2f}", str(tot.size)])
    return markdown_table(["stage", "median [ms]", "max [ms]", "sum [s]", "designs"], rows)


def _nominal_point(result):
    """The grid point nearest the scenario's own design (relative distance per axis)."""
    span = [max(a.hi - a.lo, 1e-300) for a in result.axes]
    return min(result.points, key=lambda p: sum(((v - n) / s) ** 2 for v, n, s in
                                                zip(p["values"], result.nominal, span,
                                                    strict=True)))


def findings(result) -> list[str]:
    """What the atlas shows, in sentences computed from its points."""
    pts = result.points
    out = []
    c3 = [p for p in pts if p.get("checked") and p["C1"] and p["C2"] and not p["C3"]]
    if c3:
        gaps = [g for p in c3 for g in (p.get("critical_gaps") or [])]
        dist = [p["critical_gap_distance"] for p in c3 if p.get("critical_gap_distance")
                is not None]
        text = f"C3 fails on {len(c3)} designs"
        if gaps and dist:
            text += (f": along each, the reference gap passes within {max(dist) * 1e6:.3g} um "
                     f"of a critical gap f* of (9) ({min(gaps) * 1e3:.3g} to "
                     f"{max(gaps) * 1e3:.3g} mm), where det Gamma changes sign")
        rates = [p["internal_rate"] for p in c3 if p.get("internal_rate") is not None]
        if rates:
            text += (f"; their internal rate chi4/chi3 is {min(rates):.3g} to {max(rates):.3g} "
                     "1/s")
        out.append(text + ".")
    with_g = [p for p in pts if p.get("gramian_condition_limit") is not None]
    unres = [p for p in with_g if p.get("gramian_min_eigenvalue") is None]
    if with_g:
        lims = [p["gramian_condition_limit"] for p in unres]
        out.append(f"The Gramian's smallest eigenvalue is resolved on {len(with_g) - len(unres)} "
                   f"of the {len(with_g)} designs with a Gramian"
                   + (f"; on the others the condition number is beyond what is resolved "
                      f"(at least {min(lims):.2g} to {max(lims):.2g})" if unres else "") + ".")
        conds = [p["gramian_condition"] for p in with_g if p.get("gramian_condition")]
        if conds:
            out.append(f"Resolved condition numbers range from {min(conds):.3g} to "
                       f"{max(conds):.3g}.")
    unstable = [p for p in pts if p.get("internal_rate") is not None and p["internal_rate"] > 0
                and p.get("checked")]
    if unstable:
        out.append(f"{len(unstable)} designs with a reference have unstable internal dynamics "
                   "(chi4/chi3 > 0): their reference grows like exp(chi4/chi3 t).")
    stages = {}
    for q in pts:
        if q.get("reason"):
            stage = q["reason"].split(":")[0]
            stages.setdefault(stage, []).append(q["reason"])
    for stage, reasons in sorted(stages.items()):
        out.append(f"{len(reasons)} designs stop at the `{stage}` stage, e.g. "
                   f"\"{min(reasons, key=len)[:200]}\".")
    p = _nominal_point(result)
    vals = ", ".join(f"{a.key} = {v * display_unit(a)[1]:.4g} {display_unit(a)[0]}"
                     for a, v in zip(result.axes, p["values"], strict=True))
    verdict = ("hold" if p.get("controllable") else "do not hold" if p.get("checked")
               else "not checked")
    lmin = p.get("gramian_min_eigenvalue")
    ur, energy = p.get("peak_ur"), p.get("energy_gap_free")
    out.append(f"Nearest the scenario's own design ({vals}): C1-C3 {verdict}; smallest "
               f"Gramian eigenvalue {f'{lmin:.3g}' if lmin else 'not resolved'}; peak |u_r| "
               f"{f'{ur:.3g} T/m' if ur else '-'}; energy of the 1 mm gap change (rest free) "
               f"{f'{energy:.3g} (T/m)^2 s' if energy else '-'}.")
    return out


def row_findings(result) -> list[str]:
    """What a row atlas (N >= 3, along the probe) shows, in sentences computed from its points."""
    pts = result.points
    n2 = 2 * result.n_robots
    out = []
    checked = [p for p in pts if p.get("checked")]
    ranks = {}
    for p in checked:
        ranks[p["gramian_rank"]] = ranks.get(p["gramian_rank"], 0) + 1
    if checked:
        out.append("Resolved Gramian rank along the probe: " + ", ".join(
            f"{r} of {n2} on {k} designs" for r, k in sorted(ranks.items(), reverse=True))
            + ".")
        for key in ("C1", "C2"):
            bad = [p for p in checked if not p[key]]
            if bad:
                out.append(f"{key} fails on {len(bad)} designs.")
        short = [p for p in checked if p["C1"] and p["C2"] and not p["C3"]]
        if short:
            where = ", ".join("(" + ", ".join(f"{v * display_unit(a)[1]:.3g}" for a, v in
                                              zip(result.axes, q["values"], strict=True))
                              + ")" for q in short[:6])
            clear = [q["min_clearance"] * 1e3 for q in short if q.get("min_clearance")]
            top = max(max(v for v in q["gramian_eigenvalues"] if v is not None) for q in short)
            steps = sorted({q.get("gramian_steps") for q in short if q.get("gramian_steps")})
            out.append(f"On {len(short)} designs with C1 and C2 ({where}) rank {n2} is not "
                       "established: C3 is false because the smallest eigenvalue is below 10 x "
                       "the error floor, not because the row is shown uncontrollable. They lie "
                       "next to the designs whose robots touch"
                       + (f" (clearance {min(clear):.3g} to {max(clear):.3g} mm)" if clear
                          else "") + f"; the largest eigenvalue reaches {top:.3g} and the "
                       f"Magnus grid ended at {', '.join(map(str, steps))} steps.")
    conds = [p["gramian_condition"] for p in checked if p.get("gramian_condition")]
    if conds:
        out.append(f"Resolved condition numbers range from {min(conds):.3g} to "
                   f"{max(conds):.3g} (median {np.median(conds):.3g}).")
    unres = [p["gramian_condition_limit"] for p in checked
             if p.get("gramian_min_eigenvalue") is None and p.get("gramian_condition_limit")]
    if unres:
        out.append(f"On {len(unres)} designs the smallest eigenvalue is not resolved (condition "
                   f"at least {min(unres):.2g} to {max(unres):.2g}).")
    lims = [p["gramian_condition_limit"] for p in checked if p.get("gramian_condition_limit")]
    if lims:
        out.append(f"The resolvable condition number (largest eigenvalue / 10 x the error floor)"
                   f" is {min(lims):.2g} to {max(lims):.2g}.")
    en = [p["energy_gap_free"] for p in checked if p.get("energy_gap_free")]
    full = [p["energy_gap_change"] for p in checked if p.get("energy_gap_change")]
    if en:
        out.append(f"Energy of every gap +1 mm with the rest free: {min(en):.3g} to "
                   f"{max(en):.3g} (T/m)^2 s; with the rest on the probe (full): "
                   + (f"{min(full):.3g} to {max(full):.3g} (T/m)^2 s." if full else "-."))
    clear = [p["min_clearance"] for p in pts if p.get("min_clearance") is not None]
    if clear:
        out.append(f"Smallest clearance along the probe: {min(clear) * 1e3:.3g} to "
                   f"{max(clear) * 1e3:.3g} mm.")
    stages = {}
    for q in pts:
        if q.get("reason"):
            stages.setdefault(q["reason"].split(":")[0], []).append(q)
    for stage, qs in sorted(stages.items()):
        where = ", ".join(
            "(" + ", ".join(f"{v * display_unit(a)[1]:.3g}" for a, v in
                            zip(result.axes, q["values"], strict=True)) + ")" for q in qs[:6])
        out.append(f"{len(qs)} designs stop at the `{stage}` stage ({where}"
                   f"{', ...' if len(qs) > 6 else ''}), e.g. "
                   f"\"{min((q['reason'] for q in qs), key=len)[:200]}\".")
    p = _nominal_point(result)
    vals = ", ".join(f"{a.key} = {v * display_unit(a)[1]:.4g} {display_unit(a)[0]}"
                     for a, v in zip(result.axes, p["values"], strict=True))
    lmin, cond = p.get("gramian_min_eigenvalue"), p.get("gramian_condition")
    out.append(f"Nearest the scenario's own design ({vals}): "
               f"{'controllable along the probe' if p.get('controllable') else 'not established'}"
               f", rank {p.get('gramian_rank')} of {n2}, smallest eigenvalue "
               f"{f'{lmin:.3g}' if lmin else 'not resolved'}, condition "
               f"{f'{cond:.3g}' if cond else 'not resolved'}.")
    return out


def row_readme(result, paths) -> str:
    """atlas_row3.md: the three-robot atlas, what it shows and what it cost."""
    from lti_microbots.studies.atlas.row import ROW_PROBE_DURATION, ROW_PROBE_GAP, ROW_PROBE_INPUT

    pts = result.points
    names = ", ".join(f"[{p.suffix[1:]}]({p.name})" for p in paths)
    png = next((p.name for p in paths if p.suffix == ".png"), None)
    ok = sum(1 for p in pts if p.get("controllable"))
    lines = ["# Design atlas of a three-robot row", "",
             "Definitions in `docs/atlas.md`. The machine is shared with other jobs and the "
             f"script runs under `nice` on {os.cpu_count()} cores: the wall time is an upper "
             "bound of the cost on an idle machine; the CPU time is not affected by the load.", "",
             "`analysis/scenarios/row3.toml` (robots 1 and 2: radius 0.30 and 0.36 mm, "
             "magnetic ratio 0.6 and 0.8) with robot 3's radius and magnetic ratio varied. "
             "There is no Lemma 1 or Proposition 1 for N > 2 and the maneuver planner is too "
             "slow for a grid, so each design is driven by the same open-loop probe, "
             f"u = {list(ROW_PROBE_INPUT)} T/m held on equal pieces of [0, "
             f"{ROW_PROBE_DURATION:g} s] from rest with gaps {ROW_PROBE_GAP * 1e3:g} mm (the "
             "probe of `nrobots.md`), and the row's linearization along that response is "
             "judged: C1 interaction present, C2 not all robots identical, C3 the reachability "
             "Gramian has rank 6 at its stated resolution. The grid crosses robot 3 = robot "
             "2 only near (0.36 mm, 0.8), never exactly; all three identical is off the grid "
             "(tested in `tests/test_atlas.py`).", "",
             f"Files: {names}.", "",
             f"{len(pts)} designs: controllable along the probe (C1-C3) on {ok}.", ""]
    lines += [f"- {f}" for f in row_findings(result)] + [""]
    if png:
        lines += [f"![three-robot atlas]({png})", ""]
    lines += ["Cost (measured):", "",
              f"- wall time **{result.elapsed:.1f} s** for {len(pts)} designs with "
              f"{result.workers} worker process(es) (chunks of {result.chunk_size}), including "
              "the workers' start-up and the validation of every axis value;",
              f"- {result.cpu_seconds_per_point * 1e3:.0f} ms per design on average in the "
              f"workers (wall), {result.cpu_time_per_point * 1e3:.0f} ms of CPU time;",
              f"- load average (1 min) {result.notes[0]}.", "",
              "Stages: `conditions` = C1, C2 from the coefficients; `planning` = the probe's "
              "exact response (DOP853, rtol 1e-12, five pieces) and its clearance; `gramian` = "
              "the Magnus Gramian of the 6-state linearization, doubled from 128 steps until "
              "the step-doubling error is below 1e-12 ||W||, stops falling, or the grid "
              "reaches 8192 steps.", "",
              _stage_table(pts), ""]
    return "\n".join(lines)


def _section(title, intro, result, paths) -> list[str]:
    pts = result.points
    ok = sum(1 for p in pts if p.get("controllable"))
    res = sum(1 for p in pts if p.get("gramian_min_eigenvalue") is not None)
    within = sum(1 for p in pts if p.get("ur_within_limit"))
    gap_fail = sum(1 for p in pts if (p.get("reason") or "").startswith("gap:"))
    names = ", ".join(f"[{p.suffix[1:]}]({p.name})" for p in paths)
    png = next((p.name for p in paths if p.suffix == ".png"), None)
    lines = [f"## {title}", "", intro, "", f"Files: {names}.", "",
             f"{len(pts)} designs: C1-C3 hold on {ok}; the smallest Gramian eigenvalue is "
             f"resolved on {res}; the reference input stays within u_max on {within}; "
             f"{gap_fail} have no reference (the gap is not positive, or not finite, within "
             "the horizon: see the report).", ""]
    lines += [f"- {f}" for f in findings(result)] + [""]
    if png:
        lines += [f"![{title}]({png})", ""]
    lines += ["Cost (measured):", "",
              f"- wall time **{result.elapsed:.1f} s** for {len(pts)} designs with "
              f"{result.workers} worker process(es) (chunks of {result.chunk_size}), including "
              "the workers' start-up and the validation of every axis value;",
              f"- {result.cpu_seconds_per_point * 1e3:.0f} ms per design on average, measured "
              "inside the workers (wall time, so it grows with the machine's load), of which "
              f"{result.cpu_time_per_point * 1e3:.0f} ms of CPU time (the worker's process "
              "time, whatever the load): on an idle machine about "
              f"{len(pts) * result.cpu_time_per_point / result.workers:.0f} s of computing on "
              f"{result.workers} cores plus the workers' start-up;",
              f"- load average (1 min) {result.notes[0]}.", "",
              _stage_table(pts), ""]
    return lines


def readme(sections) -> str:
    """atlas.md of reports/design: one section per atlas."""
    lines = ["# Design atlases", "",
             "Definitions in `docs/atlas.md`. The machine is shared with other jobs and the "
             f"script runs under `nice` on {os.cpu_count()} cores: the wall times are upper "
             "bounds of the cost on an idle machine; the CPU times are not affected by the "
             "load.", "",
             "Stages of the cost tables: `scenario` = the loader's validation and the gap "
             "formula (sympy); `conditions` = the gap's jet, det Gamma on 501 samples, C1-C3; "
             "`gramian` = the Magnus Gramian with its step-doubling error (128 steps doubled "
             "until the difference of the last two Magnus or Richardson values is below "
             "1e-8 ||W|| or stops falling); `planning` = u_r on "
             "2001 samples (LSODA on (15) at rtol 1e-6, tested equal to `plan` to 1e-5).", ""]
    for sec in sections:
        lines += _section(*sec)
    lines += ["## Three robots", "",
              "See [atlas_row3.md](atlas_row3.md) (`python analysis/atlas_report.py --atlas "
              "row3`): `analysis/scenarios/row3.toml` over robot 3's radius x magnetic ratio, "
              "each design along a fixed open-loop probe "
              "(`lti_microbots.studies.atlas.row.row_figures`, "
              "registered in `ROW_EVALUATORS` for N >= 3).", ""]
    return "\n".join(lines)


def _run(data, axes, workers, out):
    load_before = os.getloadavg()[0]
    result = run_atlas(data, axes, workers=workers)
    load_after = os.getloadavg()[0]
    result = replace(result, notes=(f"{load_before:.2f} before and {load_after:.2f} after",))
    return result, write_atlas_files(result, out)


def main(argv=None) -> dict:
    """Run the script with ``argv`` (default ``sys.argv[1:]``); the files it writes name it.

    Every Markdown, JSON and PNG file is written through :mod:`lti_microbots.reports.outputs`
    (atomically, with the provenance line of :mod:`lti_microbots.base.provenance` naming
    ``python analysis/atlas_report.py ARGS``).
    """
    with command_recorded(script_command("analysis/atlas_report.py", argv)):
        return _main(argv)


def _main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", default=str(ROOT / "reports" / "design"))
    parser.add_argument("--n", type=int, default=20, help="values per axis (default 20)")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--atlas", choices=("both", "own", "fixed", "row3"), default="both",
                        help="which atlas: sim1's own gap formula, the frozen maneuver, both, "
                        "or the three-robot row")
    args = parser.parse_args(argv)
    out = Path(args.out)
    if args.atlas == "row3":
        return _main_row(args, out)
    axes = [f"design.radius[1]={RADIUS[0]}:{RADIUS[1]}:{args.n}",
            f"design.magnetic_ratio[1]={RATIO[0]}:{RATIO[1]}:{args.n}"]
    start = time.perf_counter()
    own, _ = scenario_data("sim1")
    fixed = copy.deepcopy(own)
    c = load_scenario("sim1").coefficients
    rate = 0.01 * c.chi4 / c.chi3
    fixed["name"] = "sim1-fixed-gap"
    fixed["gap"]["expr"] = f"1e-3*(12 - exp({rate!r}*t))"
    runs = {}
    sections = []
    for key, data, title, intro in (
            ("own", own, "sim1's pair, each design with sim1's own gap formula",
             "Each design is sim1's file with robot 2's radius and magnetic ratio changed, "
             "planned as `plan` plans it. sim1's gap formula `1e-3*(12 - exp(0.01*chi4/chi3*t))` "
             "uses the design's own chi4/chi3, so the maneuver itself changes across the grid; "
             "where chi4/chi3 > 0 the gap shrinks exponentially and, on many designs, reaches "
             "zero within the 5 s (no reference)."),
            ("fixed", fixed, "sim1's pair on sim1's maneuver (the gap frozen)",
             "The same grid with the gap formula frozen at sim1's own design, "
             f"`{fixed['gap']['expr']}` (0.01 chi4/chi3 = {rate:.6g} 1/s of sim1): every "
             "design is asked to perform the same gap maneuver, the reference of robot 1 "
             "planned for it by Lemma 1.")):
        if args.atlas not in ("both", key):
            continue
        result, paths = _run(data, axes, args.workers, out)
        runs[key] = {"result": result, "paths": paths}
        sections.append((title, intro, result, paths))
        print(f"{data['name']}: {len(result.points)} designs in {result.elapsed:.1f} s "
              f"({result.workers} workers, {result.cpu_seconds_per_point * 1e3:.0f} ms per "
              f"design in a worker, {result.cpu_time_per_point * 1e3:.0f} ms CPU, load "
              f"{result.notes[0]})")
    write_text(out / "atlas.md", readme(sections))
    print(f"-> {out} ({time.perf_counter() - start:.1f} s)")
    return runs


def _main_row(args, out) -> dict:
    start = time.perf_counter()
    data, _ = scenario_data(ROW_SCENARIO)
    axes = [f"design.radius[2]={ROW_RADIUS[0]}:{ROW_RADIUS[1]}:{args.n}",
            f"design.magnetic_ratio[2]={ROW_RATIO[0]}:{ROW_RATIO[1]}:{args.n}"]
    result, paths = _run(data, axes, args.workers, out)
    print(f"{data['name']}: {len(result.points)} designs in {result.elapsed:.1f} s "
          f"({result.workers} workers, {result.cpu_seconds_per_point * 1e3:.0f} ms per "
          f"design in a worker, {result.cpu_time_per_point * 1e3:.0f} ms CPU, load "
          f"{result.notes[0]})")
    paths.append(write_text(out / "atlas_row3.md", row_readme(result, paths)))
    print(f"-> {out} ({time.perf_counter() - start:.1f} s)")
    return {"row3": {"result": result, "paths": paths}}


if __name__ == "__main__":
    main()
