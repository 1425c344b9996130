"""Writing scenarios: the TOML document of a :class:`~lti_microbots.scenario.load.Scenario`.

:func:`scenario_to_dict` gives every table and every key the loader reads
(docs/contract.md section 1, docs/sensing.md, docs/adaptive.md,
docs/nrobots.md), with the values the loader resolved: ``[design]`` or
``[normalized]`` (two robots or a row), ``[gap]``, ``[reference]``,
``[controller]`` (every kind's keys), ``[simulation]``, ``[observer]``,
``[sensing]``, ``[maneuver]`` and ``[truth]``. :func:`scenario_toml` writes it
with :mod:`tomli_w` (no hand-made TOML: every string is escaped by the
writer, every float written exactly), and loading that text gives an equal
scenario (``tests/test_scenario_write.py`` checks the round trip with
hypothesis). Files are written by :mod:`lti_microbots.reports.outputs` (atomically), e.g.
``write_text(path, scenario_toml(scenario))``.
"""

from __future__ import annotations

import re

import tomli_w

from ..base.errors import InputError
from .specs import MissingTable

__all__ = ["scenario_to_dict", "scenario_toml", "toml_comment", "truth_table"]


def _present(part):
    return part is not None and not isinstance(part, MissingTable)


def _floats(values) -> list:
    return [float(v) for v in values]


def _model_tables(scenario) -> dict:
    """``[design]`` (two robots or a row) or ``[normalized]`` (``e`` or ``e_matrix``)."""
    design = scenario.design if _present(scenario.design) else scenario.row_design
    if _present(design):
        robots = design.robots
        return {"design": {"radius": [r.radius for r in robots],
                           "magnetic_ratio": [r.magnetic_ratio for r in robots],
                           "magnetization": float(design.magnetization),
                           "density": [r.density for r in robots],
                           "wall_ratio": [r.wall_ratio for r in robots],
                           "viscosity": float(design.viscosity)}}
    row = scenario.row
    if scenario.n_robots == 2:
        c = scenario.coefficients
        from ..model.row import RowCoefficients

        if row is None or RowCoefficients.from_coefficients(c) == row:
            return {"normalized": {"a": _floats(c.a), "alpha": _floats(c.alpha),
                                   "e": _floats(c.e)}}
    return {"normalized": {"a": _floats(row.a), "alpha": _floats(row.alpha),
                           "e_matrix": [_floats(r) for r in row.e_matrix]}}


def _given(part, **converters) -> dict:
    """``{key: convert(part.<key>)}`` for the keys whose value is not None, in the order given.

    A converter None keeps the value as it is.
    """
    out = {}
    for key, convert in converters.items():
        value = getattr(part, key)
        if value is not None:
            out[key] = value if convert is None else convert(value)
    return out


def _gap_table(gap) -> dict:
    return {"expr": gap.text}


def _reference_table(ref) -> dict:
    return {"x1": float(ref.x1),
            **_given(ref, v1=float, start=None, join_time=float, coast_time=float)}


def _controller_table(ctl) -> dict:
    out = {"kind": ctl.kind, **_given(ctl, gains=_floats, u_max=float),
           "position_scale": float(ctl.position_scale),
           "velocity_scale": float(ctl.velocity_scale),
           **_given(ctl, input_scale=float, integral_scale=float, adapt_spread=float,
                    adapt_vf_std=float),
           "integral": bool(ctl.integral), **_given(ctl, adapt=list, adapt_schedule=bool)}
    for key, value in dict(ctl.options).items():  # the keys other kinds bring (nmpc_*)
        if value is not None:
            out[key] = value
    return out


def _simulation_table(sim) -> dict:
    return {"x0": _floats(sim.x0), "duration": float(sim.duration),
            "sample_time": float(sim.sample_time), "noise_std": _floats(sim.noise_std),
            "seed": int(sim.seed), **_given(sim, stats_window=_floats), "vf": float(sim.vf)}


def _sensing_table(spec) -> dict:
    return {**_given(spec, preset=None, period=float), "delay": int(spec.delay),
            **_given(spec, position_std=_floats, artifact_size=float)}


def _maneuver_table(m) -> dict:
    return {"positions": _floats(m.positions), "velocities": _floats(m.velocities),
            "gap_change": _floats(m.gap_change), "duration": float(m.duration),
            "intervals": int(m.intervals), "margin": float(m.margin),
            "settle": bool(m.settle)}


def truth_table(truth) -> dict:
    """The ``[truth]`` table of a true plant (two robots or a row of N > 2).

    Parameters
    ----------
    truth : Coefficients or RowCoefficients
        The true plant's coefficients.

    Returns
    -------
    dict
        Two robots: ``a``, ``alpha``, ``e`` and ``contact_distance``; a row:
        ``a``, ``alpha``, ``e_matrix`` (N x N) and ``contact_distances`` (N-1),
        SI units.
    """
    if hasattr(truth, "e_matrix"):  # RowCoefficients
        return {"a": _floats(truth.a), "alpha": _floats(truth.alpha),
                "e_matrix": [_floats(r) for r in truth.e_matrix],
                "contact_distances": _floats(truth.contact_distances)}
    return {"a": _floats(truth.a), "alpha": _floats(truth.alpha), "e": _floats(truth.e),
            "contact_distance": float(truth.contact_distance)}


def scenario_to_dict(scenario) -> dict:
    """The TOML document (a dict of tables) of ``scenario``: every table it has, every key.

    Parameters
    ----------
    scenario : lti_microbots.scenario.load.Scenario
        A validated scenario (two robots or an N-robot row).

    Returns
    -------
    dict
        ``name``, ``description`` and one dict per table, in SI units (m, s, T/m,
        Pa s, ...), with the values the loader resolved (e.g. the design's
        densities, the sensing preset's values). Tables the scenario does not
        have are left out. :func:`~lti_microbots.scenario.load.scenario_from_dict`
        of it gives an equal scenario.

    Examples
    --------
    >>> from lti_microbots.scenario.load import load_scenario
    >>> from lti_microbots.scenario.write import scenario_to_dict
    >>> doc = scenario_to_dict(load_scenario("sim1"))
    >>> sorted(doc)
    ['controller', 'description', 'design', 'gap', 'name', 'reference', 'simulation']
    >>> doc["controller"]["gains"]
    [25.0, 25.0, 25.0, 3.0]
    """
    doc = {"name": scenario.name, "description": scenario.description}
    doc.update(_model_tables(scenario))
    _add_tables(doc, scenario, (("gap", _gap_table), ("reference", _reference_table),
                                ("controller", _controller_table),
                                ("simulation", _simulation_table)))
    for key, table in scenario.extensions.items():  # [observer]: as the file gave it
        doc[key] = dict(table)
    _add_tables(doc, scenario, (("sensing", _sensing_table), ("maneuver", _maneuver_table),
                                ("truth", truth_table)))
    return doc


def _add_tables(doc: dict, scenario, writers) -> None:
    """``doc[key] = write(scenario.<key>)`` for each ``(key, write)`` the scenario has."""
    for key, write in writers:
        part = getattr(scenario, key)
        if _present(part):
            doc[key] = write(part)


def toml_comment(text: str) -> str:
    """``text`` as TOML comment lines (``# ...``), control characters made spaces.

    Parameters
    ----------
    text : str
        Free text (may hold untrusted parts such as a scenario name).

    Returns
    -------
    str
        One ``# `` line per line of ``text``, each ending in a newline.
    """
    lines = str(text).split("\n")
    return "".join("# " + re.sub(r"[\x00-\x1f\x7f]+", " ", line).rstrip() + "\n"
                   for line in lines)


def scenario_toml(doc, *, header: str = "") -> str:
    """TOML text of a scenario or of its document, written by :mod:`tomli_w`.

    Parameters
    ----------
    doc : Scenario or dict
        A scenario (:func:`scenario_to_dict` is applied) or its document.
    header : str, optional
        Free text written first as comment lines (:func:`toml_comment`).

    Returns
    -------
    str
        The file's text; loading it gives the scenario back.

    Raises
    ------
    InputError
        A value that a scenario file cannot hold (a non-finite number, a type
        TOML has no syntax for).
    """
    if not isinstance(doc, dict):
        doc = scenario_to_dict(doc)
    _check_finite(doc, "")
    try:
        text = tomli_w.dumps(doc)
    except TypeError as exc:
        raise InputError("scenario", type(doc).__name__,
                         f"cannot be written as TOML ({exc})") from None
    return (toml_comment(header) if header else "") + text


def _check_finite(value, key: str) -> None:
    if isinstance(value, float) and not (value == value and abs(value) != float("inf")):
        raise InputError(key, value, "must be finite to be written to a scenario")
    if isinstance(value, dict):
        for k, v in value.items():
            _check_finite(v, f"{key}.{k}" if key else str(k))
    elif isinstance(value, (list, tuple)):
        for i, v in enumerate(value):
            _check_finite(v, f"{key}[{i}]")
