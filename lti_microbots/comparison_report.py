"""The ``lti-microbots compare`` report: the Markdown table and the command.

Renders the rows of :func:`lti_microbots.comparison.compare` (mm, mm/s, ms)
and writes them to the terminal, ``--json`` or ``--out DIR``.
"""

from __future__ import annotations

import sys

import numpy as np

from .comparison import CONVERGENCE_BOUND, compare
from .errors import InputError
from .outputs import emit_json, output_path, prepare_out, write_json, write_text
from .reports import markdown_table
from .scenario import load_scenario
from .simulation import CONVERGED_RULE

__all__ = ["compare_markdown", "compare_command"]

def _mm(v, scale=1e3, digits=3):
    return "-" if v is None or not np.isfinite(v) else f"{v * scale:.{digits}g}"


def compare_markdown(name: str, rows, *, title: str | None = None) -> str:
    """A Markdown table of ``rows`` (mm, mm/s, ms).

    Parameters
    ----------
    name : str
        Scenario name (the heading, unless ``title``).
    rows : sequence of lti_microbots.comparison.ComparisonRow
        The rows.
    title : str, optional
        Heading instead of ``name``.

    Returns
    -------
    str
        A level-2 heading, the table and the criteria of its columns.
    """
    head = ["controller", "measure", "Ts [ms]", "converged", "std p1, p2 [mm]",
            "std v1, v2 [mm/s]", "t_conv (10 um) [s]", "max |u| [T/m]", "saturated",
            "runtime [s]"]
    body = []
    for r in rows:
        std = r.tracking_std
        label = r.controller + (" + integral" if r.integral else "")
        body.append([label, r.measure, f"{r.sample_time * 1e3:g}",
                     "yes" if r.converged else ("no" if r.completed else "no (stopped)"),
                     f"{_mm(std[0])}, {_mm(std[1])}", f"{_mm(std[2])}, {_mm(std[3])}",
                     "never" if r.convergence_time is None else f"{r.convergence_time:.3g}",
                     _mm(r.max_abs_u, 1, 3), f"{100 * r.saturation_fraction:.1f} %",
                     f"{r.runtime_s:.2f}"])
    text = f"## {title or name}\n\n" + markdown_table(head, body) + "\n"
    text += (f"\n`converged`: {CONVERGED_RULE}, on the run with the scenario's noise. "
             "`t_conv`: noise-free run, first time after which max_i |p_i - p_ri| < 10 um.\n")
    return text


def compare_command(args) -> int:
    """``lti-microbots compare SCENARIO [--json] [--out DIR]``.

    Parameters
    ----------
    args : argparse.Namespace
        ``scenario``, ``controller``, ``measure``, ``sample_time`` [s],
        ``json`` and ``out``.

    Returns
    -------
    int
        The exit status (0).

    Raises
    ------
    InputError
        A bad scenario, ``--sample-time`` above the duration or a bad ``--out``.
    """
    scenario = load_scenario(args.scenario)
    controllers = tuple(dict.fromkeys(getattr(args, "controller", None)
                                      or ("backstepping", "tvlqr", "lqg")))
    measures = tuple(dict.fromkeys(getattr(args, "measure", None) or ("full", "positions")))
    sample_times = getattr(args, "sample_time", None)
    if sample_times is not None:
        sample_times = sorted(set(sample_times))
        for ts in sample_times:
            if ts > scenario.simulation.duration:
                raise InputError("--sample-time", ts, "must be <= simulation.duration", "s")
    quiet = args.json or not sys.stderr.isatty()
    rows = compare(scenario, controllers=controllers, measures=measures,
                   sample_times=sample_times,
                   progress=None if quiet else (lambda m: sys.stderr.write(f"  {m}\n")))
    obj = {"scenario": scenario.name, "converged_rule": CONVERGED_RULE,
           "convergence_bound": CONVERGENCE_BOUND, "rows": [r.to_dict() for r in rows]}
    if getattr(args, "out", None):
        out = prepare_out(args.out)
        write_json(output_path(out, scenario.name, "compare", "json"), obj)
        write_text(output_path(out, scenario.name, "compare", "md"),
                   compare_markdown(scenario.name, rows))
    if args.json:
        emit_json(obj)
    else:
        sys.stdout.write(compare_markdown(scenario.name, rows))
    return 0


