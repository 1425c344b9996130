"""The grid of a design atlas: ``--vary KEY=LO:HI[:N]`` axes over a scenario's keys.

* :func:`scenario_data`: the parsed TOML document of a scenario (built-in or file);
* :func:`parse_vary`: ``KEY=LO:HI[:N]`` by a regular expression and ``float``/``int``
  (never evaluated);
* :func:`check_axes`: the keys exist, and every value of every axis passes the
  scenario loader's own rules (:func:`~lti_microbots.scenario.load.scenario_from_dict`
  on a modified copy), else :class:`~lti_microbots.base.errors.InputError` naming the key;
* :func:`grid_values`, :func:`set_value`: the grid points and how they are set.
"""

from __future__ import annotations

import copy
import math
import re
from dataclasses import dataclass

import numpy as np

from ...base.errors import InputError
from ...scenario.load import parse_scenario_text, read_scenario_source, scenario_from_dict

__all__ = ["DEFAULT_POINTS_PER_AXIS", "MAX_POINTS", "VaryAxis", "scenario_data", "parse_vary",
           "resolve_axis", "check_axes", "grid_values", "set_value"]

#: Grid points per axis when ``--vary`` gives no N.
DEFAULT_POINTS_PER_AXIS = 10
#: Most grid points of one atlas.
MAX_POINTS = 100_000

_KEY = re.compile(r"^([A-Za-z_][A-Za-z0-9_]*)\.([A-Za-z_][A-Za-z0-9_]*)(?:\[([0-9]+)\])?$")


@dataclass(frozen=True)
class VaryAxis:
    """One ``--vary KEY=LO:HI[:N]`` axis.

    Attributes
    ----------
    key : str
        As written (``"design.radius[1]"``).
    table, name : str
        The TOML table and key (``"design"``, ``"radius"``).
    index : int or None
        Array index, None for a scalar key.
    lo, hi : float
        Range, SI units of the key.
    n : int
        Number of values (linear spacing, both ends included).
    """

    key: str
    table: str
    name: str
    index: int | None
    lo: float
    hi: float
    n: int

    @property
    def values(self) -> np.ndarray:
        """The ``n`` values, ``linspace(lo, hi, n)``."""
        return np.linspace(self.lo, self.hi, self.n)


def scenario_data(name_or_path) -> tuple[dict, str]:
    """The parsed TOML document of a built-in scenario or a file, and its source name.

    Parameters
    ----------
    name_or_path : str or Path
        A built-in name (``sim1``, ...) or a ``.toml`` path.

    Returns
    -------
    data : dict
        The parsed document (not validated).
    source : str
        The name or path.

    Raises
    ------
    InputError
        Unknown name, unreadable or too large file, invalid TOML (the rules of
        :func:`~lti_microbots.scenario.load.read_scenario_source`).
    """
    text, source = read_scenario_source(name_or_path)
    return parse_scenario_text(text, source), str(name_or_path)


def _float(key, text):
    try:
        value = float(text)
    except ValueError:
        raise InputError(key, text, "must be a number") from None
    if not math.isfinite(value):
        raise InputError(key, text, "must be finite")
    return value


def parse_vary(text: str) -> VaryAxis:
    """Parse ``KEY=LO:HI[:N]`` (no evaluation: a regular expression and ``float``/``int``).

    Parameters
    ----------
    text : str
        The ``--vary`` argument, e.g. ``"design.radius[0]=1e-4:3e-4:5"`` (SI values).

    Returns
    -------
    VaryAxis
        Key, bounds (SI) and number of points.

    Raises
    ------
    InputError
        Malformed text, a non-finite bound, ``N < 1``, ``LO >= HI`` with ``N > 1``
        (key ``--vary`` or the KEY itself).
    """
    if not isinstance(text, str) or text.count("=") != 1:
        raise InputError("--vary", text,
                         "must be KEY=LO:HI[:N], e.g. design.radius[1]=0.3e-3:0.5e-3:20")
    key, spec = (s.strip() for s in text.split("="))
    m = _KEY.match(key)
    if not m:
        raise InputError("--vary", text, "KEY must be TABLE.NAME or TABLE.NAME[INDEX], "
                         "e.g. design.radius[1] or design.viscosity")
    parts = spec.split(":")
    if len(parts) not in (2, 3):
        raise InputError(key, spec, "range must be LO:HI or LO:HI:N")
    lo, hi = _float(key, parts[0]), _float(key, parts[1])
    n = DEFAULT_POINTS_PER_AXIS
    if len(parts) == 3:
        try:
            n = int(parts[2])
        except ValueError:
            raise InputError(key, spec,
                             "N (after the second ':') must be an integer >= 1") from None
        if n < 1:
            raise InputError(key, spec, "N (after the second ':') must be an integer >= 1")
    if n > 1 and not lo < hi:
        raise InputError(key, spec, "must have LO < HI (or N = 1)")
    if n == 1 and lo != hi:
        raise InputError(key, spec, "N = 1 needs LO = HI (one value)")
    index = None if m.group(3) is None else int(m.group(3))
    return VaryAxis(key, m.group(1), m.group(2), index, lo, hi, n)


def _leaf(data: dict, axis: VaryAxis):
    """The nominal value of ``axis`` in ``data`` (InputError when the key does not exist)."""
    table = data.get(axis.table)
    if not isinstance(table, dict) or axis.name not in table:
        present = sorted(k for k, v in data.items() if isinstance(v, dict))
        raise InputError(axis.key, f"{axis.lo:.6g}:{axis.hi:.6g}",
                         f"is not a key of the scenario (tables: {', '.join(present)}; "
                         f"no '{axis.name}' in [{axis.table}])"
                         if isinstance(table, dict) else
                         f"is not a key of the scenario (no [{axis.table}] table; tables: "
                         f"{', '.join(present)})")
    value = table[axis.name]
    if axis.index is None:
        if isinstance(value, list):
            raise InputError(axis.key, value, f"is an array of {len(value)}: give an index, "
                             f"e.g. {axis.key}[0]")
        leaf = value
    else:
        if not isinstance(value, list):
            raise InputError(axis.key, value, "is not an array: drop the index")
        if axis.index >= len(value):
            raise InputError(axis.key, value, f"index {axis.index} out of range "
                             f"(the array has {len(value)} values)")
        leaf = value[axis.index]
    if isinstance(leaf, bool) or not isinstance(leaf, (int, float)):
        raise InputError(axis.key, leaf, "is not a number and cannot be varied")
    return float(leaf)


def set_value(data: dict, axis: VaryAxis, *, value: float) -> None:
    """Set ``axis`` to ``value`` in the parsed document ``data`` (in place).

    Parameters
    ----------
    data : dict
        The parsed scenario document (modified).
    axis : VaryAxis
        The key to set.
    value : float
        The value, in the key's SI unit.
    """
    table = data[axis.table]
    if axis.index is None:
        table[axis.name] = float(value)
    else:
        table[axis.name][axis.index] = float(value)


def resolve_axis(data: dict, axis: VaryAxis) -> float:
    """Check that ``axis`` names a numeric key of ``data`` and return its nominal value.

    Parameters
    ----------
    data : dict
        The parsed scenario document (``tomllib``'s tables, keys unchecked).
    axis : VaryAxis
        The varied key.

    Returns
    -------
    float
        The key's value in the document (SI).

    Raises
    ------
    InputError
        The key is missing or not a number.
    """
    return _leaf(data, axis)


def check_axes(data: dict, axes) -> tuple[float, ...]:
    """Validate the axes against the scenario; return the nominal values.

    Each value of each axis (the other keys at their nominal values) goes
    through :func:`~lti_microbots.scenario.load.scenario_from_dict`; a value that
    breaks the loader's rule is refused with the loader's message, under the
    axis key. Rules that couple two varied keys are checked per grid point
    later (such a point gets a reason).

    Raises
    ------
    InputError
        A missing key, a repeated key, more than :data:`MAX_POINTS` points,
        a value outside the key's rule.

    Parameters
    ----------
    data : dict
        The parsed scenario document.
    axes : sequence of VaryAxis
        The varied keys.

    Returns
    -------
    tuple of float
        The nominal value of each axis (SI).
    """
    axes = tuple(axes)
    if not axes:
        raise InputError("--vary", "<missing>", "give at least one --vary KEY=LO:HI[:N]")
    seen = set()
    for ax in axes:
        ident = (ax.table, ax.name, ax.index)
        if ident in seen:
            raise InputError(ax.key, f"{ax.lo:.6g}:{ax.hi:.6g}", "is varied twice")
        seen.add(ident)
    total = math.prod(ax.n for ax in axes)
    if total > MAX_POINTS:
        raise InputError("--vary", total, f"the grid has more than {MAX_POINTS} points")
    nominal = tuple(_leaf(data, ax) for ax in axes)
    for ax in axes:
        for v in ax.values:
            trial = copy.deepcopy(data)
            set_value(trial, ax, value=v)
            try:
                scenario_from_dict(trial, "<atlas>")
            except InputError as exc:
                if exc.key.startswith("gap.expr"):
                    continue  # a formula that fails for this design: the point's reason
                raise InputError(ax.key, float(v),
                                 f"outside the scenario's rules ({exc})") from None
    return nominal


def grid_values(axes) -> list[tuple[float, ...]]:
    """All grid points, the first axis slowest (C order), as tuples of SI values.

    Parameters
    ----------
    axes : sequence of VaryAxis
        The axes.

    Returns
    -------
    list of tuple of float
        One tuple per point, one SI value per axis.
    """
    mesh = np.meshgrid(*[ax.values for ax in axes], indexing="ij")
    return [tuple(float(m.flat[i]) for m in mesh) for i in range(mesh[0].size)]


