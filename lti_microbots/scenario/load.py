"""Scenario files (TOML): one two-robot problem end to end.

The format is fixed by ``docs/contract.md`` section 1; see the README for the
full table of keys. A scenario is untrusted input: it is parsed with
:mod:`tomllib`, every value is checked against its rule, and the gap formula
goes through the whitelist parser of :mod:`lti_microbots.numerics.expressions`;
nothing in the file is ever evaluated as code.

Two built-in scenarios, ``sim1`` and ``sim2`` (Table I of the paper), ship in
the package; :func:`load_scenario` takes such a name or a path.

This module is the public entry: the table dataclasses live in
:mod:`lti_microbots.scenario.specs`, the per-table validators in
:mod:`lti_microbots.scenario.checks` and the ``[sensing]`` table in
:mod:`lti_microbots.estimation.sensing_table`; every public name is re-exported here.
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass, field, replace
from importlib import resources
from pathlib import Path

import numpy as np

from ..base.docstrings import Fragments
from ..base.errors import InputError, PathText
from ..base.limits import check_magnitudes
from ..controllers.registry import COMMON_KEYS, get_kind, kind_names
from ..estimation.sensing_table import SensingSpec, sensing_spec
from ..model.parameters import Coefficients, Design, RowDesign
from ..model.row import RowCoefficients
from ..numerics.expressions import TimeFunction
from .checks import (
    _DESIGN_UNITS,
    _EXTENSION_TABLES,
    _check_controller,
    _check_keys,
    _check_maneuver,
    _check_simulation,
    _check_truth,
    _keyed_under,
    _number,
    _numbers,
    _reference,
    _row_length,
    _table,
    _two_robots_only,
)
from .specs import (
    CONTROLLER_KINDS,
    DEFAULT_INTEGRAL_TIME,
    DEFAULT_JOIN_TIME,
    DEFAULT_MANEUVER_INTERVALS,
    DEFAULT_MANEUVER_MARGIN,
    DEFAULT_SCALES,
    REFERENCE_STARTS,
    ControllerSpec,
    ManeuverSpec,
    MissingTable,
    ReferenceSpec,
    SimulationSpec,
)

__all__ = [
    "BUILTIN_SCENARIOS",
    "CONTROLLER_KINDS",
    "REFERENCE_STARTS",
    "DEFAULT_JOIN_TIME",
    "DEFAULT_SCALES",
    "DEFAULT_INTEGRAL_TIME",
    "DEFAULT_MANEUVER_INTERVALS",
    "DEFAULT_MANEUVER_MARGIN",
    "MAX_SCENARIO_BYTES",
    "MAX_NAME_LENGTH",
    "MAX_STRING_LENGTH",
    "MAX_NESTING_DEPTH",
    "ReferenceSpec",
    "ControllerSpec",
    "SimulationSpec",
    "Scenario",
    "ManeuverSpec",
    "MissingTable",
    "load_scenario",
    "parse_scenario_text",
    "read_scenario_source",
    "scenario_from_dict",
    "scenario_from_text",
]

#: Docstring fragments of the readers of a scenario's text, name or file.
_DOCS = Fragments(
    text="""
        text : str
            The TOML text.""",
    name_or_path="""
        name_or_path : str or Path
            A name of :data:`BUILTIN_SCENARIOS` or the path of a ``.toml`` file.""",
    validated="""
        Returns
        -------
        Scenario
            The validated scenario.""",
)

BUILTIN_SCENARIOS = ("sim1", "sim2")



@dataclass(frozen=True)
class Scenario:
    """A validated two-robot (or N-robot row) problem.

    Attributes
    ----------
    name : str
        Scenario name (untrusted text;
        :func:`lti_microbots.reports.markdown.file_stem` makes file names).
    description : str
        Free text.
    coefficients : Coefficients
        The a, alpha, e of (6), derived from ``design`` or given normalized.
    design : Design or None
        The physical robots, when the file has a ``[design]`` table.
    gap : TimeFunction
        Reference gap f(t) = x_r1(t) - x_r2(t) [m], with exact derivatives.
    reference : ReferenceSpec
        The ``[reference]`` table.
    controller : ControllerSpec
        The ``[controller]`` table.
    simulation : SimulationSpec
        The ``[simulation]`` table.
    extensions : dict
        Raw extension tables (e.g. ``observer``), validated by their users.
    source : str
        Built-in name or file path it came from.
    truth : Coefficients, RowCoefficients or None
        Optional ``[truth]`` table: the coefficients of the TRUE plant when it
        differs from the model the controller is designed on (``coefficients``,
        or ``row`` for N > 2), e.g. a Monte Carlo run replayed from its file.
        ``simulate`` integrates this plant; the reference and gains stay those
        of the model.
    sensing : lti_microbots.estimation.sensing_table.SensingSpec or None
        The ``[sensing]`` table (measurement period, delay, noise, artifact).
    row : RowCoefficients or None
        The coefficients of an N-robot row (``[row]`` or a row ``[design]``).
    row_design : RowDesign or None
        The physical robots of a row, when given by design.
    maneuver : ManeuverSpec or None
        The ``[maneuver]`` table of a row (target gaps, horizon).
    """

    name: str
    description: str
    coefficients: Coefficients
    design: Design | None
    gap: TimeFunction
    reference: ReferenceSpec
    controller: ControllerSpec
    simulation: SimulationSpec
    extensions: dict = field(default_factory=dict, compare=False)
    source: str = ""
    truth: Coefficients | RowCoefficients | None = None
    sensing: SensingSpec | None = None  # the [sensing] table (sensing_table.py)
    row: RowCoefficients | None = None
    row_design: RowDesign | None = None
    maneuver: ManeuverSpec | None = None

    @property
    def n_robots(self) -> int:
        """Number of robots N (2 for the paper's problem)."""
        return 2 if self.row is None else self.row.n_robots

    @property
    def start(self) -> str | None:
        """``reference.start`` as configured: None when not given (the controller kind's
        default applies, :func:`lti_microbots.engine.simulation.reference_start`);
        ``"reference"`` for a row of N > 2 robots, whose reference is its ``[maneuver]``."""
        if isinstance(self.reference, MissingTable):
            return "reference"
        return getattr(self.reference, "start", "reference")

    @property
    def plant_coefficients(self) -> Coefficients | RowCoefficients:
        """The coefficients of the plant that is simulated (``truth`` if given; else the
        model's: the row's for N > 2)."""
        if self.n_robots > 2 and self.truth is None:
            return self.row
        return self.coefficients if self.truth is None else self.truth

    def with_simulation(self, **changes) -> Scenario:
        """Copy with some simulation settings changed (validated and normalized again).

        ``noise_std`` may be a scalar (the same std on all four states).
        """
        sim = _check_simulation(replace(self.simulation, **changes),
                                self.coefficients if self.n_robots == 2 else self.row)
        return _check_limits(replace(self, simulation=sim))

    def with_reference(self, **changes) -> Scenario:
        """Copy with some ``[reference]`` settings changed (``start``, ``join_time``, ...)."""
        ref = replace(self.reference, **changes)
        if ref.start is not None and ref.start not in REFERENCE_STARTS:
            raise InputError("reference.start", ref.start,
                             f"must be one of {', '.join(REFERENCE_STARTS)}")
        for key in ("join_time", "coast_time"):
            v = getattr(ref, key)
            if v is None:
                continue
            low_ok = v >= 0 if key == "coast_time" else v > 0
            if not (np.isfinite(v) and low_ok):
                rule = "must be >= 0" if key == "coast_time" else "must be > 0"
                raise InputError(f"reference.{key}", v, rule, "s")
        return replace(self, reference=ref)

    def to_dict(self) -> dict:
        """The TOML document of this scenario (:func:`.write.scenario_to_dict`).

        Returns
        -------
        dict
            Every table and key the loader reads, SI units; loading it gives an
            equal scenario.
        """
        from .write import scenario_to_dict

        return scenario_to_dict(self)

    def with_controller(self, **changes) -> Scenario:
        """Copy with some controller settings changed (validated and normalized again)."""
        ctl = _check_controller(replace(self.controller, **changes))
        return _check_limits(replace(self, controller=ctl))


def _check_limits(scenario: Scenario) -> Scenario:
    """The work limits and magnitude rules of :mod:`.limits` (docs/limits.md)."""
    if scenario.n_robots > 2:
        return scenario  # N-robot rows: the maneuver planner bounds its own work

    def present(part):
        return None if isinstance(part, MissingTable) else part

    check_magnitudes({"coefficients": scenario.coefficients,
                      "design": scenario.design is not None, "truth": scenario.truth,
                      "gap": present(scenario.gap), "reference": present(scenario.reference),
                      "controller": present(scenario.controller),
                      "simulation": present(scenario.simulation)})
    return scenario


# ---------------------------------------------------------------------------
# loading


def scenario_from_dict(data: dict, source: str = "<dict>") -> Scenario:
    """Validate a parsed TOML document and build a :class:`Scenario`.

    Parameters
    ----------
    data : dict
        The parsed document (untrusted; never evaluated).
    source : str, optional
        Where it came from, for :attr:`Scenario.source` (default ``"<dict>"``).

    Returns
    -------
    Scenario
        The validated scenario (SI units inside).

    Raises
    ------
    InputError
        On any violated rule; the message names the key, the value and the rule.
    """
    if not isinstance(data, dict):
        raise InputError("scenario", data, "must be a TOML document (a table)")
    _check_keys(data, "")
    name = data["name"]
    if not isinstance(name, str) or not name.strip():
        raise InputError("name", name, "must be a non-empty string")
    description = data.get("description", "")
    if not isinstance(description, str):
        raise InputError("description", description, "must be a string")
    n_rob, coefficients, row, design, row_design = _robots(data)
    plant = coefficients if n_rob == 2 else row  # what [simulation] and [truth] are checked on

    gap = MissingTable("gap")
    if "gap" in data:
        g = _table(data, "gap")
        if not isinstance(g["expr"], str):
            raise InputError("gap.expr", g["expr"], "must be a string formula in t")
        gap = TimeFunction.from_text(g["expr"], coefficients.constants(), key="gap.expr")
    reference = MissingTable("reference")
    if "reference" in data:
        reference = _reference(_table(data, "reference"), coefficients)
    controller = MissingTable("controller")
    if "controller" in data:
        controller = _controller_table(_table(data, "controller"), n_rob)
    simulation = MissingTable("simulation")
    if "simulation" in data:
        s = _table(data, "simulation")
        simulation = _check_simulation(
            SimulationSpec(s["x0"], s["duration"], s["sample_time"], s.get("noise_std", 0.0),
                           s.get("seed", 0), s.get("stats_window"), s.get("vf", 0.0)),
            plant,
        )
    maneuver = None
    if "maneuver" in data:
        maneuver = _check_maneuver(_table(data, "maneuver"), row)
    truth = None
    if "truth" in data:  # the TRUE plant (two robots, or a row of N > 2)
        truth = _check_truth(_table(data, "truth"), plant,
                             simulation if "simulation" in data else None)
    sensing = None
    if "sensing" in data:
        sensing, simulation = _sensing_table(data, simulation, n_rob)

    return _check_limits(Scenario(name.strip(), description, coefficients, design, gap,
                                  reference, controller, simulation, _extension_tables(data),
                                  source, truth, sensing=sensing, row=row,
                                  row_design=row_design, maneuver=maneuver))


def _robots(data: dict) -> tuple:
    """The robots of ``[design]`` or ``[normalized]`` (exactly one of them).

    Returns ``(N, coefficients, row, design, row_design)``: for a row of
    N > 2 robots ``coefficients`` (and ``design``, given by design) are
    :class:`MissingTable` placeholders, and ``[gap]`` and ``[reference]`` are
    refused.
    """
    has_design, has_norm = "design" in data, "normalized" in data
    if has_design == has_norm:
        raise InputError("design/normalized", "both" if has_design else "neither",
                         "exactly one of [design] and [normalized] is required")
    if has_design:
        n_rob, coefficients, row, design, row_design = _design_robots(_table(data, "design"))
    else:
        n_rob, coefficients, row = _normalized_robots(_table(data, "normalized"))
        design = row_design = None
    if n_rob > 2:
        coefficients = _two_robots_only(n_rob, "Coefficients (a1, a2, e1, e2, chi)")
        design = _two_robots_only(n_rob, "the two-robot Design") if has_design else None
        for key in ("gap", "reference"):
            if key in data:
                raise InputError(key, "<table>", f"applies to two robots only (here N = "
                                 f"{n_rob}); an N-robot row is planned by its [maneuver] table")
    return n_rob, coefficients, row, design, row_design


def _design_robots(d: dict) -> tuple:
    """``(N, Coefficients or None, RowCoefficients, Design or None, RowDesign)`` of a
    ``[design]`` table (the two-robot ``Design`` and ``Coefficients`` for N = 2 only)."""
    n_rob = _row_length("design.radius", d["radius"])
    radius = _numbers("design.radius", d["radius"], n_rob, "m")
    ratio = _numbers("design.magnetic_ratio", d["magnetic_ratio"], n_rob)
    wall = _numbers("design.wall_ratio", d["wall_ratio"], n_rob)
    density = _numbers("design.density", d["density"], n_rob, "kg/m^3") if "density" in d \
        else None
    magnetization = _number("design.magnetization", d["magnetization"], "A/m")
    viscosity = _number("design.viscosity", d["viscosity"], "Pa.s")
    design = coefficients = None
    try:
        if n_rob == 2:  # first: the two-robot messages stay as they were
            design = Design.from_lists(radius, ratio, wall, density, magnetization,
                                       viscosity)
            coefficients = design.coefficients()
        row_design = RowDesign.from_lists(radius, ratio, wall, density, magnetization,
                                          viscosity)
        row = RowCoefficients.from_design(row_design)
    except InputError as exc:
        base = exc.key.removeprefix("derived ").split("[")[0]
        key = exc.key if exc.key.startswith("derived ") else f"design.{exc.key}"
        raise InputError(key, exc.value, exc.rule, _DESIGN_UNITS.get(base, "")) from None
    return n_rob, coefficients, row, design, row_design


def _normalized_robots(nt: dict) -> tuple:
    """``(N, Coefficients or None, RowCoefficients)`` of a ``[normalized]`` table: ``e``
    for two robots, or an N x N ``e_matrix`` (Coefficients for N = 2 only)."""
    n_rob = _row_length("normalized.a", nt["a"])
    a = _numbers("normalized.a", nt["a"], n_rob, "1/s")
    alpha = _numbers("normalized.alpha", nt["alpha"], n_rob, "m/s^2 per T/m")
    if ("e" in nt) == ("e_matrix" in nt):
        raise InputError("normalized.e/e_matrix", "both" if "e" in nt else "neither",
                         "exactly one of e (two robots) and e_matrix (N x N) is required")
    coefficients = None
    with _keyed_under("normalized"):
        if "e" in nt:
            if n_rob != 2:
                raise InputError("normalized.e", nt["e"], f"is for two robots; with N = "
                                 f"{n_rob} robots give e_matrix ({n_rob} x {n_rob})")
            e = _numbers("normalized.e", nt["e"], 2, "m^5/s^2")
            coefficients = Coefficients(a, alpha, e)
            row = RowCoefficients.from_coefficients(coefficients)
        else:
            em = nt["e_matrix"]
            if not isinstance(em, (list, tuple)) or len(em) != n_rob:
                raise InputError("normalized.e_matrix", em,
                                 f"must be an {n_rob} x {n_rob} matrix (a list of {n_rob} "
                                 "lists)", "m^5/s^2")
            em = tuple(_numbers(f"normalized.e_matrix[{i}]", r, n_rob, "m^5/s^2")
                       for i, r in enumerate(em))
            row = RowCoefficients(a, alpha, em)
            if n_rob == 2:
                coefficients = row.pair()
    return n_rob, coefficients, row


def _controller_table(c: dict, n_rob: int) -> ControllerSpec:
    """The ``[controller]`` table: its kind must run N robots; unknown keys are its options."""
    gains = _numbers("controller.gains", c["gains"], 4) if "gains" in c else None
    u_max = _number("controller.u_max", c["u_max"], "T/m") if "u_max" in c else None
    kind = c.get("kind", "backstepping" if n_rob == 2 else "tvlqr")
    spec = get_kind(kind)
    if not spec.supports(n_rob):
        raise InputError("controller.kind", kind,
                         f"runs rows of at most {spec.max_robots} robots; for N = {n_rob} "
                         f"robots use one of {', '.join(kind_names(n_robots=n_rob))}")
    options = {k: v for k, v in c.items() if k not in COMMON_KEYS}
    return _check_controller(ControllerSpec(
        gains, u_max, kind,
        c.get("position_scale", DEFAULT_SCALES["position_scale"]),
        c.get("velocity_scale", DEFAULT_SCALES["velocity_scale"]), c.get("input_scale"),
        c.get("integral", False), c.get("integral_scale"), c.get("adapt"),
        c.get("adapt_spread"), c.get("adapt_vf_std"), c.get("adapt_schedule"), options))


def _sensing_table(data: dict, simulation, n_rob: int) -> tuple[SensingSpec, SimulationSpec]:
    """The ``[sensing]`` table (measurement period, delay, per-robot noise, artifact;
    two robots, with a ``[simulation]``), and the simulation with its position noise."""
    if not isinstance(data["sensing"], dict):
        raise InputError("sensing", data["sensing"], "must be a table")
    if "simulation" not in data:
        raise InputError("sensing", "<table>", "needs a [simulation] table (its "
                         "sample_time is the control period)")
    if n_rob > 2:
        raise InputError("sensing", "<table>", f"applies to two robots only (here N = "
                         f"{n_rob})")
    sensing = sensing_spec(data["sensing"], sample_time=simulation.sample_time,
                           duration=simulation.duration)
    if sensing.position_std is not None:  # the position noise per robot
        simulation = replace(simulation, noise_std=tuple(sensing.position_std)
                             + tuple(simulation.noise_std[2:]))
    return sensing, simulation


def _extension_tables(data: dict) -> dict:
    """The extension tables present (``[observer]``), as raw dicts."""
    extensions = {}
    for key in _EXTENSION_TABLES:
        if key in data:
            if not isinstance(data[key], dict):
                raise InputError(key, data[key], "must be a table")
            extensions[key] = dict(data[key])
    return extensions


#: Largest scenario file [bytes]; comments count (checked before the file is read).
MAX_SCENARIO_BYTES = 1_000_000
#: Longest ``name`` [characters].
MAX_NAME_LENGTH = 200
#: Longest other string in a scenario (description, gap formula, ...) [characters].
MAX_STRING_LENGTH = 10_000


#: Deepest nesting of tables and arrays [levels] (the format's deepest is 4:
#: ``normalized.e_matrix[i][j]``); deeper documents are refused before any walk.
MAX_NESTING_DEPTH = 16


def _shown_path(parts: list) -> str:
    """The dotted key of ``parts`` (``a.b[0]``), cut after a few levels."""
    text = ""
    for i, p in enumerate(parts):
        if i == 8:
            return text + "..."
        text += f"[{p}]" if isinstance(p, int) else (f".{p}" if text else str(p))
    return text


def _check_string_lengths(value, key: str = "") -> None:
    """Refuse over-long strings and too deep nesting anywhere in parsed TOML.

    ``name`` has its own cap. The walk uses its own stack (no recursion), so a
    dotted header ``[a.a.a...]`` a million levels deep is refused, not a
    :class:`RecursionError`.
    """
    stack = [(value, [key] if key else [])]
    while stack:
        value, parts = stack.pop()
        if len(parts) > MAX_NESTING_DEPTH:
            what = "<table>" if isinstance(value, dict) else "<nested value>"
            raise InputError(_shown_path(parts), what,
                             f"is nested more than {MAX_NESTING_DEPTH} levels deep (tables "
                             "and arrays; a scenario needs at most 4)")
        if isinstance(value, str):
            cap = MAX_NAME_LENGTH if parts == ["name"] else MAX_STRING_LENGTH
            if len(value) > cap:
                raise InputError(_shown_path(parts), value[:40] + "...",
                                 f"is {len(value)} characters long: must be at most {cap}")
        elif isinstance(value, dict):
            stack.extend((v, [*parts, str(k)]) for k, v in reversed(value.items()))
        elif isinstance(value, list):
            stack.extend((v, [*parts, i]) for i, v in reversed(list(enumerate(value))))


@_DOCS
def parse_scenario_text(text: str, source: str = "<text>") -> dict:
    """The TOML document of a scenario text, checked for size and string lengths only.

    Parameters
    ----------
    %(text)s
    source : str, optional
        Where it came from (default ``"<text>"``); a
        :class:`~lti_microbots.base.errors.PathText` is named in full in errors.

    Returns
    -------
    dict
        The parsed document (not validated against the scenario rules).

    Raises
    ------
    InputError
        Too long, or not valid TOML.
    """
    if len(text) > MAX_SCENARIO_BYTES or len(text.encode("utf-8", "surrogatepass")) > \
            MAX_SCENARIO_BYTES:
        raise InputError("scenario", source, f"is larger than the limit of "
                         f"{MAX_SCENARIO_BYTES} bytes (comments count)")
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise InputError("scenario", source, f"is not valid TOML ({exc})") from None
    except (ValueError, RecursionError) as exc:  # huge integers, absurd nesting
        raise InputError("scenario", source,
                         f"cannot be read as TOML ({type(exc).__name__}: {exc})") from None
    _check_string_lengths(data)
    return data


@_DOCS
def read_scenario_source(name_or_path: str | Path) -> tuple[str, str]:
    """The TOML text of a built-in scenario or a file, and where it came from.

    Parameters
    ----------
    %(name_or_path)s

    Returns
    -------
    text : str
        The TOML text (a file is read up to :data:`MAX_SCENARIO_BYTES`).
    source : str
        The built-in name, or the path as given, a :class:`~lti_microbots.base.errors.PathText`
        (errors name it in full).

    Raises
    ------
    InputError
        Unknown name, missing, too large or unreadable file.
    """
    key = str(name_or_path)
    if key in BUILTIN_SCENARIOS:
        return resources.files("lti_microbots").joinpath(f"scenarios/{key}.toml").read_text(), key
    path, shown = Path(key), PathText(key)  # errors name the path as it was given
    if not path.is_file():
        raise InputError("scenario", shown, "must be a built-in name "
                         f"({', '.join(BUILTIN_SCENARIOS)}) or an existing .toml file")
    try:
        size = path.stat().st_size
        if size > MAX_SCENARIO_BYTES:
            raise InputError("scenario", shown, f"is {size} bytes: must be at most "
                             f"{MAX_SCENARIO_BYTES} bytes (comments count)")
        with path.open("rb") as fh:  # read at most the cap, even if the file grew
            raw = fh.read(MAX_SCENARIO_BYTES + 1)
        if len(raw) > MAX_SCENARIO_BYTES:
            raise InputError("scenario", shown, f"must be at most {MAX_SCENARIO_BYTES} bytes "
                             "(comments count)")
        return raw.decode("utf-8"), shown
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError("scenario", shown, f"cannot be read ({exc})") from None


@_DOCS
def scenario_from_text(text: str, source: str | Path = "<text>") -> Scenario:
    """Parse TOML text and validate it (see :func:`scenario_from_dict`).

    The text may be at most :data:`MAX_SCENARIO_BYTES` bytes (UTF-8), the name
    :data:`MAX_NAME_LENGTH` characters and every other string
    :data:`MAX_STRING_LENGTH` characters.

    Parameters
    ----------
    %(text)s
    source : str, optional
        Where it came from (default ``"<text>"``).

    %(validated)s

    Raises
    ------
    InputError
        Too long, not valid TOML, or any rule of :func:`scenario_from_dict`.
    """
    return scenario_from_dict(parse_scenario_text(text, source), str(source))


@_DOCS
def load_scenario(name_or_path: str | Path) -> Scenario:
    """Load a built-in scenario by name (``sim1``, ``sim2``, ...) or a TOML file by path.

    Parameters
    ----------
    %(name_or_path)s

    %(validated)s

    Raises
    ------
    InputError
        Unknown name, unreadable file, or an invalid scenario.

    Examples
    --------
    >>> from lti_microbots.scenario.load import load_scenario
    >>> s = load_scenario("sim1")
    >>> s.name, s.simulation.sample_time
    ('sim1', 0.001)
    """
    text, source = read_scenario_source(name_or_path)
    return scenario_from_dict(parse_scenario_text(text, source), str(name_or_path))
