"""Replayable scenario files of Monte Carlo runs: the true plant under the nominal controller.

:func:`scenario_toml` writes run ``i`` of a study as a scenario file: the
model tables are the study's **nominal** model (the controller's), ``[truth]``
holds the run's **true** plant, ``[simulation]`` its initial state and noise
seed; :func:`replay_run` simulates it again, bit for bit. A row of N > 2
robots is written the same way: its nominal ``[design]``/``[normalized]`` and
``[maneuver]`` (the controller's reference), and a ``[truth]`` of ``a``,
``alpha`` (N values), ``e_matrix`` (N x N) and ``contact_distances`` (N-1).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ...controllers.registry import get_kind
from ...engine.simulation import LoopPlan, SimulationResult, prepare_loop, simulate
from ...scenario.load import Scenario, load_scenario, scenario_from_text
from ...scenario.write import scenario_to_dict
from ...scenario.write import scenario_toml as toml_text
from .draws import RunInputs

__all__ = ["scenario_toml", "run_scenario", "replay_run"]


def _floats(values) -> list:
    return [float(v) for v in values]


def scenario_toml(nominal: Scenario, inputs: RunInputs, index: int, *, spread: float = 0.0,
                  seed: int = 0, local: int | None = None, controller: str | None = None,
                  observer: tuple | None = None) -> str:
    """Scenario file (TOML text) of run ``index``: nominal model, ``[truth]`` plant, x0, seed.

    The nominal scenario's own document (:func:`~lti_microbots.scenario.write.scenario_to_dict`:
    every table and key, the adaptive and integral keys, ``[sensing]``, ``[observer]``)
    with the run's ``[truth]``, initial state and noise seed, written by :mod:`tomli_w`.

    Parameters
    ----------
    nominal : Scenario
        The study's nominal scenario (the controller's model).
    inputs : RunInputs
        The drawn runs (:func:`~lti_microbots.studies.montecarlo.draws.draw_runs`).
    index : int
        The run's index in the study (names the file).
    spread : float
        The study's relative parameter spread [-] (in the name and header).
    seed : int
        The study seed (in the header).
    local : int, optional
        The run's row in ``inputs`` (default ``index``).
    controller : str, optional
        The controller kind the study ran (default the scenario's).
    observer : tuple, optional
        The lqg/adaptive filter's ``(model, noise_std)`` (noise std in SI units).

    Returns
    -------
    str
        A scenario file that :func:`~lti_microbots.scenario.load.scenario_from_text` accepts.

    Raises
    ------
    InputError
        A non-finite number in the run's inputs.
    """
    j = index if local is None else local
    doc = scenario_to_dict(nominal)
    doc["name"] = f"{nominal.name}-mc-s{spread:g}-run{index}"
    doc["description"] = f"Monte Carlo run {index} of {nominal.name}"
    if inputs.e.ndim == 2:  # two robots
        doc["truth"] = {"a": _floats(inputs.a[j]), "alpha": _floats(inputs.alpha[j]),
                        "e": _floats(inputs.e[j]),
                        "contact_distance": float(inputs.contact_distance[j])}
    else:  # a row of N > 2: the interaction matrix and the N-1 contact distances
        doc["truth"] = {"a": _floats(inputs.a[j]), "alpha": _floats(inputs.alpha[j]),
                        "e_matrix": [_floats(r) for r in inputs.e[j]],
                        "contact_distances": _floats(inputs.contact_distance[j])}
    doc["simulation"].update(x0=_floats(inputs.x0[j]), seed=int(inputs.noise_seed[j]))
    if controller is not None:
        doc["controller"]["kind"] = controller
    if observer is None:  # the study fed back the measured state: no EKF in the replay
        doc.pop("observer", None)
    else:
        doc["observer"] = {**doc.get("observer", {}), "model": str(observer[0]),
                           "noise_std": _floats(observer[1])}
    header = (f"Monte Carlo run {index} of scenario {nominal.name} (spread {spread:g}, study "
              f"seed {seed}).\nThe model tables ([design]/[normalized]) are the study's "
              "NOMINAL model, on which the\ncontroller is designed; [truth] holds the run's "
              "TRUE plant. Replay it exactly with\n  lti-microbots simulate <this file>")
    if inputs.design is not None:
        d = {k: inputs.design[k][j] for k in ("radius", "magnetic_ratio", "wall_ratio",
                                               "viscosity", "density")}
        header += "\ntrue design: " + ", ".join(
            f"{k} = {np.asarray(v).tolist()}" for k, v in d.items())
    return toml_text(doc, header=header)


def run_scenario(nominal: Scenario, inputs: RunInputs, index: int, **kw) -> Scenario:
    """The validated true-plant :class:`Scenario` of run ``index`` (see :func:`scenario_toml`).

    Parameters
    ----------
    nominal : Scenario
        The study's nominal scenario.
    inputs : RunInputs
        The drawn runs.
    index : int
        The run's index in the study.
    **kw
        ``spread``, ``seed``, ``local``, ``controller``, ``observer`` of
        :func:`scenario_toml`.

    Returns
    -------
    Scenario
        The run's scenario (nominal model, ``[truth]`` plant, x0 [m, m/s], noise seed).
    """
    return scenario_from_text(scenario_toml(nominal, inputs, index, **kw),
                              f"<Monte Carlo run {index}>")


def replay_run(nominal, run, *, plan: LoopPlan | None = None) -> SimulationResult:
    """Replay one run: its true plant under the nominal controller.

    Parameters
    ----------
    nominal : Scenario, str or Path
        The study's scenario (built-in name or path).
    run : RunRecord, Scenario, str or Path
        The run (a record, a true-plant scenario, its TOML text or a path to it).
    plan : LoopPlan, optional
        The nominal plan (default: planned on ``nominal`` with the run's
        controller kind and, for lqg/adaptive, its ``[observer] model``).

    Returns
    -------
    SimulationResult
        The run again (the same numbers as in the study, bit for bit).
    """
    nominal = nominal if isinstance(nominal, Scenario) else load_scenario(nominal)
    if not isinstance(run, (Scenario, Path, str)):  # a RunRecord (or alike)
        run = run.scenario_toml
    if isinstance(run, Scenario):
        true = run
    elif isinstance(run, Path) or (isinstance(run, str) and "\n" not in run):
        true = load_scenario(run)
    else:
        true = scenario_from_text(run, "<replay>")
    if plan is None:  # the study's plan: the nominal model, the run's controller and filter
        kind = true.controller.kind
        measure = (true.extensions.get("observer", {}).get("model")
                   if get_kind(kind).measures else None)  # a kind with a filter
        plan = prepare_loop(nominal, kind=kind, measure=measure)  # a row: replans its maneuver
    return simulate(true, plan=plan)
