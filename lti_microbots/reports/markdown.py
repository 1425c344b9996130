"""Human-readable and JSON renderings of results (SI in JSON, mm where people read)."""

from __future__ import annotations

import re
from typing import TYPE_CHECKING

from ..base.jsonable import json_safe

if TYPE_CHECKING:  # the scenario layer (sympy for the gap) loads only when a command needs it
    from ..scenario.load import Scenario

__all__ = ["params_dict", "row_params_dict", "params_text", "markdown_table", "file_stem",
           "json_safe"]


#: Longest stem :func:`file_stem` returns [characters].
MAX_STEM = 96


def file_stem(name: str) -> str:
    """A safe file name stem from a scenario name (untrusted input).

    Parameters
    ----------
    name : str
        Any text (``"../../x"``, ``"/abs"``, NUL bytes, spaces, ...).

    Returns
    -------
    str
        ``[A-Za-z0-9_.-]`` only, no leading dot, never empty, at most
        :data:`MAX_STEM` characters. A name that is already such a stem is
        kept as it is; any other (characters replaced or dropped, a leading
        dot, too long) keeps a readable part (runs of other characters become
        ``_``) and gets ``_`` and 12 hex digits of the SHA-256 of the whole
        name, so distinct names give distinct stems (200 x "é" and 200 x "𝔸"
        no longer both give ``_``). It never contains a path separator, so it
        cannot leave the directory it is joined to.

    Examples
    --------
    >>> from lti_microbots.reports.markdown import file_stem
    >>> file_stem("sim1")
    'sim1'
    >>> file_stem("../../ESCAPED")
    'ESCAPED_667db170214e'
    """
    name = str(name)
    stem = re.sub(r"[^A-Za-z0-9_.-]+", "_", name).lstrip(".")
    if stem == name and 0 < len(stem) <= MAX_STEM:
        return stem
    import hashlib

    digest = hashlib.sha256(name.encode("utf-8", "surrogateescape")).hexdigest()[:12]
    head = stem.strip("_.")[:MAX_STEM - 13].rstrip("_.") or "scenario"
    return f"{head}_{digest}"


def params_dict(scenario: Scenario) -> dict:
    """JSON object of ``lti-microbots params`` (docs/contract.md section 3, plus extras).

    Every N has ``n_robots`` and ``e_matrix`` (N x N); ``chi`` and ``e`` are
    the two-robot keys (absent for N > 2, see :func:`row_params_dict`).

    Parameters
    ----------
    scenario : lti_microbots.scenario.load.Scenario
        The scenario.

    Returns
    -------
    dict
        Coefficients of (6) in SI units (a [1/s], alpha [m/s^2 per T/m],
        e [m^5/s^2], ...) and a ``units`` mapping.
    """
    from ..base.json_units import PARAMS_UNITS, units_for

    if scenario.n_robots > 2:
        out = row_params_dict(scenario)
        out["units"] = units_for(out, PARAMS_UNITS)
        return out
    c = scenario.coefficients
    out = {
        "name": scenario.name,
        "a": list(c.a),
        "alpha": list(c.alpha),
        "e": list(c.e),
        "chi": list(c.chi),
        "contact_distance": c.contact_distance,
        "same_sensitivity": c.same_sensitivity,
        "n_robots": 2,
        "e_matrix": [[0.0, c.e[0]], [c.e[1], 0.0]],
    }
    if scenario.design is not None:
        d = scenario.design
        out["design"] = _design_dict(d)
    out["units"] = units_for(out, PARAMS_UNITS)
    return out


def _design_dict(d) -> dict:
    """The physical design of ``params --json`` (a Design or a RowDesign; SI)."""
    return {
        "radius": [r.radius for r in d.robots],
        "magnetic_ratio": [r.magnetic_ratio for r in d.robots],
        "density": [r.density for r in d.robots],
        "wall_ratio": [r.wall_ratio for r in d.robots],
        "magnetization": d.magnetization,
        "viscosity": d.viscosity,
        "mass": list(d.masses),
        "magnetic_moment": list(d.moments),
    }


def row_params_dict(scenario: Scenario) -> dict:
    """``params --json`` of an N-robot row: a, alpha (N), e_matrix (N x N), contact distances.

    Parameters
    ----------
    scenario : lti_microbots.scenario.load.Scenario
        A scenario with a row (``scenario.row``).

    Returns
    -------
    dict
        The row's coefficients in SI units and a ``units`` mapping.
    """
    c = scenario.row
    out = {"name": scenario.name, "n_robots": c.n_robots, "a": list(c.a),
           "alpha": list(c.alpha), "e_matrix": [list(r) for r in c.e_matrix],
           "contact_distances": list(c.contact_distances)}
    d = scenario.row_design
    if d is not None:
        out["design"] = _design_dict(d)
    return out


def _row_params_text(scenario: Scenario, markdown: bool) -> str:
    """:func:`params_text` of an N-robot row."""
    c, d = scenario.row, scenario.row_design
    n = c.n_robots
    rows = []
    if d is not None:
        rows += [["radius r_i", *(f"{r.radius * 1e3:.6g}" for r in d.robots), "mm"],
                 ["density rho_i", *(f"{r.density:.6g}" for r in d.robots), "kg/m^3"],
                 ["mass m_i", *(f"{m:.6g}" for m in d.masses), "kg"],
                 ["magnetic moment M_i", *(f"{m:.6g}" for m in d.moments), "A m^2"]]
    rows += [["a_i (drag, eq. 1)", *(f"{v:.6g}" for v in c.a), "1/s"],
             ["alpha_i (magnetic, eq. 2)", *(f"{v:.6g}" for v in c.alpha), "m/s^2 per T/m"]]
    rows += [[f"e_{i + 1}j (robot j on robot {i + 1})", *(f"{v:.6g}" for v in c.e_matrix[i]),
              "m^5/s^2"] for i in range(n)]
    names = [f"robot {i + 1}" for i in range(n)]
    contact = ", ".join(f"{v * 1e3:.6g}" for v in c.contact_distances)
    if markdown:
        text = f"# Coefficients of scenario `{scenario.name}` ({n} robots)\n\n"
        text += f"{scenario.description}\n\n" if scenario.description else ""
        text += markdown_table(["quantity", *names, "unit"], rows)
        text += f"\nNeighbour contact distances: {contact} mm.\n"
        return text
    width = max(len(r[0]) for r in rows)
    lines = [f"scenario {scenario.name} ({n} robots): {scenario.description}".rstrip(": ")]
    lines.append(f"{'':{width}}" + "".join(f"  {x:>12}" for x in names))
    lines += [f"{r[0]:{width}}" + "".join(f"  {x:>12}" for x in r[1:-1]) + f"  {r[-1]}"
              for r in rows]
    lines.append(f"neighbour contact distances: {contact} mm")
    return "\n".join(lines) + "\n"


def markdown_table(header: list[str], rows: list[list[str]]) -> str:
    """A GitHub-flavoured Markdown table.

    Parameters
    ----------
    header : list of str
        Column titles.
    rows : list of list of str
        The cells, one list per row.

    Returns
    -------
    str
        The table, one line per row, ending with a newline.

    Examples
    --------
    >>> from lti_microbots.reports.markdown import markdown_table
    >>> text = markdown_table(["x [mm]", "y"], [["1", "2"]])
    >>> len(text.splitlines()), text.splitlines()[2].split()[1]
    (3, '1')
    """
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(str(x) for x in row) + " |" for row in rows]
    return "\n".join(lines) + "\n"


def params_text(scenario: Scenario, markdown: bool = False) -> str:
    """Readable summary of the coefficients of (6) for ``scenario``.

    Parameters
    ----------
    scenario : lti_microbots.scenario.load.Scenario
        The scenario.
    markdown : bool, optional
        Markdown (a table) instead of plain text (default False).

    Returns
    -------
    str
        The summary (mm where people read).
    """
    if scenario.n_robots > 2:
        return _row_params_text(scenario, markdown)
    c = scenario.coefficients
    rows = [
        ["a_i (drag, eq. 1)", f"{c.a[0]:.6g}", f"{c.a[1]:.6g}", "1/s"],
        ["alpha_i (magnetic, eq. 2)", f"{c.alpha[0]:.6g}", f"{c.alpha[1]:.6g}",
         "m/s^2 per T/m"],
        ["e_i (interaction, eq. 6)", f"{c.e[0]:.6g}", f"{c.e[1]:.6g}", "m^5/s^2"],
    ]
    if scenario.design is not None:
        d = scenario.design
        rows = [
            ["radius r_i", f"{d.robots[0].radius * 1e3:.6g}", f"{d.robots[1].radius * 1e3:.6g}",
             "mm"],
            ["density rho_i", f"{d.robots[0].density:.6g}", f"{d.robots[1].density:.6g}",
             "kg/m^3"],
            ["mass m_i", f"{d.masses[0]:.6g}", f"{d.masses[1]:.6g}", "kg"],
            ["magnetic moment M_i", f"{d.moments[0]:.6g}", f"{d.moments[1]:.6g}", "A m^2"],
        ] + rows
    chi_rows = [[f"chi{i + 1}", f"{v:.6g}"] for i, v in enumerate(c.chi)]
    contact = (f"{c.contact_distance * 1e3:.6g} mm (r1 + r2)" if c.contact_distance > 0
               else "0 (normalized scenario)")
    if markdown:
        text = f"# Coefficients of scenario `{scenario.name}`\n\n{scenario.description}\n\n"
        text += markdown_table(["quantity", "robot 1", "robot 2", "unit"], rows)
        text += "\n" + markdown_table(["Proposition 1", "value"], chi_rows)
        text += f"\nContact distance: {contact}.\n"
        return text
    width = max(len(r[0]) for r in rows)
    lines = [f"scenario {scenario.name}: {scenario.description}".rstrip(": ")]
    lines.append(f"{'':{width}}  {'robot 1':>12}  {'robot 2':>12}")
    lines += [f"{r[0]:{width}}  {r[1]:>12}  {r[2]:>12}  {r[3]}" for r in rows]
    lines.append("  ".join(f"{r[0]} = {r[1]}" for r in chi_rows))
    lines.append(f"contact distance: {contact}")
    return "\n".join(lines) + "\n"
