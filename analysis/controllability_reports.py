"""Controllability reports of the paper's two simulations (Proposition 1, Lemma 1).

Writes, for each scenario, ``OUT/<name>/controllability.md`` with its PNG
figures and ``controllability.json``: the planned reference (against Table
I), det Gamma(t) numeric and closed form (13), conditions C1-C3, critical
gaps of (9), whole-horizon and sliding-window Gramians (SI and mm).

Usage::

    python analysis/controllability_reports.py [--out reports] [--points N]
                                               [--scenario sim1 ...] [--no-cross-check]
                                               [--duration T]

Only the public API of ``lti_microbots`` is used. A small ``--points`` (e.g.
11) and a short ``--duration`` make it fast; the committed reports use the
default 501 points on the scenarios' own horizons. The folder of a scenario
is its name made file-safe (:func:`lti_microbots.reports.markdown.file_stem`).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from lti_microbots import load_scenario
from lti_microbots.reports.controllability import controllability_report
from lti_microbots.reports.markdown import file_stem
from lti_microbots.reports.outputs import command_recorded, script_command  # noqa: E402


def _cond(g: dict) -> str:
    return g["condition"]


def main(argv=None) -> int:
    """Run the script with ``argv`` (default ``sys.argv[1:]``); the files it writes name it.

    Every Markdown, JSON and PNG file is written through :mod:`lti_microbots.reports.outputs`
    (atomically, with the provenance line of :mod:`lti_microbots.base.provenance` naming
    ``python analysis/controllability_reports.py ARGS``).
    """
    with command_recorded(script_command("analysis/controllability_reports.py", argv)):
        return _main(argv)


def _main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", default="reports", help="output root (default reports/)")
    parser.add_argument("--points", type=int, default=501,
                        help="samples of det Gamma on [0, duration] (default 501, >= 2)")
    parser.add_argument("--scenario", action="append", default=None,
                        help="scenario name or path (repeatable; default sim1 and sim2)")
    parser.add_argument("--no-cross-check", action="store_true",
                        help="skip the integrator cross-check of the whole-horizon Gramian")
    parser.add_argument("--duration", type=float, default=None,
                        help="shorten each scenario's horizon [s] (quick runs, tests)")
    args = parser.parse_args(argv)
    if args.points < 2:
        parser.error(f"--points = {args.points}: must be >= 2")
    root = Path(args.out)
    for name in args.scenario or ["sim1", "sim2"]:
        start = time.perf_counter()
        scenario = load_scenario(name)
        if args.duration is not None:
            scenario = scenario.with_simulation(duration=args.duration, stats_window=None)
        out = root / file_stem(scenario.name)
        _, result, scaled, d = controllability_report(
            scenario, points=args.points, out=out, cross_check=not args.no_cross_check)
        g = d["gramian"]
        gaps = ", ".join(f"{x * 1e3:.4g} mm" for x in d["critical_gaps"]) or "none"
        print(f"{scenario.name}: conditions {d['conditions']}, critical gaps {gaps}, "
              f"Gramian condition number {_cond(g)} (SI, {g['digits']:.1f} digits), "
              f"{_cond(d['scaling']['gramian'])} (mm); "
              f"{len(d['warnings'])} planner warning(s) -> {out / 'controllability.md'} "
              f"({time.perf_counter() - start:.1f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
