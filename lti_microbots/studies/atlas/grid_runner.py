"""Design atlas: Proposition 1 and its cost over a grid of robot designs.

``lti-microbots atlas SCENARIO --vary KEY=LO:HI[:N] [--vary ...]`` takes the
scenario's parsed TOML document, sets the varied keys (``design.radius[1]``,
``design.magnetic_ratio[0]``, ``design.viscosity``, ``normalized.alpha[1]``,
...) to every point of the grid (:mod:`lti_microbots.studies.atlas.grid`), validates
each modified document with the scenario loader's own rules
(:func:`~lti_microbots.scenario.load.scenario_from_dict`) and computes the figures
of each design with the evaluator for its number of robots
(:data:`ROW_EVALUATORS`):

* two robots: :func:`~lti_microbots.studies.atlas.pair.two_robot_figures`,
  Proposition 1 (C1-C3, det Gamma), the reachability Gramian of (8), the
  critical gaps, the peak of u_r and the energies of the standard gap change,
  along the reference that ``plan`` would plan (:mod:`lti_microbots.studies.atlas.pair`);
* N >= 3 robots: :func:`~lti_microbots.studies.atlas.row.row_figures`, the N-robot
  analogues along a fixed open-loop probe (:mod:`lti_microbots.studies.atlas.row`).

Both share the settings and the one rule of what a Gramian resolves
(:mod:`lti_microbots.studies.atlas.figures`).

A design whose planning or analysis fails (a gap that is not positive, an
overflowing Gramian, identical robots, ...) gets a ``reason`` and ``None``
figures; it never stops the atlas. The grid points run in chunks on any
:class:`concurrent.futures.Executor` through the Monte Carlo study's executor
helper.

The names of those modules stay importable from here (``from
lti_microbots.studies.atlas.grid_runner import two_robot_figures`` still works).

Examples
--------
>>> from lti_microbots.studies.atlas.grid_runner import ROW_EVALUATORS
>>> [ROW_EVALUATORS.get(n).__name__ for n in (2, 3, 7)]
['two_robot_figures', 'row_figures', 'row_figures']
>>> ROW_EVALUATORS.get(1) is None
True
"""

from __future__ import annotations

import copy
import math
import time
from collections.abc import Callable
from concurrent.futures import Executor
from dataclasses import dataclass, field

import numpy as np

from ...base.errors import InputError
from ...scenario.load import scenario_from_dict
from .figures import (  # noqa: F401  (re-exported)
    GAP_CHANGE,
    MM_SCALING,
    AtlasSettings,
    GramianFigure,
    _criterion,
    _reason,
    gramian_figure,
    resolved_eigenvalues,
)
from .grid import (  # noqa: F401  (re-exported)
    DEFAULT_POINTS_PER_AXIS,
    MAX_POINTS,
    VaryAxis,
    check_axes,
    grid_values,
    parse_vary,
    resolve_axis,
    scenario_data,
    set_value,
)
from .pair import (  # noqa: F401  (re-exported)
    _state_matrix_along,
    gap_change_energies,
    reference_input,
    two_robot_figures,
)
from .row import (  # noqa: F401  (re-exported)
    ROW_PROBE_DURATION,
    ROW_PROBE_GAP,
    ROW_PROBE_INPUT,
    row_figures,
    row_gap_change_energies,
    row_probe,
    row_probe_contact,
    row_state_matrix,
)

# GAP_CHANGE, MM_SCALING, AtlasSettings, GramianFigure, resolved_eigenvalues,
# gramian_figure (lti_microbots.studies.atlas.figures); gap_change_energies, two_robot_figures
# (lti_microbots.studies.atlas.pair); ROW_PROBE_INPUT, ROW_PROBE_GAP, ROW_PROBE_DURATION,
# row_probe, row_state_matrix, row_gap_change_energies, row_figures
# (lti_microbots.studies.atlas.row); DEFAULT_POINTS_PER_AXIS, MAX_POINTS, VaryAxis,
# scenario_data, parse_vary, resolve_axis, check_axes, grid_values
# (lti_microbots.studies.atlas.grid) stay importable from here.
__all__ = [
    "ROW_EVALUATORS",
    "AtlasChunk",
    "AtlasResult",
    "evaluate_point",
    "evaluate_chunk",
    "run_atlas",
]


def _robots(scenario) -> int:
    return int(scenario.n_robots)


# ---------------------------------------------------------------------------
# the grid


class _RowEvaluators(dict):
    """``ROW_EVALUATORS[N]``: the registered function, else
    :func:`~lti_microbots.studies.atlas.row.row_figures` for N >= 3."""

    def get(self, key, default=None):
        if key in self:
            return self[key]
        if isinstance(key, (int, np.integer)) and key >= 3:
            return row_figures
        return default


#: Figure function per number of robots: ``f(scenario, settings) -> dict``:
#: :func:`~lti_microbots.studies.atlas.pair.two_robot_figures` for 2,
#: :func:`~lti_microbots.studies.atlas.row.row_figures` for 3 (and, through ``get``, any N >= 3).
ROW_EVALUATORS: dict[int, Callable] = _RowEvaluators({2: two_robot_figures, 3: row_figures})


def evaluate_point(data: dict, axes, values, settings: AtlasSettings) -> dict:
    """One grid point: set ``values`` on a copy of ``data``, validate, compute the figures.

    Parameters
    ----------
    data : dict
        The parsed scenario document (not modified).
    axes : sequence of VaryAxis
        The varied keys.
    values : sequence of float
        One SI value per axis.
    settings : AtlasSettings
        Tolerances of the figures.

    Returns
    -------
    dict
        ``values``, the figures of :func:`~lti_microbots.studies.atlas.pair.two_robot_figures`
        or :func:`~lti_microbots.studies.atlas.row.row_figures` (or a ``reason`` when the
        point is not a valid scenario), ``seconds`` and ``cpu_seconds`` [s].
    """
    start, cpu = time.perf_counter(), time.process_time()
    trial = copy.deepcopy(data)
    for ax, v in zip(axes, values, strict=True):
        set_value(trial, ax, value=v)
    try:
        scenario = scenario_from_dict(trial, "<atlas>")
    except InputError as exc:
        out = {"C1": False, "C2": False, "C3": False, "controllable": False, "checked": False,
               "reason": _reason("scenario", exc), "warnings": []}
    else:
        loaded = time.perf_counter() - start
        evaluator = ROW_EVALUATORS.get(_robots(scenario))
        if evaluator is None:
            out = {"C1": False, "C2": False, "C3": False, "controllable": False,
                   "checked": False, "warnings": [],
                   "reason": f"no atlas figures for {_robots(scenario)} robots"}
        else:
            out = evaluator(scenario, settings)
            out.setdefault("timing", {})["scenario"] = loaded
    out = {"values": [float(v) for v in values], **out}
    out["seconds"] = time.perf_counter() - start
    out["cpu_seconds"] = time.process_time() - cpu
    return out


@dataclass(frozen=True)
class AtlasChunk:
    """Grid points for one worker (``start`` and ``inputs``, as the executor helper needs).

    Made by :func:`run_atlas`, evaluated by :func:`evaluate_chunk` (it pickles).

    Attributes
    ----------
    start : int
        Index of the chunk's first point in the grid.
    inputs : tuple of tuple of float
        The points' values (one SI value per axis).
    data : dict
        The parsed scenario document.
    axes : tuple of VaryAxis
        The varied keys.
    settings : AtlasSettings
        Tolerances of the figures.
    """

    start: int
    inputs: tuple
    data: dict
    axes: tuple
    settings: AtlasSettings

    def __len__(self) -> int:
        return len(self.inputs)


def evaluate_chunk(task: AtlasChunk) -> list[dict]:
    """Evaluate every point of a chunk (runs in a worker).

    Parameters
    ----------
    task : AtlasChunk
        The chunk.

    Returns
    -------
    list of dict
        :func:`evaluate_point` of each point, in order.
    """
    return [evaluate_point(task.data, task.axes, v, task.settings) for v in task.inputs]


# ---------------------------------------------------------------------------
# the atlas


@dataclass(frozen=True)
class AtlasResult:
    """An atlas: the axes, the scenario's own design and one figure dict per point.

    Attributes
    ----------
    scenario : str
        Name of the scenario the atlas varies.
    axes : tuple of VaryAxis
        The varied keys.
    nominal : tuple of float
        The scenario's own values of the varied keys (SI).
    points : tuple of dict
        Per grid point (first axis slowest): ``values`` and the figures.
    settings : AtlasSettings
        Tolerances and horizons of the figures.
    elapsed : float
        Wall time [s] of the whole atlas (validation, workers, assembly).
    workers : int
        Worker processes used.
    chunk_size : int
        Points per chunk.
    criterion : str
        The Gramian resolution rule.
    notes : tuple of str
        Free notes (the report puts the machine's load here).
    n_robots : int
        N of the scenario (2: Proposition 1 along the reference; >= 3: the probe).
    """

    scenario: str
    axes: tuple
    nominal: tuple
    points: tuple
    settings: AtlasSettings
    elapsed: float
    workers: int
    chunk_size: int
    criterion: str = ""
    notes: tuple = field(default=())
    n_robots: int = 2

    @property
    def keys(self) -> list[str]:
        """The varied keys, in axis order."""
        return [ax.key for ax in self.axes]

    @property
    def cpu_seconds_per_point(self) -> float:
        """Mean evaluation time of one point [s] (in its worker)."""
        return float(np.mean([p["seconds"] for p in self.points]))

    @property
    def cpu_time_per_point(self) -> float:
        """Mean CPU time of one point [s] (its worker's process time: not the machine's load)."""
        return float(np.mean([p.get("cpu_seconds", math.nan) for p in self.points]))

    def to_dict(self) -> dict:
        """JSON object (docs/atlas.md): ``keys``, ``points`` and the definitions; SI units."""
        from ...base.jsonable import json_safe

        return json_safe({
            "scenario": self.scenario,
            "keys": self.keys,
            "axes": [{"key": a.key, "lo": a.lo, "hi": a.hi, "n": a.n,
                      "values": a.values.tolist()} for a in self.axes],
            "nominal": list(self.nominal),
            "points": list(self.points),
            "gap_change": GAP_CHANGE,
            "gramian": {"t0": 0.0, "kind": "reachability", "scaling": list(MM_SCALING),
                        "units": "mm^2/((T/m)^2 s)", "criterion": self.criterion},
            "units": {"min_det_scaled": "1", "min_abs_det": "SI (det of Gamma of (8))",
                      "gramian_eigenvalues": "mm^2/((T/m)^2 s)", "critical_gaps": "m",
                      "critical_gap_distance": "m", "peak_ur": "T/m", "u_max": "T/m",
                      "energy_gap_change": "(T/m)^2 s", "energy_gap_free": "(T/m)^2 s",
                      "internal_rate": "1/s", "seconds": "s", "cpu_seconds": "s",
                      "timing": "s"},
            "settings": {"points": self.settings.points,
                         "input_points": self.settings.input_points,
                         "gramian_rtol": self.settings.gramian_rtol,
                         "plan_rtol": self.settings.plan_rtol,
                         "row_gramian_rtol": self.settings.row_gramian_rtol},
            "n_robots": self.n_robots,
            "probe": None if self.n_robots == 2 else {
                "input": list(ROW_PROBE_INPUT), "gap": ROW_PROBE_GAP,
                "duration": ROW_PROBE_DURATION, "units": {"input": "T/m", "gap": "m",
                                                          "duration": "s"}},
            "elapsed_s": self.elapsed,
            "cpu_seconds_per_point": self.cpu_seconds_per_point,
            "cpu_time_per_point": self.cpu_time_per_point,
            "workers": self.workers,
            "chunk_size": self.chunk_size,
            "notes": list(self.notes),
        })


def _chunk_size(points: int, workers: int) -> int:
    """Points per chunk: about four chunks per worker (the cost varies across designs)."""
    return max(1, math.ceil(points / (4 * max(1, workers))))


def run_atlas(scenario, axes, *, settings: AtlasSettings | None = None,
              executor: Executor | None = None, workers: int = 1,
              chunk_size: int | None = None,
              progress: Callable[[int], None] | None = None) -> AtlasResult:
    """Compute an atlas over the grid of ``axes`` (see the module notes).

    Parameters
    ----------
    scenario : str, Path or dict
        Built-in name, path to a ``.toml`` file, or an already parsed document.
    axes : sequence of VaryAxis or str
        The axes (``"KEY=LO:HI[:N]"`` strings are parsed).
    settings : AtlasSettings, optional
        Tolerances and horizons of the figures (default ``AtlasSettings()``).
    executor : concurrent.futures.Executor, optional
        Where the chunks run (a process pool, a dask client's executor, ...);
        default: this process when ``workers == 1``, else a process pool.
    workers : int
        Worker processes when no executor is given.
    chunk_size : int, optional
        Points per chunk (never changes a result).
    progress : callable, optional
        Called with the number of points of each finished chunk.

    Raises
    ------
    InputError
        Bad axes (see :func:`~lti_microbots.studies.atlas.grid.check_axes`) or scenario.

    Returns
    -------
    AtlasResult
        The grid, one dict of figures per point, the settings and timings.
    """
    from ..montecarlo.study import execute_chunks

    t_start = time.perf_counter()
    settings = settings or AtlasSettings()
    if isinstance(workers, bool) or not isinstance(workers, (int, np.integer)) or workers < 1:
        raise InputError("workers", workers, "must be an integer >= 1")
    if isinstance(scenario, dict):
        data, source = copy.deepcopy(scenario), "<dict>"
    else:
        data, source = scenario_data(scenario)
    base = scenario_from_dict(copy.deepcopy(data), source)  # the scenario itself is valid
    axes = tuple(parse_vary(a) if isinstance(a, str) else a for a in axes)
    nominal = check_axes(data, axes)
    values = grid_values(axes)
    size = chunk_size or _chunk_size(len(values), workers)
    if isinstance(size, bool) or not isinstance(size, (int, np.integer)) or size < 1:
        raise InputError("chunk_size", size, "must be an integer >= 1")
    tasks = [AtlasChunk(s, tuple(values[s:s + size]), data, axes, settings)
             for s in range(0, len(values), size)]
    parts = execute_chunks(tasks, executor, workers, progress, run=evaluate_chunk, what="points")
    points = tuple(p for task in tasks for p in parts[task.start])
    n_robots = _robots(base)
    rtol = settings.gramian_rtol if n_robots == 2 else settings.row_gramian_rtol
    return AtlasResult(base.name, axes, nominal, points, settings,
                       time.perf_counter() - t_start, int(workers), int(size),
                       _criterion(settings, rtol), n_robots=n_robots)
