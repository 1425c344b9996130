"""Replayable scenario files of Monte Carlo runs: the true plant under the nominal controller.

:func:`scenario_toml` writes run ``i`` of a study as a scenario file: the
model tables are the study's **nominal** model (the controller's), ``[truth]``
holds the run's **true** plant, ``[simulation]`` its initial state and noise
seed; :func:`replay_run` simulates it again, bit for bit.
"""

from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np

from ...base.errors import InputError
from ...engine.simulation import LoopPlan, SimulationResult, prepare_loop, simulate
from ...scenario.load import Scenario, load_scenario, scenario_from_text
from .draws import RunInputs

__all__ = ["scenario_toml", "run_scenario", "replay_run"]


_TOML_ESCAPES = {'"': '\\"', "\\": "\\\\", "\b": "\\b", "\t": "\\t", "\n": "\\n",
                 "\f": "\\f", "\r": "\\r"}


def _toml_string(text: str) -> str:
    """A TOML basic string: quotes, backslashes and control characters escaped."""
    out = []
    for ch in str(text):
        if ch in _TOML_ESCAPES:
            out.append(_TOML_ESCAPES[ch])
        elif ord(ch) < 0x20 or ord(ch) == 0x7F:
            out.append(f"\\u{ord(ch):04x}")
        else:
            out.append(ch)
    return '"' + "".join(out) + '"'


def _toml_value(v) -> str:
    if isinstance(v, (bool, np.bool_)):
        return "true" if v else "false"
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    if isinstance(v, (float, np.floating)):
        v = float(v)
        if not math.isfinite(v):
            raise InputError("scenario value", v, "must be finite to be written to a scenario")
        return repr(v)
    if isinstance(v, str):
        return _toml_string(v)
    return "[" + ", ".join(_toml_value(x) for x in v) + "]"


def _comment(text: str) -> str:
    return re.sub(r"[\x00-\x1f\x7f]+", " ", str(text))


def scenario_toml(nominal: Scenario, inputs: RunInputs, index: int, *, spread: float = 0.0,
                  seed: int = 0, local: int | None = None, controller: str | None = None,
                  observer: tuple | None = None) -> str:
    """Scenario file (TOML text) of run ``index``: nominal model, ``[truth]`` plant, x0, seed.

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
        The lqg filter's ``(model, noise_std)`` (noise std in SI units).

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
    sim, ctl, ref = nominal.simulation, nominal.controller, nominal.reference
    name = f"{nominal.name}-mc-s{spread:g}-run{index}"
    lines = [
        f"# Monte Carlo run {index} of scenario {_comment(nominal.name)} (spread {spread:g}, "
        f"study seed {seed}).",
        "# The model tables ([design]/[normalized]) are the study's NOMINAL model, on which the",
        "# controller is designed; [truth] holds the run's TRUE plant. Replay it exactly with",
        "#   lti-microbots simulate <this file>",
        f"name = {_toml_string(name)}",
        f"description = {_toml_string(f'Monte Carlo run {index} of {nominal.name}')}",
        "",
    ]
    if nominal.design is not None:
        d = nominal.design
        lines += ["[design]",
                  f"radius = {_toml_value([r.radius for r in d.robots])}",
                  f"magnetic_ratio = {_toml_value([r.magnetic_ratio for r in d.robots])}",
                  f"magnetization = {_toml_value(d.magnetization)}",
                  f"density = {_toml_value([r.density for r in d.robots])}",
                  f"wall_ratio = {_toml_value([r.wall_ratio for r in d.robots])}",
                  f"viscosity = {_toml_value(d.viscosity)}"]
    else:
        c = nominal.coefficients
        lines += ["[normalized]", f"a = {_toml_value(c.a)}", f"alpha = {_toml_value(c.alpha)}",
                  f"e = {_toml_value(c.e)}"]
    lines += ["", "[truth]"]
    if inputs.design is not None:
        lines += [f"# true design: radius = {_toml_value(inputs.design['radius'][j])}, "
                  f"magnetic_ratio = {_toml_value(inputs.design['magnetic_ratio'][j])},",
                  f"# wall_ratio = {_toml_value(inputs.design['wall_ratio'][j])}, "
                  f"viscosity = {_toml_value(inputs.design['viscosity'][j])}, "
                  f"density = {_toml_value(inputs.design['density'][j])}"]
    lines += [f"a = {_toml_value(inputs.a[j])}", f"alpha = {_toml_value(inputs.alpha[j])}",
              f"e = {_toml_value(inputs.e[j])}",
              f"contact_distance = {_toml_value(inputs.contact_distance[j])}"]
    lines += ["", "[gap]", f"expr = {_toml_string(nominal.gap.text)}", "", "[reference]",
              f"x1 = {_toml_value(ref.x1)}"]
    if ref.v1 is not None:
        lines.append(f"v1 = {_toml_value(ref.v1)}")
    if ref.start != "reference":
        lines += [f"start = {_toml_string(ref.start)}", f"join_time = {_toml_value(ref.join_time)}"]
    lines += ["", "[controller]"]
    kind = controller or ctl.kind
    if ctl.gains is not None:
        lines.append(f"gains = {_toml_value(ctl.gains)}")
    if ctl.u_max is not None:
        lines.append(f"u_max = {_toml_value(ctl.u_max)}")
    lines.append(f"kind = {_toml_string(kind)}")
    if kind != "backstepping":
        lines += [f"position_scale = {_toml_value(ctl.position_scale)}",
                  f"velocity_scale = {_toml_value(ctl.velocity_scale)}",
                  f"input_scale = {_toml_value(ctl.input_weight_scale)}",
                  f"integral = {'true' if ctl.integral else 'false'}"]
        if ctl.integral:
            lines.append(f"integral_scale = {_toml_value(ctl.integral_weight_scale)}")
    if observer is not None:
        lines += ["", "[observer]", f"model = {_toml_string(observer[0])}",
                  f"noise_std = {_toml_value(list(observer[1]))}"]
    lines += ["", "[simulation]", f"x0 = {_toml_value(inputs.x0[j])}",
              f"duration = {_toml_value(sim.duration)}",
              f"sample_time = {_toml_value(sim.sample_time)}",
              f"noise_std = {_toml_value(sim.noise_std)}",
              f"seed = {int(inputs.noise_seed[j])}"]
    if sim.stats_window is not None:
        lines.append(f"stats_window = {_toml_value(sim.stats_window)}")
    if sim.vf:
        lines.append(f"vf = {_toml_value(sim.vf)}")
    sens = nominal.sensing
    if sens is not None:  # measurement period, delay, artifact (position_std is in noise_std)
        lines += ["", "[sensing]", f"delay = {int(sens.delay)}"]
        if sens.period is not None:
            lines.append(f"period = {_toml_value(sens.period)}")
        if sens.artifact_size is not None:
            lines.append(f"artifact_size = {_toml_value(sens.artifact_size)}")
    return "\n".join(lines) + "\n"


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
        The nominal plan (computed when omitted).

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
    plan = prepare_loop(nominal) if plan is None else plan
    return simulate(true, plan=plan)
