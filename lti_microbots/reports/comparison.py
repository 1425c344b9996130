"""The ``lti-microbots compare`` report: the Markdown table, the JSON object and the files.

Renders the rows of :func:`lti_microbots.studies.comparison.compare` (mm, mm/s, ms);
the command (:func:`lti_microbots.cli.commands.compare`) writes them to the
terminal, ``--json`` or ``--out DIR``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..engine.simulation import CONVERGED_RULE
from ..studies.comparison import CONVERGENCE_BOUND
from .markdown import markdown_table
from .outputs import DOCS, output_path, prepare_out, write_json, write_text

__all__ = ["compare_markdown", "compare_dict", "write_compare_files"]

def _mm(v, scale=1e3, digits=3):
    return "-" if v is None or not np.isfinite(v) else f"{v * scale:.{digits}g}"


def compare_markdown(name: str, rows, *, title: str | None = None) -> str:
    """A Markdown table of ``rows`` (mm, mm/s, ms).

    Parameters
    ----------
    name : str
        Scenario name (the heading, unless ``title``).
    rows : sequence of lti_microbots.studies.comparison.ComparisonRow
        The rows.
    title : str, optional
        Heading instead of ``name``.

    Returns
    -------
    str
        A level-2 heading, the table and the criteria of its columns.
    """
    n = max((len(r.tracking_std) // 2 for r in rows), default=2)
    ps = ", ".join(f"p{i + 1}" for i in range(n))
    vs = ", ".join(f"v{i + 1}" for i in range(n))
    head = ["controller", "measure", "Ts [ms]", "verdict", f"bias {ps} [mm]",
            f"std {ps} [mm]", f"RMS {ps} [mm]", f"std {vs} [mm/s]", "t_conv (10 um) [s]",
            "max |u| [T/m]", "saturated", "runtime [s]"]

    def cells(values, part):  # positions (part 0) or velocities (part 1) of 2N values
        values = values or [None] * (2 * n)
        return ", ".join(_mm(v) for v in values[part * n:(part + 1) * n])

    body = []
    for r in rows:
        label = r.controller + (" + integral" if r.integral else "")
        body.append([label, r.measure, f"{r.sample_time * 1e3:g}",
                     r.verdict or ("converged" if r.converged else "not run"),
                     cells(r.tracking_bias, 0), cells(r.tracking_std, 0),
                     cells(r.tracking_rms, 0), cells(r.tracking_std, 1),
                     "never" if r.convergence_time is None else f"{r.convergence_time:.3g}",
                     _mm(r.max_abs_u, 1, 3), f"{100 * r.saturation_fraction:.1f} %",
                     f"{r.runtime_s:.2f}"])
    text = f"## {title or name}\n\n" + markdown_table(head, body) + "\n"
    text += (f"\n`verdict`: of the run with the scenario's noise; `converged`: {CONVERGED_RULE}. "
             "bias: mean of x - x_r over the stats window (the std hides it; RMS^2 = "
             "bias^2 + std^2). "
             "`t_conv`: noise-free run, first time after which max_i |p_i - p_ri| < 10 um.\n")
    return text


def compare_dict(name: str, rows) -> dict:
    """The JSON object of ``lti-microbots compare`` (SI).

    Parameters
    ----------
    name : str
        Scenario name.
    rows : sequence of lti_microbots.studies.comparison.ComparisonRow
        The rows (:func:`lti_microbots.studies.comparison.compare`).

    Returns
    -------
    dict
        ``scenario``, ``converged_rule`` (the stated criterion),
        ``convergence_bound`` [m] and ``rows`` (each row's ``to_dict``).
    """
    return {"scenario": name, "converged_rule": CONVERGED_RULE,
            "convergence_bound": CONVERGENCE_BOUND, "rows": [r.to_dict() for r in rows]}


@DOCS
def write_compare_files(name: str, rows, out) -> list[Path]:
    """``<scenario>_compare.json`` (:func:`compare_dict`) and ``.md`` (:func:`compare_markdown`).

    Parameters
    ----------
    name : str
        Scenario name (the file stem and the heading).
    rows : sequence of lti_microbots.studies.comparison.ComparisonRow
        The rows.
    %(out)s

    %(files_written)s
    """
    out = prepare_out(out)
    return [write_json(output_path(out, name, "compare", "json"), compare_dict(name, rows)),
            write_text(output_path(out, name, "compare", "md"), compare_markdown(name, rows))]
