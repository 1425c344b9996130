"""Lifting Assumption 1: measurement models, observability along the reference, an EKF.

The paper feeds back the full state (Assumption 1). A medical imager gives
positions at best, and susceptibility artifacts may leave a single piece of
position information for both robots. This module answers "which
measurements do I need, and how much tracking do I lose when I feed back an
estimate instead of the state?".

Measurement models (:data:`MEASUREMENT_MODELS`), ``y = H x + w``, ``w`` white
Gaussian with std ``sigma`` per output:

* ``full``: ``[p1, p2, v1, v2]`` (the paper's case; stds in m and m/s);
* ``positions``: ``[p1, p2]``;
* ``single``: ``p1`` only;
* ``centroid``: ``(p1 + p2) / 2``, the artifact case (one number for both robots).

Observability (:func:`observability_profile`, :func:`analyze_observability`)
of the linearization (8) along the reference, for each model: the dual
Silverman-Meadows matrix ``O(t)`` (:func:`lti_microbots.ltv.observability_matrix_ltv`,
exact jets), its rank and a *scale-free* condition number (the condition
number after Ruiz row/column equilibration, which does not depend on the units
of states, outputs or time), and finite-horizon Gramians: the observability
Gramian over the whole horizon and, weighted by the measurement noise, the
Cramer-Rao bound on the state at the end of sliding windows (in m and m/s:
the best std any estimator could reach from that window's samples).

The EKF (:class:`TwoRobotEKF`, on :class:`filterpy.kalman.ExtendedKalmanFilter`)
runs at the controller period Ts:

* prediction of the mean through the nonlinear plant (6) with the held input,
  by the simulation engine's integrator (:class:`~lti_microbots.simulation.ETDStepper`,
  same substeps, nominal coefficients);
* covariance ``P = F P F^T + Q`` with ``F = expm(A(x_hat) Ts)``, the exact
  discrete transition of the linearization at the posterior estimate;
* measurement update by filterpy's ``update(z, HJacobian, Hx, R=R)``
  (Joseph form). filterpy's ``predict_update`` is never used.

Optionally the state is augmented with the blood velocity ``vf`` (a random
walk), which enters (6) as ``a_i vf``.

Noise rule (one rule, the same for every scenario, never tuned per case):

* ``R = diag(sigma^2)``: the measurement model's declared std.
* ``Q``: each robot feels an unmodelled acceleration that is constant over a
  controller period and white from period to period ("piecewise-constant
  white acceleration"), std ``sigma_a,i = 1 % of alpha_i u_lim`` (the largest
  acceleration the actuator can give robot i; ``u_lim = u_max``, or
  ``max |u_r|`` without a limit), independent between robots. It enters like
  the held input, so ``Q = Gamma diag(sigma_a^2) Gamma^T`` with
  ``Gamma = int_0^Ts expm(A s) ds [0 0; 0 0; 1 0; 0 1]``, computed with ``F`` from
  one matrix exponential. With ``vf`` estimated, ``vf`` jumps at each sample
  by white noise of std ``vf_walk sqrt(Ts)``.
* Prior: mean ``x_r(0)`` (and ``vf = 0``), std 5 mm on positions and 0.5 m/s on
  velocities (and 1 cm/s on ``vf``): wide enough to cover the paper's initial
  offsets (2.5 mm, 0.25 m/s).

The same filter is available as a discrete-time python-control block
(:func:`ekf_system`), which can sit in an ``interconnect`` between a sampled
plant (:func:`sampled_plant_system`) and the controller
(:func:`sampled_controller_system`); :func:`observer_loop_system` builds that
diagram. :func:`run_batch` runs many closed loops with the filter at once
(vectorised, for Monte Carlo studies), optionally with the acceleration
noise of the Q model applied to the true plant.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from . import jets
from .errors import ComputationError, InputError
from .kernel import ETDStepper, run_loop, saturate
from .linearization import state_matrix_jet
from .ltv import observability_matrix_ltv
from .outputs import (
    atomic_open,
    emit_json,
    output_path,
    prepare_out,
    save_figure,
    write_json,
    write_text,
)
from .parameters import Coefficients
from .plant import STATE_NAMES, jacobian_state
from .simulation import LoopPlan, loop_controller
from .trajectory import describe_times

__all__ = [
    "MEASUREMENT_MODELS",
    "OBSERVER_KEYS",
    "ACCEL_FRACTION",
    "INITIAL_STD",
    "VF_STD",
    "VF_WALK",
    "MeasurementModel",
    "measurement_model",
    "ObserverOptions",
    "observer_options",
    "FilterDesign",
    "design_filter",
    "resolve_observer",
    "default_accel_std",
    "expm_small",
    "linearized_transition",
    "process_noise",
    "TwoRobotEKF",
    "nees",
    "BatchEKF",
    "run_batch",
    "BatchResult",
    "ekf_system",
    "sampled_plant_system",
    "sampled_controller_system",
    "observer_loop_system",
    "observability_matrices",
    "equilibrated_condition",
    "ObservabilityProfile",
    "observability_profile",
    "sampled_information",
    "crlb_std",
    "crlb_bounds",
    "EARLY_SAMPLES",
    "analyze_observability",
    "observability_dict",
    "observability_markdown",
    "plot_observability",
    "unobservable_warning",
    "observer_warnings",
    "WEAK_FRACTION",
    "observer_summary",
    "write_estimate_files",
    "plot_estimates",
    "chi2_bounds",
    "observability_command",
]

_MODELS = {
    "full": (np.eye(4), ("p1", "p2", "v1", "v2"), ("m", "m", "m/s", "m/s")),
    "positions": (np.eye(4)[:2], ("p1", "p2"), ("m", "m")),
    "single": (np.eye(4)[:1], ("p1",), ("m",)),
    "centroid": (np.array([[0.5, 0.5, 0.0, 0.0]]), ("(p1+p2)/2",), ("m",)),
}
#: Names of the measurement models.
MEASUREMENT_MODELS = tuple(_MODELS)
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


# ---------------------------------------------------------------------------
# measurement models and the [observer] table


@dataclass(frozen=True, eq=False)
class MeasurementModel:
    """``y = H x + w`` with ``w ~ N(0, diag(std^2))``.

    Attributes
    ----------
    name : str
        One of :data:`MEASUREMENT_MODELS`.
    H : ndarray (p, 4)
    std : ndarray (p,)
        Noise std per output [m, or m/s for the velocities of ``full``].
    labels, units : tuple of str
    """

    name: str
    H: np.ndarray
    std: np.ndarray
    labels: tuple
    units: tuple

    @property
    def p(self) -> int:
        """Number of outputs."""
        return self.H.shape[0]

    @property
    def R(self) -> np.ndarray:
        """Measurement noise covariance ``diag(std^2)``."""
        return np.diag(self.std**2)

    def matrix(self, n: int = 4) -> np.ndarray:
        """H padded with zero columns to ``n`` states (the augmented ``vf`` is not measured)."""
        out = np.zeros((self.p, n))
        out[:, :4] = self.H
        return out


def _check_name(key, name):
    if not isinstance(name, str) or name not in _MODELS:
        raise InputError(key, name, f"must be one of {', '.join(MEASUREMENT_MODELS)}")
    return name


def _positive(key, value, unit=""):
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise InputError(key, value, "must be a number", unit)
    value = float(value)
    if not (math.isfinite(value) and value > 0):
        raise InputError(key, value, "must be finite and > 0", unit)
    return value


def _positive_list(key, value, length, unit=""):
    """A number (broadcast) or a list of ``length`` numbers, all finite and > 0."""
    if isinstance(value, (list, tuple, np.ndarray)):
        value = list(value)
        if len(value) != length:
            raise InputError(key, value, f"must be one number or a list of {length}, "
                                         f"not {len(value)}", unit)
        return tuple(_positive(f"{key}[{i}]", v, unit) for i, v in enumerate(value))
    return (_positive(key, value, unit),) * length


def measurement_model(name: str, std, *, key: str = "measure",
                      std_key: str | None = None) -> MeasurementModel:
    """Build a measurement model by name with noise ``std`` (a number or one per output).

    Raises
    ------
    InputError
        Unknown name, or a std that is not a finite number > 0.
    """
    name = _check_name(key, name)
    H, labels, units = _MODELS[name]
    std = _positive_list(std_key or f"{key}_std", std, H.shape[0], "SI")
    return MeasurementModel(name, H.copy(), np.array(std), labels, units)


@dataclass(frozen=True)
class ObserverOptions:
    """The validated ``[observer]`` table of a scenario (None: the default rule).

    Attributes
    ----------
    model : str or None
        Measurement model (default ``full``).
    noise_std : float, tuple or None
        Std of the outputs (default: the scenario's ``simulation.noise_std``).
    estimate_vf : bool
        Augment the state with the blood velocity.
    accel_std : tuple of 2 floats or None
        Unmodelled acceleration std per robot [m/s^2] (default: the Q rule).
    initial_std : tuple of 4 floats or None
        Prior std of x(0) (default :data:`INITIAL_STD`).
    vf_std, vf_walk : float or None
        Prior std of vf [m/s] and its random-walk intensity [m/s/sqrt(s)].
    """

    model: str | None = None
    noise_std: object = None
    estimate_vf: bool = False
    accel_std: tuple | None = None
    initial_std: tuple | None = None
    vf_std: float | None = None
    vf_walk: float | None = None


def observer_options(table) -> ObserverOptions:
    """Validate a raw ``[observer]`` table (``scenario.extensions["observer"]``).

    Unknown keys and bad values are refused with :class:`InputError` naming
    the key (``observer.model``, ...), the value and the rule.
    """
    if not isinstance(table, dict):
        raise InputError("observer", table, "must be a table")
    for key in table:
        if key not in OBSERVER_KEYS:
            shown = key if str(key).isidentifier() else repr(key)
            raise InputError(f"observer.{shown}", table[key],
                             f"unknown key (allowed in [observer]: {', '.join(OBSERVER_KEYS)})")
    model = None
    if "model" in table:
        model = _check_name("observer.model", table["model"])
    noise = None
    if "noise_std" in table:
        v = table["noise_std"]
        p = _MODELS[model or "full"][0].shape[0]
        if isinstance(v, (list, tuple)):
            noise = _positive_list("observer.noise_std", v, p, "SI")
        else:
            noise = _positive("observer.noise_std", v, "SI")
    vf = table.get("estimate_vf", False)
    if not isinstance(vf, bool):
        raise InputError("observer.estimate_vf", vf, "must be true or false")
    accel = None
    if "accel_std" in table:
        v = table["accel_std"]
        if isinstance(v, (list, tuple)):
            if len(v) != 2:
                raise InputError("observer.accel_std", v, "must be one number or a list of 2")
            accel = tuple(_nonnegative(f"observer.accel_std[{i}]", x) for i, x in enumerate(v))
        else:
            accel = (_nonnegative("observer.accel_std", v),) * 2
    init = None
    if "initial_std" in table:
        v = table["initial_std"]
        if not isinstance(v, (list, tuple)):
            raise InputError("observer.initial_std", v, "must be a list of 4 numbers "
                                                        "[m, m, m/s, m/s]")
        init = _positive_list("observer.initial_std", v, 4)
    vf_std = _positive("observer.vf_std", table["vf_std"], "m/s") if "vf_std" in table else None
    vf_walk = (_nonnegative("observer.vf_walk", table["vf_walk"], "m/s/sqrt(s)")
               if "vf_walk" in table else None)
    return ObserverOptions(model, noise, vf, accel, init, vf_std, vf_walk)


def _nonnegative(key, value, unit="m/s^2"):
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise InputError(key, value, "must be a number", unit)
    value = float(value)
    if not (math.isfinite(value) and value >= 0):
        raise InputError(key, value, "must be finite and >= 0", unit)
    return value


# ---------------------------------------------------------------------------
# the filter design (Q and R rule)


@dataclass(frozen=True)
class FilterDesign:
    """Everything the EKF needs, resolved from the rule and the options.

    Attributes
    ----------
    measurement : MeasurementModel
    sample_time : float
        Ts [s].
    accel_std : tuple of 2 floats
        Std of the piecewise-constant unmodelled acceleration per robot [m/s^2].
    estimate_vf : bool
    initial_std : tuple of 4 floats
        Prior std of x(0) [m, m, m/s, m/s].
    vf_std, vf_walk : float
        Prior std of vf [m/s], random-walk intensity [m/s/sqrt(s)].
    substeps : int
        ETDRK4 steps per period of the prediction (the engine's default 4).
    """

    measurement: MeasurementModel
    sample_time: float
    accel_std: tuple
    estimate_vf: bool = False
    initial_std: tuple = INITIAL_STD
    vf_std: float = VF_STD
    vf_walk: float = VF_WALK
    substeps: int = 4

    @property
    def n(self) -> int:
        """State dimension of the filter (5 with vf)."""
        return 5 if self.estimate_vf else 4

    def prior(self, x_ref0) -> tuple[np.ndarray, np.ndarray]:
        """Prior mean (``x_r(0)``, vf = 0) and covariance at t = 0."""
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
            txt += f"; vf estimated (prior std {self.vf_std:g} m/s, walk {self.vf_walk:g} m/s/rt s)"
        return txt


def default_accel_std(coefficients: Coefficients, u_lim: float) -> tuple[float, float]:
    """The Q rule: ``sigma_a,i = ACCEL_FRACTION * alpha_i * u_lim`` [m/s^2]."""
    return tuple(float(ACCEL_FRACTION * a * u_lim) for a in coefficients.alpha)


def _u_lim(scenario, plan: LoopPlan | None) -> float:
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


def design_filter(scenario, plan: LoopPlan | None = None, *, measure: str | None = None,
                  measure_std=None, options: ObserverOptions | None = None,
                  estimate_vf: bool | None = None, substeps: int = 4) -> FilterDesign:
    """Resolve the EKF design for ``scenario``: CLI-style overrides, then the table, then the rule.

    Parameters
    ----------
    scenario : Scenario
    plan : LoopPlan, optional
        Gives Ts (default: the scenario's) and max |u_r| when there is no u_max.
    measure, measure_std : optional
        Measurement model name and std (override ``options``).
    options : ObserverOptions, optional
        The validated ``[observer]`` table (default: the scenario's, if any).
    estimate_vf : bool, optional
        Override ``options.estimate_vf``.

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
    name = _check_name("--measure" if measure is not None else "observer.model", name)
    p = _MODELS[name][0].shape[0]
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
    accel = options.accel_std or default_accel_std(scenario.coefficients, _u_lim(scenario, plan))
    vf = options.estimate_vf if estimate_vf is None else bool(estimate_vf)
    _check_stds(scenario, key, model, accel, options)
    return FilterDesign(model, float(ts), tuple(accel), vf,
                        tuple(options.initial_std or INITIAL_STD),
                        VF_STD if options.vf_std is None else options.vf_std,
                        VF_WALK if options.vf_walk is None else options.vf_walk, substeps)


def _check_stds(scenario, key, model, accel, options) -> None:
    """The std ranges of :func:`lti_microbots.limits.check_observer_stds` (docs/limits.md)."""
    from .limits import check_observer_stds, scales_of

    kinds = {"m": "p", "m/s": "v"}
    stds = {key: (tuple(float(v) for v in model.std), tuple(kinds[u] for u in model.units)),
            "observer.accel_std": (tuple(float(v) for v in accel), ("a", "a"))}
    if options.initial_std is not None:
        stds["observer.initial_std"] = (tuple(options.initial_std), ("p", "p", "v", "v"))
    if options.vf_std is not None:
        stds["observer.vf_std"] = ((float(options.vf_std),), ("v",))
    scales = scales_of(scenario.coefficients, scenario.gap, u_max=scenario.controller.u_max)
    check_observer_stds(stds, scales, alpha_max=max(scenario.coefficients.alpha))


def resolve_observer(scenario, plan: LoopPlan | None = None, *, observer: str | None = None,
                     measure: str | None = None, measure_std=None) -> FilterDesign | None:
    """What ``simulate`` runs: None (full-state feedback) or the EKF design.

    ``observer`` None means: the EKF if the scenario has an ``[observer]``
    table, else none. ``measure`` / ``measure_std`` without an observer are
    refused (the controller would use the full measured state).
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


# ---------------------------------------------------------------------------
# discretisation


def expm_small(M) -> np.ndarray:
    """Matrix exponential of small matrices, batched over leading axes.

    Scaling and squaring with a degree-12 Taylor polynomial at 1-norm
    <= 1/4 (truncation below 3e-18 relative): rounding-level agreement with
    :func:`scipy.linalg.expm` (tested), and far cheaper for the 4x4 to 7x7
    matrices of the filter, one or a batch per sample.
    """
    M = np.asarray(M, float)
    norm = float(np.max(np.sum(np.abs(M), axis=-2))) if M.size else 0.0
    if not math.isfinite(norm):
        raise ComputationError(f"matrix exponential of a non-finite matrix (1-norm {norm})")
    s = max(0, math.ceil(math.log2(norm / 0.25))) if norm > 0.25 else 0
    X = M / 2.0**s
    eye = np.eye(M.shape[-1])
    E = eye + X / 12.0
    for j in range(11, 0, -1):
        E = eye + (X @ E) / j
    for _ in range(s):
        E = E @ E
    return E


def linearized_transition(coefficients, x, sample_time: float, estimate_vf: bool = False):
    """``F = expm(A(x) Ts)`` and ``Gamma = int_0^Ts expm(A s) ds G`` at the states ``x``.

    ``A`` is the Jacobian of (6) at ``x`` (augmented with the ``vf`` column
    ``[0, 0, a1, a2]`` and a zero row when ``estimate_vf``); ``G`` maps the two
    unmodelled accelerations onto the velocities. Both come from one
    exponential of ``[[A, G], [0, 0]] Ts``. ``x`` is (..., n); returns
    ``F`` (..., n, n) and ``Gamma`` (..., n, 2).
    """
    x = np.asarray(x, float)
    n = 5 if estimate_vf else 4
    M = np.zeros(x.shape[:-1] + (n + 2, n + 2))
    M[..., :4, :4] = jacobian_state(x[..., :4], coefficients)
    if estimate_vf:
        M[..., 2, 4] = coefficients.a[0]
        M[..., 3, 4] = coefficients.a[1]
    M[..., 2, n] = 1.0
    M[..., 3, n + 1] = 1.0
    E = expm_small(M * sample_time)
    return E[..., :n, :n], E[..., :n, n:]


def process_noise(gamma, design: FilterDesign) -> np.ndarray:
    """``Q = Gamma diag(sigma_a^2) Gamma^T`` (+ ``vf_walk^2 Ts`` on vf), batched."""
    var = np.square(np.asarray(design.accel_std, float))
    Q = (gamma * var) @ np.swapaxes(gamma, -1, -2)
    if design.estimate_vf:
        Q[..., 4, 4] += design.vf_walk**2 * design.sample_time
    return Q


# ---------------------------------------------------------------------------
# the EKF (filterpy)


class TwoRobotEKF:
    """Discrete-time EKF of the two-robot plant on filterpy's ``ExtendedKalmanFilter``.

    Implements the estimator interface of :func:`lti_microbots.simulation.simulate`:
    ``update(k, t, y)`` returns the posterior estimate of ``[p1, p2, v1, v2]``,
    ``predict(k, u)`` propagates it over one period with the held input ``u``.

    Parameters
    ----------
    coefficients : Coefficients
        The nominal plant (the model the filter believes).
    design : FilterDesign
    x0, P0 : array_like, optional
        Prior mean (n) and covariance (n, n) at t = 0; default
        ``design.prior(zeros)`` (give ``x0 = x_r(0)`` in a loop).
    record : bool
        Keep the history (posterior means, covariances, innovations) for
        :meth:`history`.

    Attributes
    ----------
    kf : filterpy.kalman.ExtendedKalmanFilter
        The filter itself (``kf.x``, ``kf.P``, ``kf.y``, ``kf.S``, ``kf.K``).
    """

    def __init__(self, coefficients: Coefficients, design: FilterDesign, x0=None, P0=None, *,
                 record: bool = True):
        from filterpy.kalman import ExtendedKalmanFilter

        self.coefficients = coefficients
        self.design = design
        n, p = design.n, design.measurement.p
        mx, mP = design.prior(np.zeros(4))
        self.kf = ExtendedKalmanFilter(dim_x=n, dim_z=p)
        self.kf.x = np.array(mx if x0 is None else x0, float).reshape(n)
        self.kf.P = np.array(mP if P0 is None else P0, float).reshape(n, n)
        self.kf.R = design.measurement.R
        self.kf.Q = np.zeros((n, n))
        self._H = design.measurement.matrix(n)
        self._stepper = ETDStepper(coefficients, design.sample_time / design.substeps)
        self.record = record
        self._log = {"k": [], "t": [], "x": [], "P": [], "y": [], "S": []}

    # filterpy callbacks
    def _hjac(self, x):
        return self._H

    def _hx(self, x):
        return self._H @ x

    @property
    def x(self) -> np.ndarray:
        """Current mean (posterior after update, prior after predict)."""
        return self.kf.x

    @property
    def P(self) -> np.ndarray:
        """Current covariance."""
        return self.kf.P

    def update(self, k: int, t: float, y) -> np.ndarray:
        """Measurement update with ``y`` (p,) at sample ``k``; returns x_hat[:4]."""
        y = np.asarray(y, float).reshape(self.design.measurement.p)
        self.kf.update(y, self._hjac, self._hx, R=self.kf.R)
        x = self.kf.x
        if not (np.all(np.isfinite(x)) and x[0] - x[1] > 0):
            raise ComputationError(f"the EKF diverged at t = {t:.6g} s (estimate {x.tolist()})")
        if self.record:
            log = self._log
            log["k"].append(k)
            log["t"].append(float(t))
            log["x"].append(x.copy())
            log["P"].append(self.kf.P.copy())
            log["y"].append(np.array(self.kf.y, float).reshape(-1))
            log["S"].append(np.array(self.kf.S, float))
        return x[:4].copy()

    def predict(self, k: int, u: float) -> None:
        """Propagate over one period with the held input ``u`` [T/m]."""
        kf, d = self.kf, self.design
        x = kf.x
        F, gamma = linearized_transition(self.coefficients, x, d.sample_time, d.estimate_vf)
        Q = process_noise(gamma, d)
        vf = float(x[4]) if d.estimate_vf else 0.0
        xs = x[None, :4]
        ua = np.array([float(u)])
        for _ in range(d.substeps):
            xs = self._stepper.step(xs, ua, vf)
        new = x.copy()
        new[:4] = xs[0]
        P = F @ kf.P @ F.T + Q
        kf.F, kf.Q = F, Q
        kf.x = new
        kf.P = 0.5 * (P + P.T)
        kf.x_prior, kf.P_prior = kf.x.copy(), kf.P.copy()

    def history(self) -> dict:
        """Recorded posteriors: ``k, t`` (M,), ``x`` (M, n), ``P`` (M, n, n), ``nis`` (M,)."""
        log = self._log
        out = {key: np.array(v) for key, v in log.items()}
        if out["y"].size:
            out["nis"] = np.einsum("ki,kij,kj->k", out["y"], np.linalg.inv(out["S"]), out["y"])
        else:
            out["nis"] = np.zeros(0)
        out["sd"] = (np.sqrt(np.maximum(np.einsum("kii->ki", out["P"]), 0.0))
                     if out["P"].size else np.zeros((0, self.design.n)))
        return out


def _quadform(P, e) -> np.ndarray:
    """``e^T P^-1 e`` batched over leading axes; NaN where P is singular or not finite."""
    P, e = np.asarray(P, float), np.asarray(e, float)
    try:
        return np.einsum("...i,...i->...", e, np.linalg.solve(P, e[..., None])[..., 0])
    except np.linalg.LinAlgError:
        if P.ndim == 2:
            return np.array(np.nan)
        flat_P, flat_e = P.reshape((-1,) + P.shape[-2:]), e.reshape((-1, e.shape[-1]))
        return np.array([_quadform(a, b) for a, b in zip(flat_P, flat_e, strict=True)]
                        ).reshape(e.shape[:-1])


def nees(x_true, x_hat, P) -> np.ndarray:
    """Normalized estimation error squared ``e^T P^-1 e`` (batched over leading axes)."""
    return _quadform(P, np.asarray(x_true, float) - np.asarray(x_hat, float))


# ---------------------------------------------------------------------------
# the same filter, vectorised over runs (Monte Carlo)


class BatchEKF:
    """:class:`TwoRobotEKF` for R independent runs at once (same equations, numpy batched).

    Implements the kernel's estimator protocol (:mod:`lti_microbots.kernel`):
    ``update(k, y)`` with ``y`` (R, p) returns the posterior means (R, n);
    ``predict(k, u)`` with ``u`` (R,). The update is filterpy's (Joseph form)
    written for a batch; tests check it against :class:`TwoRobotEKF` run by
    run.
    """

    def __init__(self, coefficients: Coefficients, design: FilterDesign, x0, P0):
        self.coefficients = coefficients
        self.design = design
        self.x0 = np.array(np.atleast_2d(x0), float)
        self.P0 = np.asarray(P0, float)
        self.H = design.measurement.matrix(design.n)
        self.Rm = design.measurement.R
        self._stepper = ETDStepper(coefficients, design.sample_time / design.substeps)
        self.innovation = None
        self.S = None
        self.start(self.x0.shape[0])

    def start(self, runs: int) -> None:
        """Every run from its prior (x0 broadcast to ``runs`` rows, P0)."""
        n = self.design.n
        self.x = np.broadcast_to(self.x0, (runs, n)).copy()
        self.P = np.broadcast_to(self.P0, (runs, n, n)).copy()
        self._prior = (self.x.copy(), self.P.copy())

    def reset(self, mask) -> None:
        """Put the runs in ``mask`` back on their prior (finite values for stopped runs)."""
        self.x[mask], self.P[mask] = self._prior[0][mask], self._prior[1][mask]

    def update(self, k, y=None) -> np.ndarray:
        """Joseph-form update of all runs with measurements ``y`` (R, p) at sample ``k``.

        The one-argument form ``update(y)`` is accepted too.
        """
        if y is None:
            y = k
        H = self.H
        bad = ~(np.all(np.isfinite(self.x), axis=1) & np.all(np.isfinite(self.P), axis=(1, 2)))
        if bad.any():  # a prediction blew up: keep the batch's algebra finite
            self.reset(bad)
        P = self.P
        PHT = P @ H.T
        S = H @ PHT + self.Rm
        K = PHT @ np.linalg.inv(S)
        innov = y - self.x @ H.T
        self.x = self.x + np.einsum("rij,rj->ri", K, innov)
        I_KH = np.eye(self.design.n) - K @ H
        self.P = I_KH @ P @ np.swapaxes(I_KH, -1, -2) + K @ self.Rm @ np.swapaxes(K, -1, -2)
        self.innovation, self.S = innov, S
        if bad.any():
            self.x[bad] = np.nan  # the kernel stops these runs
        return self.x

    def predict(self, k, u=None) -> None:
        """Propagate all runs over one period with held inputs ``u`` (R,).

        The one-argument form ``predict(u)`` is accepted too.
        """
        if u is None:
            u = k
        d = self.design
        F, gamma = linearized_transition(self.coefficients, self.x, d.sample_time,
                                         d.estimate_vf)
        Q = process_noise(gamma, d)
        vf = self.x[:, 4] if d.estimate_vf else 0.0
        xs = self.x[:, :4]
        for _ in range(d.substeps):
            xs = self._stepper.step(xs, u, vf)
        new = self.x.copy()
        new[:, :4] = xs
        P = F @ self.P @ np.swapaxes(F, -1, -2) + Q
        self.x = new
        self.P = 0.5 * (P + np.swapaxes(P, -1, -2))


@dataclass(frozen=True, eq=False)
class BatchResult:
    """R closed-loop runs on one grid (NaN after a run stopped).

    Attributes
    ----------
    t : ndarray (N,)
    x, x_ref : ndarray (R, N, 4), (N, 4)
    x_hat : ndarray (R, N, n) or None
        Posterior estimates (None for full-state feedback).
    sd : ndarray (R, N, n) or None
        Posterior std (sqrt diag P).
    nees, nis : ndarray (R, N) or None
    u, saturated : ndarray (R, N)
    alive_until : ndarray (R,) of int
        Samples each run reached.
    status : list of str
        "completed", "contact at t = ... s" or "estimator diverged at t = ... s".
    vf : float
        Blood velocity of the true plant [m/s].
    """

    t: np.ndarray
    x: np.ndarray
    x_ref: np.ndarray
    x_hat: np.ndarray | None
    sd: np.ndarray | None
    nees: np.ndarray | None
    nis: np.ndarray | None
    u: np.ndarray
    saturated: np.ndarray
    alive_until: np.ndarray
    status: list
    vf: float = 0.0
    extra: dict = field(default_factory=dict)

    @property
    def completed(self) -> np.ndarray:
        """Runs that reached the last sample."""
        return self.alive_until == self.t.size


def run_batch(plan: LoopPlan, coefficients: Coefficients, x0, noise, design=None, *,
              accel_noise=None, vf: float = 0.0, substeps: int = 4,
              contact_distance: float = 0.0, x_prior=None, P_prior=None) -> BatchResult:
    """R sampled-data closed loops at once, with EKF feedback or noisy full-state feedback.

    The loop is the engine's (:func:`lti_microbots.simulation.simulate_batch`,
    observer path): at ``t_k`` the measurement ``y_k = H x_k + noise_k``, the
    filter's posterior ``x_hat`` (or, without ``design``, ``x_k + noise_k``)
    into the control law (23), the limit, the held input, ETDRK4 substeps of
    the true plant, the filter's prediction. A test checks it reproduces the
    engine with :class:`TwoRobotEKF` run by run.

    Parameters
    ----------
    plan : LoopPlan
    coefficients : Coefficients
        The true plants' coefficients (also the filter's model).
    x0 : array_like (R, 4)
        True initial states.
    noise : array_like (R, N, p)
        Measurement noise (already scaled); p = 4 without ``design``.
    design : FilterDesign, optional
        EKF feedback; None: noisy full-state feedback (the paper's loop).
    accel_noise : array_like (R, N, 2), optional
        Unmodelled accelerations [m/s^2] applied to the true plant, held over
        each period (the Q model made real; default none).
    vf : float
        Blood velocity of the true plant [m/s].
    x_prior, P_prior : optional
        Prior (R, n) / (n, n) of the filter; default ``design.prior(x_r(0))``.
    """
    x = np.array(np.atleast_2d(x0), float)
    R, n_t = x.shape[0], plan.t.size
    stepper = ETDStepper(coefficients, plan.sample_time / substeps)
    controller = loop_controller(plan)
    if design is None:
        out = run_loop(plan.t, stepper, controller, x, noise, u_max=plan.u_max, vf=vf,
                       substeps=substeps, contact_distance=contact_distance, accel=accel_noise,
                       lanes="array")
        return BatchResult(plan.t, out.x, plan.x_ref, None, None, None, None, out.u,
                           out.saturated, out.alive_until, out.status, vf)
    nx = design.n
    mx, mP = design.prior(plan.x_ref[0])
    x_prior = np.broadcast_to(mx, (R, nx)) if x_prior is None else x_prior
    ekf = BatchEKF(coefficients, design, x_prior, mP if P_prior is None else P_prior)
    xh = np.full((R, n_t, nx), np.nan)
    sd = np.full((R, n_t, nx), np.nan)
    ne = np.full((R, n_t), np.nan)
    ni = np.full((R, n_t), np.nan)
    truth_aug = np.zeros((R, nx))
    if design.estimate_vf:
        truth_aug[:, 4] = vf

    def record(k, x_true, post):
        xh[:, k], sd[:, k] = post, np.sqrt(np.einsum("rii->ri", ekf.P))
        truth_aug[:, :4] = x_true
        ne[:, k] = nees(truth_aug, post, ekf.P)
        ni[:, k] = _quadform(ekf.S, ekf.innovation)

    out = run_loop(plan.t, stepper, controller, x, noise, estimator=ekf,
                   measurement=design.measurement.H, u_max=plan.u_max, vf=vf,
                   substeps=substeps, contact_distance=contact_distance, accel=accel_noise,
                   on_update=record)
    for r in range(R):
        m = out.alive_until[r]
        for arr in (xh, sd, ne, ni):
            arr[r, m:] = np.nan
    return BatchResult(plan.t, out.x, plan.x_ref, xh, sd, ne, ni, out.u, out.saturated,
                       out.alive_until, out.status, vf)


# ---------------------------------------------------------------------------
# python-control blocks


def ekf_system(coefficients: Coefficients, design: FilterDesign, *, name: str = "ekf",
               output_prefix: str = "hat_"):
    """The EKF as a discrete-time python-control block (``dt = Ts``).

    Inputs: the measurements ``y[0..p-1]`` and the held input ``u``.
    Outputs: the posterior estimate ``hat_p1 hat_p2 hat_v1 hat_v2`` at the
    current sample (direct feedthrough from ``y``; none from ``u``, which only
    enters the prediction, so the block can close a loop through a static
    controller). States: the prior mean (n) and the prior covariance (n*n,
    row-major). The update is filterpy's ``ExtendedKalmanFilter.update`` and
    the prediction :meth:`TwoRobotEKF.predict`: the block gives the class's
    estimates (tested).

    Initial state: ``np.concatenate([x_prior, P_prior.ravel()])``.
    """
    import control

    n, p = design.n, design.measurement.p
    scratch = TwoRobotEKF(coefficients, design, record=False)

    def posterior(xstate, y):
        scratch.kf.x = np.array(xstate[:n], float)
        scratch.kf.P = np.array(xstate[n:], float).reshape(n, n)
        scratch.kf.update(np.asarray(y, float), scratch._hjac, scratch._hx, R=scratch.kf.R)
        return scratch.kf.x.copy(), scratch.kf.P.copy()

    def outfcn(t, xstate, u, params):
        return posterior(xstate, u[:p])[0][:4]

    def updfcn(t, xstate, u, params):
        x, P = posterior(xstate, u[:p])
        scratch.kf.x, scratch.kf.P = x, P
        scratch.predict(0, float(u[p]))
        return np.concatenate([scratch.kf.x, scratch.kf.P.ravel()])

    states = [f"xp[{i}]" for i in range(n)] + [f"P[{i},{j}]" for i in range(n) for j in range(n)]
    return control.NonlinearIOSystem(
        updfcn, outfcn, inputs=[f"y[{i}]" for i in range(p)] + ["u"],
        outputs=[output_prefix + s for s in STATE_NAMES], states=states, dt=design.sample_time,
        name=name)


def sampled_plant_system(coefficients: Coefficients, measurement: MeasurementModel,
                         sample_time: float, *, substeps: int = 4, name: str = "sampled_plant"):
    """The plant (6) sampled at Ts with the input held (the engine's ETDRK4), ``dt = Ts``.

    Inputs ``u`` and the measurement noise ``w[0..p-1]``; outputs the
    measurements ``y[i] = (H x)_i + w_i`` and the true state ``p1 p2 v1 v2``.
    """
    import control

    stepper = ETDStepper(coefficients, sample_time / substeps)
    H, p = measurement.H, measurement.p

    def updfcn(t, x, u, params):
        xs = np.asarray(x, float)[None]
        ua = np.array([float(u[0])])
        for _ in range(substeps):
            xs = stepper.step(xs, ua)
        return xs[0]

    def outfcn(t, x, u, params):
        x = np.asarray(x, float)
        return np.concatenate([H @ x + np.asarray(u[1:], float), x])

    return control.NonlinearIOSystem(
        updfcn, outfcn, inputs=["u"] + [f"w[{i}]" for i in range(p)],
        outputs=[f"y[{i}]" for i in range(p)] + list(STATE_NAMES), states=list(STATE_NAMES),
        dt=sample_time, name=name)


def sampled_controller_system(plan: LoopPlan, *, name: str = "controller",
                              input_prefix: str = "hat_"):
    """Control law (23) with the limit, on the plan's grid, as a static ``dt = Ts`` block.

    Input the estimate ``hat_p1 ... hat_v2``; output the applied input ``u``
    (``u_r(t_k) + K(t_k) (x_hat - x_r(t_k))``, clipped to u_max), with the
    gains the engine precomputes (k = round(t / Ts)).
    """
    import control

    law = loop_controller(plan)
    if law.integral:
        raise InputError("controller.integral", True,
                         "the static sampled block has no integral state; use the kernel")
    law.start(1)

    def outfcn(t, x, u, params):
        k = min(int(round(float(t) / plan.sample_time)), plan.t.size - 1)
        v = law.command(k, [float(z) for z in np.asarray(u, float)])
        return np.array([saturate(float(v), plan.u_max)[0]])

    return control.NonlinearIOSystem(
        None, outfcn, inputs=[input_prefix + s for s in STATE_NAMES], outputs=["u"],
        dt=plan.sample_time, name=name)


def observer_loop_system(plan: LoopPlan, coefficients: Coefficients, design: FilterDesign, *,
                         substeps: int = 4, name: str = "observer_loop"):
    """Sampled plant -> EKF -> controller -> plant, by ``control.interconnect``.

    External inputs the measurement noise ``w[i]``; outputs the true state
    ``p1 p2 v1 v2``, the estimate ``hat_*`` and ``u``. Returns ``(system,
    X0_of(x0))``, where ``X0_of(x0)`` builds the initial state vector from the
    true initial state (filter prior: ``design.prior(x_r(0))``).
    """
    import control

    p = design.measurement.p
    plant = sampled_plant_system(coefficients, design.measurement, plan.sample_time,
                                 substeps=substeps)
    ekf = ekf_system(coefficients, design)
    ctrl = sampled_controller_system(plan)
    loop = control.interconnect(
        [plant, ekf, ctrl], inputs=[f"w[{i}]" for i in range(p)],
        outputs=list(STATE_NAMES) + [f"hat_{s}" for s in STATE_NAMES] + ["u"], name=name)
    mx, mP = design.prior(plan.x_ref[0])

    def x0_of(x0):
        return np.concatenate([np.asarray(x0, float), mx, mP.ravel()])

    return loop, x0_of


# ---------------------------------------------------------------------------
# observability along the reference


def observability_matrices(coefficients: Coefficients, f_jet, H, *,
                           estimate_vf: bool = False) -> np.ndarray:
    """Dual Silverman-Meadows matrices ``O(t)`` (N, n p, n) of (8) with output ``H x``.

    ``f_jet`` is the jet of the gap (order >= n - 1) at N times; ``H`` (p, 4).
    With ``estimate_vf`` the state is ``[p1, p2, v1, v2, vf]`` (vf constant).
    """
    f_jet = np.asarray(f_jet, float)
    A = state_matrix_jet(coefficients, f_jet)
    n = 5 if estimate_vf else 4
    if estimate_vf:
        A5 = np.zeros(A.shape[:-2] + (5, 5))
        A5[..., :4, :4] = A
        A5[0, :, 2, 4] = coefficients.a[0]
        A5[0, :, 3, 4] = coefficients.a[1]
        A = A5
    H = np.atleast_2d(np.asarray(H, float))
    Hn = np.zeros((H.shape[0], n))
    Hn[:, :4] = H
    C = jets.constant(np.broadcast_to(Hn, (f_jet.shape[1],) + Hn.shape), jets.order(f_jet))
    return observability_matrix_ltv(A, C)


def _ruiz(M, iterations: int = 30) -> np.ndarray:
    """Ruiz equilibration: rows and columns scaled until their max-norms are ~1 (batched)."""
    M = np.array(M, float)
    for _ in range(iterations):
        r = np.sqrt(np.max(np.abs(M), axis=-1, keepdims=True))
        c = np.sqrt(np.max(np.abs(M), axis=-2, keepdims=True))
        M = M / np.where(r > 0, r, 1.0) / np.where(c > 0, c, 1.0)
    return M


def equilibrated_condition(obs, tol: float = 1e-10):
    """Rank and scale-free condition number of matrices ``obs`` (..., m, n).

    Rows and columns are first equilibrated (Ruiz), which removes the units
    of the outputs, of their time derivatives and of the states: the figure
    is invariant to any choice of units. Returns ``(rank, condition,
    singular values)``; rank counts singular values above ``tol`` times the
    largest, condition is ``inf`` for a rank-deficient matrix.
    """
    s = np.linalg.svd(_ruiz(obs), compute_uv=False)
    rank = np.sum(s > tol * s[..., :1], axis=-1)
    with np.errstate(divide="ignore"):
        cond = np.where(rank == s.shape[-1], s[..., 0] / s[..., -1], np.inf)
    return rank, cond, s


@dataclass(frozen=True, eq=False)
class ObservabilityProfile:
    """Rank and conditioning of ``O(t)`` for one measurement model along a time grid.

    Attributes
    ----------
    model : str
    t : ndarray (N,)
    rank : ndarray (N,) of int
    condition : ndarray (N,)
        Equilibrated condition number (inf where rank-deficient).
    n : int
        State dimension (5 with vf).
    """

    model: str
    t: np.ndarray
    rank: np.ndarray
    condition: np.ndarray
    n: int

    @property
    def observable(self) -> bool:
        """Full rank at every sample."""
        return bool(np.all(self.rank == self.n))

    @property
    def deficient_times(self) -> str:
        """Where the rank drops (``describe_times`` wording, "never" when observable)."""
        return describe_times(self.t, self.rank < self.n)

    def worst(self) -> tuple[float, float]:
        """Largest condition number and the time it occurs."""
        k = int(np.argmax(self.condition))
        return float(self.condition[k]), float(self.t[k])


def observability_profile(coefficients: Coefficients, gap, t, model, *,
                          estimate_vf: bool = False) -> ObservabilityProfile:
    """Rank and equilibrated condition of ``O(t)`` at the times ``t`` for ``model``.

    ``gap`` is the reference gap (a TimeFunction with exact jets); ``model`` a
    :class:`MeasurementModel` or a model name.
    """
    t = np.atleast_1d(np.asarray(t, float))
    name = model if isinstance(model, str) else model.name
    H = _MODELS[_check_name("model", name)][0]
    n = 5 if estimate_vf else 4
    obs = observability_matrices(coefficients, gap.jet(t, n - 1), H, estimate_vf=estimate_vf)
    rank, cond, _ = equilibrated_condition(obs)
    return ObservabilityProfile(name, t, rank, cond, n)


def unobservable_warning(reference, model, t, *, estimate_vf: bool = False) -> str | None:
    """A warning naming the times where ``model`` makes (8) unobservable (None if never)."""
    prof = observability_profile(reference.coefficients, reference.gap, t, model,
                                 estimate_vf=estimate_vf)
    if prof.observable:
        return None
    what = "[p1, p2, v1, v2, vf]" if estimate_vf else "[p1, p2, v1, v2]"
    return (f"measurement model '{prof.model}' leaves the linearization along the reference "
            f"unobservable (rank of the observability matrix {int(prof.rank.min())} < "
            f"{prof.n} for {what}) at {prof.deficient_times}: the filter cannot correct an error "
            "in the unobservable direction, and a loop closed on it may diverge")


#: A position whose Cramer-Rao std over a window exceeds this fraction of the smallest
#: reference gap is reported as weakly observable.
WEAK_FRACTION = 0.1


def observer_warnings(reference, design: FilterDesign, *, windows: int = 5) -> list[str]:
    """Warnings before running an EKF with ``design`` along ``reference``.

    * rank: where the linearization is unobservable (:func:`unobservable_warning`,
      times named; then nothing else is checked);
    * weak: where the Cramer-Rao std of a position from a ``duration / 10``
      window of samples exceeds ``WEAK_FRACTION`` of the smallest reference gap
      (observable on paper, but the data cannot place the robot).
    """
    out = []
    t = np.linspace(0.0, reference.duration, 501)
    msg = unobservable_warning(reference, design.measurement, t, estimate_vf=design.estimate_vf)
    if msg:
        return [msg]
    ts = design.sample_time
    window = max(ts, np.floor(reference.duration / 10 / ts) * ts)
    last = max(0.0, reference.duration - window)
    starts = np.rint(np.linspace(0.0, last, windows) / ts) * ts
    std, _ = crlb_std(sampled_information(reference, design.measurement, ts, starts, window))
    gap = float(np.min(reference.gap.jet(t, 0)[0]))
    weak = np.any(std[:, :2] > WEAK_FRACTION * gap, axis=1)
    if weak.any():
        worst = np.max(std[:, :2], axis=0)
        out.append(
            f"measurement model '{design.measurement.name}' observes the robots only weakly: "
            f"from {window:.3g} s of samples the Cramer-Rao std of (p1, p2) reaches "
            f"({_fmt_mm(worst[0])}, {_fmt_mm(worst[1])}) mm, more than {WEAK_FRACTION:g} x the "
            f"smallest reference gap ({gap * 1e3:.3g} mm), for windows starting at "
            + ", ".join(f"{v:.3g}" for v in starts[weak]) + " s")
    return out


def _gramian_system(reference, H):
    from .linearization import linearize_reference
    from .ltv import LTVSystem

    base = linearize_reference(reference)
    return LTVSystem(base.A, np.zeros((4, 1)), C=H, inputs=1, states=4, name="observed")


def sampled_information(reference, model: MeasurementModel, sample_time: float, starts,
                        window: float, *, early: int | None = None):
    """Square-root Fisher information of ``x(t0)`` from the samples of ``[t0, t0 + window]``.

    The information is ``J(t0) = sum_k Phi_k^T H^T R^-1 H Phi_k`` over the
    samples ``t_k = t0 + k Ts`` of the window, ``Phi_k = F_{k-1} ... F_0`` with
    ``F_j = expm(A(t_j) Ts)`` of the linearization (8) along the reference:
    the discrete observability Gramian weighted by the noise, exact for sampled
    measurements of the linearized system with A frozen over each period. Its
    inverse bounds the covariance of any unbiased estimate of ``x(t0)``
    (Cramer-Rao). It is accumulated as an upper-triangular factor ``U`` with
    ``J = U^T U`` (a QR update per sample), which keeps the figures exact when
    ``J`` spans more decades than a double holds (sim1 has an unstable mode).
    Returns ``U``, (len(starts), 4, 4), SI; with ``early = m`` also the
    factor of the first ``m`` samples only (``(U, U_early)``), whose bound is
    a valid upper bound of the whole window's (information only grows).
    """
    c = reference.coefficients
    starts = np.atleast_1d(np.asarray(starts, float))
    steps = int(round(window / sample_time))
    k0 = np.rint(starts / sample_time).astype(int)
    grid = (np.arange(int(k0.max()) + steps + 1)) * sample_time
    A = state_matrix_jet(c, reference.gap.jet(grid, 0))[0]
    F = expm_small(A * sample_time)
    Hw = model.H / model.std[:, None]
    Phi = np.broadcast_to(np.eye(4), (starts.size, 4, 4)).copy()
    U = np.zeros((starts.size, 4, 4))
    U_early = None
    for j in range(steps + 1):
        U = np.linalg.qr(np.concatenate([U, Hw @ Phi], axis=-2), mode="r")
        Phi = F[k0 + j] @ Phi
        if early is not None and j + 1 == min(int(early), steps + 1):
            U_early = U.copy()
    return U if early is None else (U, U_early)


#: Samples whose information gives the upper bound of an unresolved Cramer-Rao std.
EARLY_SAMPLES = 20


def crlb_bounds(U, samples: int, U_early=None) -> dict:
    """Cramer-Rao std of each state with its resolution, from the factor ``J = U^T U``.

    The factor is accumulated by ``samples`` QR updates of products of
    ``expm`` matrices: its column-scaled singular values carry an error of
    about ``delta = 4 n samples eps`` times the largest. Each std is bracketed
    by moving every singular value by ``+-delta`` (and, from above, by the
    bound of the first samples ``U_early`` when given, since information only
    grows with samples); it is *resolved* when the bracket is within 10 %.

    Returns
    -------
    dict of arrays (batch, n)
        ``std`` (``nan`` where not resolved), ``lower``, ``upper`` (``inf``
        when nothing bounds it: e.g. an exactly unobservable direction),
        ``resolved`` (bool).
    """
    U = np.asarray(U, float)
    n = U.shape[-1]
    delta = 4.0 * n * max(int(samples), 1) * np.finfo(float).eps

    def bracket(V_U):
        d = np.linalg.norm(V_U, axis=-2)
        d = np.where(d > 0, d, 1.0)
        _, sv, Vt = np.linalg.svd(V_U / d[..., None, :])
        V2 = np.swapaxes(Vt, -1, -2) ** 2
        top = sv[..., :1]
        lo_sv = np.maximum(sv - delta * top, 0.0)
        hi_sv = sv + delta * top
        with np.errstate(divide="ignore", invalid="ignore"):
            inv_lo = np.where(lo_sv > 0, 1.0 / np.where(lo_sv > 0, lo_sv, 1.0) ** 2, np.inf)
            var_hi = np.einsum("...ij,...j->...i", V2, inv_lo)
            var_hi = np.where(np.isnan(var_hi), np.inf, var_hi)
        var_lo = np.einsum("...ij,...j->...i", V2, 1.0 / hi_sv**2)
        return np.sqrt(var_lo) / d, np.sqrt(var_hi) / d

    lower, upper = bracket(U)
    if U_early is not None:
        _, up_early = bracket(np.asarray(U_early, float))
        upper = np.minimum(upper, up_early)
    resolved = np.isfinite(upper) & (upper <= 1.1 * lower)
    std = np.where(resolved, 0.5 * (lower + upper), np.nan)
    return {"std": std, "lower": lower, "upper": upper, "resolved": resolved}


def crlb_std(U, rel_tol: float = 1e-12) -> tuple[np.ndarray, np.ndarray]:
    """Cramer-Rao std ``sqrt(diag(J^-1))`` and the scaled condition number of ``J = U^T U``.

    The columns of ``U`` are scaled to unit norm first (``J`` to unit
    diagonal: the figure does not depend on the state units); singular values
    of the scaled factor below ``rel_tol`` times the largest count as zero,
    and the states touching that null space get an infinite std
    (unobservable from those samples). Batched over leading axes.
    """
    U = np.asarray(U, float)
    d = np.linalg.norm(U, axis=-2)
    d = np.where(d > 0, d, 1.0)
    _, sv, Vt = np.linalg.svd(U / d[..., None, :])
    good = sv > rel_tol * sv[..., :1]
    inv = np.where(good, 1.0 / np.where(good, sv, 1.0), 0.0)
    V = np.swapaxes(Vt, -1, -2)
    var = np.einsum("...ij,...j->...i", V**2, inv**2)
    null = np.einsum("...ij,...j->...i", np.abs(V), ~good) > 1e-6
    std = np.where(null, np.inf, np.sqrt(var) / d)
    with np.errstate(divide="ignore"):
        cond = np.where(good.all(axis=-1), (sv[..., 0] / sv[..., -1]) ** 2, np.inf)
    return std, cond


def analyze_observability(reference, models, *, sample_time: float, points: int = 501,
                          window: float | None = None, windows: int = 21,
                          estimate_vf: bool = False, gramians: bool = True,
                          rtol: float = 1e-12) -> dict:
    """Observability of (8) along ``reference`` for each measurement model.

    Parameters
    ----------
    reference : Reference
    models : sequence of MeasurementModel
        With their noise std (which weights the information figures).
    sample_time : float
        Ts [s], the measurement period.
    points : int
        Samples of O(t) on [0, duration].
    window : float, optional
        Sliding-window length [s] (default duration / 10).
    windows : int
        Number of sliding windows (starts evenly spaced on [0, duration - window]).
    estimate_vf : bool
        Profiles of the state augmented with vf.
    gramians : bool
        Compute the Gramians and information figures (the slower part).
    rtol : float
        Tolerance of the continuous Gramian (LSODA).

    Returns
    -------
    dict
        ``t``, ``window``, ``sample_time``, ``starts`` and, in ``models[name]``:
        ``profile`` (:class:`ObservabilityProfile`), ``std`` and, with
        ``gramians``: ``gramian`` (the continuous observability Gramian of
        ``y = H x`` on [0, T], states in mm and mm/s, from
        :func:`lti_microbots.gramians.observability_gramian`), ``crlb_x0``
        (Cramer-Rao std of x(0) from all samples of [0, T], SI),
        ``info_condition_x0`` and ``sliding_crlb`` (windows, 4), ``sliding_condition``:
        the same from the samples of each window ``[t0, t0 + window]``.
    """
    from .gramians import observability_gramian

    T = reference.duration
    t = np.linspace(0.0, T, int(points))
    window = T / 10 if window is None else float(window)
    steps = max(1, int(round(window / sample_time)))
    window = steps * sample_time
    last = max(0.0, T - window)
    starts = np.linspace(0.0, last, int(windows)) if windows > 1 and last > 0 else np.zeros(1)
    starts = np.rint(starts / sample_time) * sample_time
    out = {"t": t, "window": window, "sample_time": sample_time, "starts": starts,
           "estimate_vf": estimate_vf, "models": {}}
    for m in models:
        entry = {"profile": observability_profile(reference.coefficients, reference.gap, t, m,
                                                  estimate_vf=estimate_vf),
                 "std": np.asarray(m.std, float)}
        if gramians:
            entry["gramian"] = observability_gramian(
                _gramian_system(reference, m.H), 0.0, T, ivp_method="LSODA", rtol=rtol,
                scaling=[1e-3] * 4)
            entry["warnings"] = _resolution_warnings(m.name, entry["gramian"])
            horizon = (int(np.floor(T / sample_time + 1e-9))) * sample_time
            n_all = int(round(horizon / sample_time)) + 1
            U0, U0e = sampled_information(reference, m, sample_time, [0.0], horizon,
                                          early=EARLY_SAMPLES)
            b0 = crlb_bounds(U0, n_all, U0e)
            _, cond0 = crlb_std(U0)
            entry["crlb_x0"], entry["info_condition_x0"] = b0["std"][0], float(cond0[0])
            entry["crlb_x0_bounds"] = (b0["lower"][0], b0["upper"][0])
            Us, Use = sampled_information(reference, m, sample_time, starts, window,
                                          early=EARLY_SAMPLES)
            bs = crlb_bounds(Us, steps + 1, Use)
            _, cond = crlb_std(Us)
            entry["sliding_crlb"], entry["sliding_condition"] = bs["std"], cond
            entry["sliding_crlb_bounds"] = (bs["lower"], bs["upper"])
        out["models"][m.name] = entry
    return out


def _finite(v):
    v = float(v)
    return v if math.isfinite(v) else None


def _resolution_warnings(model: str, g) -> list[str]:
    if g.all_resolved:
        return []
    k = int(np.sum(~np.asarray(g.resolved)))
    return [f"measurement model '{model}': {k} of the {len(g.resolved)} eigenvalues of the "
            f"observability Gramian on [{g.t0:.4g}, {g.t1:.4g}] s are not resolved (smallest < "
            f"{g.eigenvalue_upper_bounds[0]:.3g}, states in mm and mm/s); condition number "
            f"{g.condition_text()}"]


def _crlb_warnings(model: str, std, bounds, what: str) -> list[str]:
    std = np.atleast_2d(std)
    if np.all(np.isfinite(std)):
        return []
    lo, hi = (np.atleast_2d(b) for b in bounds)
    i, j = np.argwhere(~np.isfinite(std))[0]
    up = "no upper bound" if not np.isfinite(hi[i, j]) else f"at most {hi[i, j]:.3g}"
    return [f"measurement model '{model}': the Cramer-Rao std {what} is not resolved for "
            f"{int(np.sum(~np.isfinite(std)))} state entries (e.g. state {j + 1}: at least "
            f"{lo[i, j]:.3g}, {up}, SI)"]


def observability_dict(result: dict) -> dict:
    """JSON-safe summary of :func:`analyze_observability` (SI; ``None`` for infinity)."""
    out = {"window": result["window"], "sample_time": result["sample_time"], "models": {}}
    for name, e in result["models"].items():
        prof = e["profile"]
        worst, at = prof.worst()
        d = {"observable": prof.observable, "rank_min": int(prof.rank.min()),
             "rank_deficient_times": prof.deficient_times,
             "condition_max": _finite(worst), "condition_max_at": at,
             "condition_median": _finite(np.median(prof.condition)),
             "noise_std": e["std"].tolist()}
        if "gramian" in e:
            g = e["gramian"]
            d["gramian"] = {"t0": g.t0, "t1": g.t1, "scaling": [float(v) for v in g.scaling],
                            "eigenvalues": g.resolved_eigenvalues,
                            "eigenvalues_computed": [float(v) for v in g.eigenvalues],
                            "eigenvalue_upper_bounds": [float(v)
                                                        for v in g.eigenvalue_upper_bounds],
                            "resolved": [bool(v) for v in g.resolved],
                            "digits": float(g.digits),
                            "condition_number": _finite(np.nan if g.condition_number is None
                                                        else g.condition_number),
                            "condition_at_least": float(g.condition_at_least)}
            d["crlb_x0"] = [_finite(v) for v in e["crlb_x0"]]
            lo, hi = e["crlb_x0_bounds"]
            d["crlb_x0_bounds"] = [[_finite(a), _finite(b)] for a, b in zip(lo, hi, strict=True)]
            d["warnings"] = (list(e.get("warnings", []))
                             + _crlb_warnings(name, e["crlb_x0"], e["crlb_x0_bounds"],
                                              "of x(0) from all samples")
                             + _crlb_warnings(name, e["sliding_crlb"], e["sliding_crlb_bounds"],
                                              "from a window"))
            d["info_condition_x0"] = _finite(e["info_condition_x0"])
            d["sliding_t0"] = [float(v) for v in result["starts"]]
            d["sliding_crlb"] = [[_finite(v) for v in row] for row in e["sliding_crlb"]]
            d["sliding_condition"] = [_finite(v) for v in e["sliding_condition"]]
        out["models"][name] = d
    return out


def observability_markdown(name: str, result: dict, plot: str | None = None) -> str:
    """Markdown section for one scenario: rank, conditioning, Gramian, Cramer-Rao bounds."""
    from .reports import markdown_table

    d = observability_dict(result)
    rows = []
    for model, e in d["models"].items():
        row = [f"`{model}`", ", ".join(f"{v:.3g}" for v in e["noise_std"]),
               "yes" if e["observable"] else "**no**", f"{e['rank_min']}",
               e["rank_deficient_times"], _fmt_g(e["condition_median"]),
               f"{_fmt_g(e['condition_max'])} at {e['condition_max_at']:.3g} s"]
        if "crlb_x0" in e:
            crlb = e["crlb_x0"]
            sl = np.array([[np.nan if v is None else v for v in r] for r in e["sliding_crlb"]])
            worst = np.max(np.where(np.isnan(sl[:, :2]), np.inf, sl[:, :2]), axis=1)
            k = int(np.argmax(worst))
            row += [", ".join(_fmt_mm(v) for v in crlb[:2]) + " mm; "
                    + ", ".join(_fmt_mm(v) for v in crlb[2:]) + " mm/s",
                    ", ".join(_fmt_mm(v) for v in sl[k, :2]) + f" mm at t0 = "
                    f"{e['sliding_t0'][k]:.3g} s",
                    ", ".join(_fmt_mm(v) for v in np.nanmin(
                        np.where(np.isnan(sl[:, :2]), np.inf, sl[:, :2]), axis=0)) + " mm",
                    " ".join(f"{v:.3g}" if ok else f"not resolved (< {b:.2g})" for v, ok, b in
                             zip(e["gramian"]["eigenvalues_computed"], e["gramian"]["resolved"],
                                 e["gramian"]["eigenvalue_upper_bounds"], strict=True))]
        rows.append(row)
    header = ["model", "noise std (SI)", "observable along the reference", "min rank",
              "rank deficient at", "equilibrated cond O(t), median",
              "equilibrated cond O(t), worst (at)"]
    if rows and len(rows[0]) > len(header):
        header += ["CRLB std of x(0) from all samples of [0, T]",
                   f"CRLB std of p1, p2 from a {d['window']:.3g} s window: worst (start)",
                   "... best", "Gramian eigenvalues on [0, T] (states in mm, mm/s)"]
    lines = [f"## {name}", "", markdown_table(header, rows)]
    if plot:
        lines += [f"![observability {name}]({plot})", ""]
    return "\n".join(lines) + "\n"


def _fmt_g(v, digits=3):
    return "inf" if v is None else f"{v:.{digits}g}"


def _fmt_mm(v):
    if v is None or np.isnan(v):
        return "not resolved"
    return "inf" if not np.isfinite(v) else f"{v * 1e3:.3g}"


def plot_observability(name: str, result: dict, path) -> None:
    """Equilibrated condition of O(t) and sliding Cramer-Rao std of the positions, per model."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 1, figsize=(7.5, 7.5), sharex=True)
    for model, e in result["models"].items():
        prof = e["profile"]
        cond = np.where(np.isfinite(prof.condition), prof.condition, np.nan)
        line, = axes[0].semilogy(prof.t, cond, lw=1.2, label=model)
        bad = prof.rank < prof.n
        if bad.any():
            axes[0].plot(prof.t[bad], np.full(int(bad.sum()), 1.0), "x", ms=3,
                         color=line.get_color(), label=f"{model}: rank deficient (plotted at 1)")
        if "sliding_crlb" in e:
            crlb = np.where(np.isfinite(e["sliding_crlb"]), e["sliding_crlb"], np.nan) * 1e3
            axes[1].semilogy(result["starts"], crlb[:, 0], "-o", ms=3, color=line.get_color(),
                             label=f"{model}: p1")
            axes[1].semilogy(result["starts"], crlb[:, 1], "--s", ms=3, color=line.get_color(),
                             label=f"{model}: p2")
    vf = " (state augmented with vf)" if result.get("estimate_vf") else ""
    axes[0].set_ylabel("equilibrated cond O(t)")
    axes[0].set_title(f"{name}: observability of (8) along the reference{vf}")
    axes[1].set_ylabel("Cramer-Rao std of p(t0) [mm]")
    axes[1].set_xlabel(f"time t; window start t0 (window {result['window']:.3g} s) [s]")
    for a in axes:
        a.grid(alpha=0.3, which="both")
        a.legend(fontsize=7, loc="best")
    fig.tight_layout()
    save_figure(fig, path, dpi=110)
    plt.close(fig)


# ---------------------------------------------------------------------------
# consistency and run summaries


def chi2_bounds(dof: int, runs: int, level: float = 0.95) -> tuple[float, float]:
    """Two-sided bounds of the average of ``runs`` independent chi-square(dof) variables."""
    from scipy.stats import chi2

    a = (1 - level) / 2
    return (float(chi2.ppf(a, dof * runs) / runs), float(chi2.ppf(1 - a, dof * runs) / runs))


def observer_summary(result, ekf: TwoRobotEKF, window) -> dict:
    """JSON-safe estimation figures of one engine run with :class:`TwoRobotEKF`.

    ``estimation_rmse`` (4) over the samples in ``window`` (x_hat - x),
    ``estimation_rmse_all`` over the whole run, ``nees_mean`` / ``nis_mean``
    over the window with their single-run 95 % bounds (chi-square of the
    window's sample count).
    """
    h = ekf.history()
    m = min(result.t.size, h["x"].shape[0])
    t = result.t[:m]
    err = h["x"][:m, :4] - result.x[:m]
    lo, hi = window
    sel = (t >= lo - 1e-12) & (t <= hi + 1e-12)
    truth = np.zeros((m, ekf.design.n))
    truth[:, :4] = result.x[:m]
    ne = nees(truth, h["x"][:m], h["P"][:m])
    out = {"estimation_rmse": [float(v) for v in np.sqrt(np.mean(err[sel] ** 2, axis=0))]
           if sel.any() else [None] * 4,
           "estimation_rmse_all": [float(v) for v in np.sqrt(np.mean(err**2, axis=0))]}
    if sel.any():
        n, p, k = ekf.design.n, ekf.design.measurement.p, int(sel.sum())
        out["nees_mean"] = float(np.mean(ne[sel]))
        out["nis_mean"] = float(np.mean(h["nis"][:m][sel]))
        out["nees_bounds_95"] = list(chi2_bounds(n, k))
        out["nis_bounds_95"] = list(chi2_bounds(p, k))
    if ekf.design.estimate_vf:
        out["vf_estimate_final"] = float(h["x"][m - 1, 4])
        out["vf_std_final"] = float(h["sd"][m - 1, 4])
    return out


def plot_estimates(t, x, x_hat, sd, path, *, title: str = "", zoom: float | None = None) -> None:
    """Estimate vs truth with the 3-sigma band (left: first ``zoom`` s; right: the error)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    labels = ("p1 [mm]", "p2 [mm]", "v1 [mm/s]", "v2 [mm/s]")
    fig, axes = plt.subplots(4, 2, figsize=(11, 9), sharex="col")
    zoom = t[-1] if zoom is None else zoom
    z = t <= zoom + 1e-12
    for i in range(4):
        ax = axes[i, 0]
        ax.plot(t[z], x[z, i] * 1e3, "k-", lw=1.0, label="truth")
        ax.plot(t[z], x_hat[z, i] * 1e3, "r-", lw=0.8, label="estimate")
        ax.fill_between(t[z], (x_hat[z, i] - 3 * sd[z, i]) * 1e3,
                        (x_hat[z, i] + 3 * sd[z, i]) * 1e3, color="r", alpha=0.2,
                        label="estimate ± 3 sigma")
        ax.set_ylabel(labels[i])
        ax = axes[i, 1]
        e = (x_hat[:, i] - x[:, i]) * 1e3
        ax.plot(t, e, "k-", lw=0.5, label="estimate - truth")
        ax.fill_between(t, -3 * sd[:, i] * 1e3, 3 * sd[:, i] * 1e3, color="r", alpha=0.2,
                        label="± 3 sigma")
        lim = 3 * np.nanmedian(sd[t >= min(t[-1] * 0.5, 1.0), i]) * 1e3 * 3
        if np.isfinite(lim) and lim > 0:
            ax.set_ylim(-lim, lim)
    axes[0, 0].set_title(f"{title}: first {zoom:.3g} s")
    axes[0, 1].set_title("estimation error (3-sigma band)")
    axes[-1, 0].set_xlabel("t [s]")
    axes[-1, 1].set_xlabel("t [s]")
    for a in axes.ravel():
        a.grid(alpha=0.3)
    axes[0, 0].legend(fontsize=7)
    axes[0, 1].legend(fontsize=7)
    fig.tight_layout()
    save_figure(fig, path, dpi=100)
    plt.close(fig)


def write_estimate_files(scenario, result, ekf: TwoRobotEKF, out) -> list:
    """CSV of the estimates and their std, and the estimate-vs-truth plot, into ``out``."""
    import csv

    out = prepare_out(out)
    h = ekf.history()
    m = min(result.t.size, h["x"].shape[0])
    n = ekf.design.n
    names = list(STATE_NAMES) + (["vf"] if n == 5 else [])
    path = output_path(out, scenario.name, "estimates", "csv")
    with atomic_open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        units = ["m", "m", "m_s", "m_s", "m_s"][:n]  # SI, as the simulation CSV
        w.writerow(["t_s"] + [f"{s}_hat_{u}" for s, u in zip(names, units, strict=True)]
                   + [f"{s}_sd_{u}" for s, u in zip(names, units, strict=True)] + ["nis_1"])
        for k in range(m):
            w.writerow([f"{result.t[k]:.9g}", *(f"{v:.12g}" for v in h["x"][k]),
                        *(f"{v:.6g}" for v in h["sd"][k]), f"{h['nis'][k]:.6g}"])
    png = output_path(out, scenario.name, "estimates", "png")
    plot_estimates(result.t[:m], result.x[:m], h["x"][:m, :4], h["sd"][:m, :4], png,
                   title=f"{scenario.name}, EKF on '{ekf.design.measurement.name}'",
                   zoom=min(0.3, float(result.t[m - 1])))
    return [path, png]


def observability_command(args) -> int:
    """``lti-microbots observability SCENARIO [--measure M] [--measure-std S] [--points N]
    [--window S] [--json] [--out DIR]`` (to be wired in :mod:`lti_microbots.cli`).

    Rank, equilibrated condition, Gramian and Cramer-Rao bounds along the
    reference for one measurement model (``--measure``) or all of them.
    ``args`` needs ``scenario, json, out``; ``measure, measure_std, points,
    window`` are optional (``getattr`` defaults).
    """
    import sys

    from .scenario import load_scenario
    from .trajectory import plan_reference

    s = load_scenario(args.scenario)
    measure = getattr(args, "measure", None)
    names = [measure] if measure else list(MEASUREMENT_MODELS)
    plan_ts = s.simulation.sample_time
    ref = plan_reference(s.coefficients, s.gap, x1_0=s.reference.x1, v1_0=s.reference.v1,
                         duration=s.simulation.duration, u_max=s.controller.u_max)
    options = (observer_options(s.extensions["observer"]) if "observer" in s.extensions
               else ObserverOptions())
    models = [design_filter(s, None, measure=n, measure_std=getattr(args, "measure_std", None),
                            options=options if n == (options.model or "full") else
                            ObserverOptions()).measurement for n in names]
    res = analyze_observability(ref, models, sample_time=plan_ts,
                                points=getattr(args, "points", None) or 501,
                                window=getattr(args, "window", None))
    out = observability_dict(res)
    out["t"] = res["t"].tolist()
    for name, e in res["models"].items():
        out["models"][name]["rank"] = e["profile"].rank.tolist()
        out["models"][name]["condition"] = [_finite(v) for v in e["profile"].condition]
    out["warnings"] = [w for m in models for w in observer_warnings(
        ref, FilterDesign(m, plan_ts, (0.0, 0.0)))]
    out["warnings"] += [w for e in out["models"].values() for w in e.get("warnings", [])]
    from .json_units import OBSERVABILITY_UNITS, units_for

    out["units"] = units_for(out, OBSERVABILITY_UNITS)
    if args.out:
        d = prepare_out(args.out)
        png = output_path(d, s.name, "observability", "png")
        plot_observability(s.name, res, png)
        write_text(output_path(d, s.name, "observability", "md"),
                   f"# Observability of `{s.name}`\n\n"
                   + observability_markdown(s.name, res, png.name))
        write_json(output_path(d, s.name, "observability", "json"), out, indent=None)
    if args.json:
        emit_json(out)
    else:
        sys.stdout.write(observability_markdown(s.name, res))
        for w in out["warnings"]:
            sys.stdout.write(f"warning: {w}\n")
    return 0
