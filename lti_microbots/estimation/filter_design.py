"""The EKF's design: the ``[observer]`` table and the one noise rule (Q and R).

Noise rule (one rule, the same for every scenario, never tuned per case):

* ``R = diag(sigma^2)``: the measurement model's declared std.
* ``Q``: each robot feels an unmodelled acceleration that is constant over a
  controller period and white from period to period ("piecewise-constant
  white acceleration"), std ``sigma_a,i = 1 % of alpha_i u_lim`` (the largest
  acceleration the actuator can give robot i; ``u_lim = u_max``, or
  ``max |u_r|`` without a limit), independent between robots. It enters like
  the held input, so ``Q = Gamma diag(sigma_a^2) Gamma^T`` with
  ``Gamma = int_0^Ts expm(A s) ds [0 0; 0 0; 1 0; 0 1]``
  (:func:`lti_microbots.estimation.ekf.linearized_transition`). With ``vf`` estimated,
  ``vf`` jumps at each sample by white noise of std ``vf_walk sqrt(Ts)``.
* Prior: mean ``x_r(0)`` (and ``vf = 0``), std 5 mm on positions and 0.5 m/s on
  velocities (and 1 cm/s on ``vf``): wide enough to cover the paper's initial
  offsets (2.5 mm, 0.25 m/s).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..base.errors import InputError
from ..base.limits import check_observer_stds, check_std_ceiling, scales_of
from ..model.parameters import Coefficients
from .measurement import (
    MODEL_DEFINITIONS,
    MeasurementModel,
    check_model_name,
    measurement_model,
    nonnegative_number,
    positive_number,
    positive_numbers,
)
from .sensing_table import _check_table

__all__ = ["OBSERVER_KEYS", "ACCEL_FRACTION", "INITIAL_STD", "VF_STD", "VF_WALK",
           "ObserverOptions", "observer_options", "FilterDesign", "default_accel_std",
           "actuator_limit", "design_filter", "resolve_observer"]


#: Keys of the scenario's ``[observer]`` table.
OBSERVER_KEYS = ("model", "noise_std", "estimate_vf", "accel_std", "initial_std", "vf_std",
                 "vf_walk")
#: Q rule: unmodelled acceleration std as a fraction of alpha_i u_lim.
ACCEL_FRACTION = 0.01
#: Prior std of [p1, p2, v1, v2] at t = 0 [m, m, m/s, m/s].
INITIAL_STD = (5e-3, 5e-3, 0.5, 0.5)
#: Prior std of the blood velocity vf [m/s] (its prior mean is 0).
VF_STD = 1e-2
#: Random-walk intensity of vf [m/s per sqrt(s)].
VF_WALK = 1e-3


@dataclass(frozen=True)
class ObserverOptions:
    """The validated ``[observer]`` table of a scenario (None: the default rule).

    From :func:`observer_options`; ``ObserverOptions()`` is the EKF's default design.

    Attributes
    ----------
    model : str or None
        Measurement model (default ``full``).
    noise_std : float, tuple of float or None
        Std of the outputs [m, or m/s for velocities] (default: the
        scenario's ``simulation.noise_std``).
    estimate_vf : bool
        Augment the state with the blood velocity.
    accel_std : tuple of 2 floats or None
        Unmodelled acceleration std per robot [m/s^2] (default: the Q rule).
    initial_std : tuple of 4 floats or None
        Prior std of x(0) [m, m, m/s, m/s] (default :data:`INITIAL_STD`).
    vf_std : float or None
        Prior std of vf [m/s] (default :data:`VF_STD`).
    vf_walk : float or None
        Random-walk intensity of vf [m/s/sqrt(s)] (default :data:`VF_WALK`).
    """

    model: str | None = None
    noise_std: float | tuple[float, ...] | None = None
    estimate_vf: bool = False
    accel_std: tuple[float, float] | None = None
    initial_std: tuple[float, ...] | None = None
    vf_std: float | None = None
    vf_walk: float | None = None


def observer_options(table) -> ObserverOptions:
    """Validate a raw ``[observer]`` table (``scenario.extensions["observer"]``).

    Parameters
    ----------
    table : dict
        The table as read from the scenario file (untrusted).

    Returns
    -------
    ObserverOptions
        The validated options (None where the table leaves the default rule).

    Raises
    ------
    InputError
        Unknown keys and bad values, naming the key (``observer.model``, ...),
        the value and the rule.
    """
    _check_table(table, "observer", OBSERVER_KEYS)
    model = None
    if "model" in table:
        model = check_model_name("observer.model", table["model"])
    noise = None
    if "noise_std" in table:
        v = table["noise_std"]
        p = MODEL_DEFINITIONS[model or "full"][0].shape[0]
        if isinstance(v, (list, tuple)):
            noise = positive_numbers("observer.noise_std", v, p, "SI")
        else:
            noise = positive_number("observer.noise_std", v, "SI")
    vf = table.get("estimate_vf", False)
    if not isinstance(vf, bool):
        raise InputError("observer.estimate_vf", vf, "must be true or false")
    accel = None
    if "accel_std" in table:
        v = table["accel_std"]
        if isinstance(v, (list, tuple)):
            if len(v) != 2:
                raise InputError("observer.accel_std", v, "must be one number or a list of 2")
            accel = tuple(nonnegative_number(f"observer.accel_std[{i}]", x)
                          for i, x in enumerate(v))
        else:
            accel = (nonnegative_number("observer.accel_std", v),) * 2
    init = None
    if "initial_std" in table:
        v = table["initial_std"]
        if not isinstance(v, (list, tuple)):
            raise InputError("observer.initial_std", v, "must be a list of 4 numbers "
                                                        "[m, m, m/s, m/s]")
        init = positive_numbers("observer.initial_std", v, 4)
    vf_std = (positive_number("observer.vf_std", table["vf_std"], "m/s")
              if "vf_std" in table else None)
    vf_walk = (nonnegative_number("observer.vf_walk", table["vf_walk"], "m/s/sqrt(s)")
               if "vf_walk" in table else None)
    return ObserverOptions(model, noise, vf, accel, init, vf_std, vf_walk)


@dataclass(frozen=True)
class FilterDesign:
    """Everything the EKF needs, resolved from the rule and the options.

    Attributes
    ----------
    measurement : MeasurementModel
        What the filter measures, with its noise std (R).
    sample_time : float
        Ts [s].
    accel_std : tuple of 2 floats
        Std of the piecewise-constant unmodelled acceleration per robot [m/s^2].
    estimate_vf : bool
        The state is augmented with the blood velocity vf.
    initial_std : tuple of 4 floats
        Prior std of x(0) [m, m, m/s, m/s].
    vf_std : float
        Prior std of vf [m/s].
    vf_walk : float
        Random-walk intensity of vf [m/s/sqrt(s)].
    substeps : int
        ETDRK4 steps per period of the prediction (the engine's default 4).
    """

    measurement: MeasurementModel
    sample_time: float
    accel_std: tuple[float, float]
    estimate_vf: bool = False
    initial_std: tuple[float, ...] = INITIAL_STD
    vf_std: float = VF_STD
    vf_walk: float = VF_WALK
    substeps: int = 4

    @property
    def n(self) -> int:
        """State dimension of the filter (5 with vf)."""
        return 5 if self.estimate_vf else 4

    def prior(self, x_ref0) -> tuple[np.ndarray, np.ndarray]:
        """Prior mean (``x_r(0)``, vf = 0) and covariance at t = 0.

        Parameters
        ----------
        x_ref0 : array_like (4,)
            Reference state at t = 0 [m, m, m/s, m/s].

        Returns
        -------
        mean : numpy.ndarray (n,)
            Prior mean.
        cov : numpy.ndarray (n, n)
            Prior covariance ``diag(initial_std^2)`` (and ``vf_std^2``).
        """
        x = np.zeros(self.n)
        x[:4] = np.asarray(x_ref0, float)[:4]
        sd = list(self.initial_std) + ([self.vf_std] if self.estimate_vf else [])
        return x, np.diag(np.square(sd))

    def describe(self) -> str:
        """One line stating the noise rule as applied."""
        m = self.measurement
        txt = (f"EKF on '{m.name}' (std {', '.join(f'{v:.3g}' for v in m.std)} SI), "
               f"Ts = {self.sample_time:g} s; R = diag(std^2); Q: piecewise-constant "
               f"acceleration noise std {self.accel_std[0]:.3g}, {self.accel_std[1]:.3g} m/s^2")
        if self.estimate_vf:
            txt += (f"; vf estimated (prior std {self.vf_std:g} m/s, walk {self.vf_walk:g} "
                    "m/s/rt s)")
        return txt


def default_accel_std(coefficients: Coefficients, u_lim: float) -> tuple[float, float]:
    """The Q rule: ``sigma_a,i = ACCEL_FRACTION * alpha_i * u_lim`` [m/s^2].

    Parameters
    ----------
    coefficients : Coefficients
        The plant model (its ``alpha_i`` [m/s^2 per T/m]).
    u_lim : float
        Largest input magnitude [T/m] (:func:`actuator_limit`).

    Returns
    -------
    tuple of 2 floats
        Acceleration std per robot [m/s^2].
    """
    return tuple(float(ACCEL_FRACTION * a * u_lim) for a in coefficients.alpha)


def actuator_limit(scenario, plan=None) -> float:
    """``u_lim`` of the Q rule [T/m]: ``u_max``, else ``max |u_r|`` of the plan, else 1.

    Parameters
    ----------
    scenario : Scenario
        Gives ``controller.u_max``.
    plan : LoopPlan, optional
        Gives ``u_ref`` on the grid when there is no limit.

    Returns
    -------
    float
        The limit [T/m].
    """
    if scenario.controller.u_max is not None:
        return float(scenario.controller.u_max)
    if plan is not None and plan.u_ref.size and np.max(np.abs(plan.u_ref)) > 0:
        return float(np.max(np.abs(plan.u_ref)))
    return 1.0


def _default_std(scenario, name):
    """The scenario's simulation.noise_std for the model's outputs (centroid: the p1 value)."""
    noise = np.asarray(scenario.simulation.noise_std, float)
    idx = {"full": [0, 1, 2, 3], "positions": [0, 1], "single": [0], "centroid": [0]}[name]
    return [float(v) for v in noise[idx]]


def design_filter(scenario, plan=None, *, measure: str | None = None,
                  measure_std=None, options: ObserverOptions | None = None,
                  estimate_vf: bool | None = None, substeps: int = 4) -> FilterDesign:
    """Resolve the EKF design for ``scenario``: CLI-style overrides, then the table, then the rule.

    Parameters
    ----------
    scenario : Scenario
        The scenario (its coefficients, ``[observer]`` table, noise std, Ts).
    plan : LoopPlan, optional
        Gives Ts (default: the scenario's) and max |u_r| when there is no u_max.
    measure : str, optional
        Measurement model name (overrides ``options.model``).
    measure_std : float or sequence of float, optional
        Its noise std [m or m/s] (overrides ``options.noise_std``).
    options : ObserverOptions, optional
        The validated ``[observer]`` table (default: the scenario's, if any).
    estimate_vf : bool, optional
        Override ``options.estimate_vf``.
    substeps : int, optional
        ETDRK4 steps per period of the filter's prediction (default 4).

    Returns
    -------
    FilterDesign
        The resolved design.

    Raises
    ------
    InputError
        Unknown model, non-positive std (including a scenario noise_std of 0
        used as the default), a table std list of the wrong length.
    """
    if options is None:
        table = scenario.extensions.get("observer")
        options = observer_options(table) if table is not None else ObserverOptions()
    name = measure if measure is not None else (options.model or "full")
    name = check_model_name("--measure" if measure is not None else "observer.model", name)
    p = MODEL_DEFINITIONS[name][0].shape[0]
    if measure_std is not None:
        std, key = measure_std, "--measure-std"
    elif options.noise_std is not None:
        std, key = options.noise_std, "observer.noise_std"
        if isinstance(std, tuple) and len(std) != p:
            raise InputError(key, list(std), f"has {len(std)} values but the measurement "
                                             f"model '{name}' has {p} output(s)")
    else:
        std, key = _default_std(scenario, name), "simulation.noise_std (the observer's default)"
        for v in std:
            if not v > 0:
                raise InputError(key, v, "must be > 0 for an observer: give --measure-std or "
                                         "[observer].noise_std")
    model = measurement_model(name, std, key="measure", std_key=key)
    ts = plan.sample_time if plan is not None else scenario.simulation.sample_time
    accel = options.accel_std or default_accel_std(scenario.coefficients,
                                                   actuator_limit(scenario, plan))
    vf = options.estimate_vf if estimate_vf is None else bool(estimate_vf)
    _check_stds(scenario, key, model, accel, options)
    return FilterDesign(model, float(ts), tuple(accel), vf,
                        tuple(options.initial_std or INITIAL_STD),
                        VF_STD if options.vf_std is None else options.vf_std,
                        VF_WALK if options.vf_walk is None else options.vf_walk, substeps)


def _check_stds(scenario, key, model, accel, options) -> None:
    """The std ranges of :func:`lti_microbots.base.limits.check_observer_stds` (docs/limits.md)."""
    kinds = {"m": "p", "m/s": "v"}
    stds = {key: (tuple(float(v) for v in model.std), tuple(kinds[u] for u in model.units)),
            "observer.accel_std": (tuple(float(v) for v in accel), ("a", "a"))}
    if options.initial_std is not None:
        stds["observer.initial_std"] = (tuple(options.initial_std), ("p", "p", "v", "v"))
    if options.vf_std is not None:
        stds["observer.vf_std"] = ((float(options.vf_std),), ("v",))
    scales = scales_of(scenario.coefficients, scenario.gap, u_max=scenario.controller.u_max)
    check_observer_stds(stds, scales, alpha_max=max(scenario.coefficients.alpha))
    if options.vf_walk:  # 0 or tiny: no walk; its std over the horizon must stay finite
        check_std_ceiling("observer.vf_walk", options.vf_walk, scales=scales,
                          spread=options.vf_walk * math.sqrt(scenario.simulation.duration),
                          unit="m/s/sqrt(s)", what="vf_walk sqrt(duration)")


def resolve_observer(scenario, plan=None, *, observer: str | None = None,
                     measure: str | None = None, measure_std=None) -> FilterDesign | None:
    """What ``simulate`` runs: None (full-state feedback) or the EKF design.

    Parameters
    ----------
    scenario : Scenario
        The scenario (an ``[observer]`` table asks for the EKF).
    plan : LoopPlan, optional
        Passed to :func:`design_filter`.
    observer : {None, "none", "ekf"}, optional
        None: the EKF if the scenario has an ``[observer]`` table, else none.
    measure : str, optional
        Measurement model (needs an observer).
    measure_std : float or sequence of float, optional
        Its noise std [m or m/s] (needs an observer).

    Returns
    -------
    FilterDesign or None
        None for full-state feedback.

    Raises
    ------
    InputError
        An unknown observer, or ``measure`` / ``measure_std`` without an
        observer (the controller would use the full measured state).
    """
    table = scenario.extensions.get("observer")
    options = observer_options(table) if table is not None else None
    if observer not in (None, "none", "ekf"):
        raise InputError("--observer", observer, "must be 'none' or 'ekf'")
    kind = observer or ("ekf" if options is not None else "none")
    if kind == "none":
        for flag, val in (("--measure", measure), ("--measure-std", measure_std)):
            if val is not None:
                raise InputError(flag, val, "needs an observer (--observer ekf or an [observer] "
                                            "table): without one the controller feeds back the "
                                            "full measured state")
        return None
    return design_filter(scenario, plan, measure=measure, measure_std=measure_std,
                         options=options)


#: Former private name of :func:`actuator_limit` (kept for callers not yet updated).
_u_lim = actuator_limit
