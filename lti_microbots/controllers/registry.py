"""The controller registry: every controller kind declared once, in one place.

A kind (:class:`ControllerKind`) declares its name, the ``[controller]`` keys
it needs and the new keys it brings (with their checks, :class:`OptionSpec`),
its plan builder, whether its estimator sees a measurement model, how many
robots it supports, the reference starts it accepts, and the extra summary
fields of its runs. The scenario loader, the engine, the command line,
``compare`` and the Monte Carlo study ask the registry (:func:`get_kind`,
:func:`kind_names`) and never branch on a kind's name. A new controller is
one module and one :func:`register_kind` call::

    from lti_microbots.controllers.registry import ControllerKind, register_kind

    def plan_toy(request):            # -> LoopPlan (controllers.plan)
        ...

    register_kind(ControllerKind("toy", plan_toy, description="a toy law"))

The built-in kinds (:data:`BUILTIN_KINDS`, at the end of this module) are
declared with their plan builders as ``"module:function"`` strings, resolved
on first use, so that looking a kind up (loading a scenario, ``--help``)
imports none of the numerical modules.

* ``backstepping``: the paper's law (Lemma 2, Proposition 2); 2 robots; no estimator;
* ``tvlqr``: finite-horizon LQR on the exact ZOH discretization of (8) along
  the reference; any N; no estimator;
* ``lqg``: ``tvlqr`` fed by a time-varying Kalman filter; 2 robots;
* ``adaptive``: ``tvlqr`` re-planned on an augmented EKF's estimate of a_i,
  alpha_i, e_i and vf; 2 robots;
* ``nmpc``: receding-horizon control on the nonlinear model (6) (CasADi:
  IPOPT or fatrop), |u| <= u_max and the contact constraint; any N; its
  own ``[controller]`` keys ``nmpc_*`` (:data:`NMPC_OPTIONS`); not in
  ``compare``'s default set (a solve every sample).

Option checks that any kind can use: :func:`number_check` (a number in a
range, with its unit), :func:`integer_check` and :func:`choice_check`.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from dataclasses import dataclass

from ..base.errors import InputError

__all__ = ["OptionSpec", "ControllerKind", "PlanRequest", "COMMON_KEYS", "BUILTIN_KINDS",
           "NMPC_OPTIONS", "register_kind", "unregister_kind", "get_kind", "kind_names",
           "option_specs", "resolve", "number_check", "integer_check", "choice_check"]


@dataclass(frozen=True)
class OptionSpec:
    """A ``[controller]`` key that a kind brings, with its check.

    Attributes
    ----------
    name : str
        The key (``controller.<name>`` in messages).
    check : callable
        ``check(key, value) -> value``: the normalized value, or raises
        :class:`~lti_microbots.base.errors.InputError` naming ``key``.
    default : object
        The value when the key is absent.
    doc : str
        One line for the documentation (with the unit).
    """

    name: str
    check: Callable
    default: object = None
    doc: str = ""


@dataclass(frozen=True)
class PlanRequest:
    """What a kind's plan builder gets (:attr:`ControllerKind.plan`).

    Attributes
    ----------
    scenario : Scenario
        The scenario (:mod:`lti_microbots.scenario`).
    reference : object
        The planned reference (``state(t)``, ``input(t)``, ``coefficients``).
    t : numpy.ndarray (T,)
        The sample grid [s].
    sample_time : float
        Ts [s].
    measure : str or None
        The measurement model the kind's estimator sees (None: its default).
    measure_std : sequence of float or None
        Its noise std override [m or m/s].
    """

    scenario: object
    reference: object
    t: object
    sample_time: float
    measure: str | None = None
    measure_std: object = None


@dataclass(frozen=True)
class ControllerKind:
    """One controller kind of the registry.

    Attributes
    ----------
    name : str
        Its name (``[controller] kind``, ``--controller``).
    plan : callable or str
        ``plan(request: PlanRequest) -> LoopPlan``, or ``"module:function"``.
    description : str
        One line for ``--help`` and the docs.
    required : tuple of str
        ``[controller]`` keys the kind needs.
    options : tuple of OptionSpec
        New ``[controller]`` keys the kind brings (beyond the common ones).
    measures : bool
        Its estimator sees a measurement model (``--measure``, ``[observer] model``).
    max_robots : int or None
        The largest N it supports (None: any N).
    starts : tuple of str
        The ``[reference] start`` values it accepts.
    default_start : str
        The start when ``[reference] start`` is not given: ``"reference"``, or
        ``"optimal"`` (an optimal join from x0 when x0 is off the reference, else
        the reference itself).
    sensing : bool
        It accepts a ``[sensing]`` measurement period and delay.
    runner : callable, str or None
        ``runner(plan, substeps) -> (controller, estimator)``: the kernel's
        objects for a plan; None: the gain schedule of the plan and the
        estimator its plan builds (:func:`lti_microbots.engine.loop_plan.loop_objects`).
    summary : callable, str or None
        ``summary(plan, result, scenario, vf) -> dict``: extra summary fields of
        a run (the adaptive kind: what its filter learned).
    in_compare : bool
        ``compare`` runs it by default.
    integral : bool
        ``[controller] integral`` (integral action on the mean position error)
        applies to it.
    batch : bool
        A study may hand many runs of one plan to the kernel as one batch
        (False: every step of a run solves an optimization, so a study runs
        them one at a time, with progress between runs).
    """

    name: str
    plan: Callable | str
    description: str = ""
    required: tuple[str, ...] = ()
    options: tuple[OptionSpec, ...] = ()
    measures: bool = False
    max_robots: int | None = 2
    starts: tuple[str, ...] = ("reference", "measured", "optimal")
    default_start: str = "reference"
    sensing: bool = True
    runner: Callable | str | None = None
    summary: Callable | str | None = None
    in_compare: bool = True
    integral: bool = True
    batch: bool = True

    def __post_init__(self):
        object.__setattr__(self, "_resolved", {})  # the resolved string targets (a cache)

    def call(self, attribute: str, *args, **kwargs):
        """Call the kind's ``plan``, ``runner`` or ``summary`` (resolving a string once)."""
        fn = self._resolved.get(attribute)
        if fn is None:
            fn = resolve(getattr(self, attribute))
            self._resolved[attribute] = fn
        return fn(*args, **kwargs)

    def supports(self, n_robots: int) -> bool:
        """Whether the kind runs rows of ``n_robots`` robots."""
        return self.max_robots is None or n_robots <= self.max_robots


def resolve(target):
    """A callable, or the object named by ``"package.module:attribute"``.

    Parameters
    ----------
    target : callable or str
        The object or its dotted path.

    Returns
    -------
    object
        The callable.
    """
    if not isinstance(target, str):
        return target
    module, _, attr = target.partition(":")
    return getattr(importlib.import_module(module), attr)


#: The keys of ``[controller]`` every kind may read (fields of the scenario's ControllerSpec).
COMMON_KEYS = ("kind", "u_max", "gains", "position_scale", "velocity_scale", "input_scale",
               "integral", "integral_scale", "adapt", "adapt_spread", "adapt_vf_std",
               "adapt_schedule")

_KINDS: dict[str, ControllerKind] = {}


def _load_builtins() -> None:
    if not _KINDS:
        for kind in BUILTIN_KINDS:
            _KINDS[kind.name] = kind


def register_kind(kind: ControllerKind, *, replace: bool = False) -> ControllerKind:
    """Add ``kind`` to the registry.

    Parameters
    ----------
    kind : ControllerKind
        The kind.
    replace : bool, optional
        Allow replacing a kind of the same name (default False).

    Returns
    -------
    ControllerKind
        ``kind``.

    Raises
    ------
    InputError
        A name already registered (without ``replace``), an option key that
        another kind declares differently, or a bad name.
    """
    _load_builtins()
    if not (isinstance(kind.name, str) and kind.name.isidentifier()):
        raise InputError("kind.name", kind.name, "must be an identifier")
    if kind.name in _KINDS and not replace:
        raise InputError("kind.name", kind.name, "is already registered "
                         f"(known: {', '.join(kind_names())}); pass replace=True")
    others = {o.name: o for k in _KINDS.values() if k.name != kind.name for o in k.options}
    for opt in kind.options:
        if opt.name in COMMON_KEYS or (opt.name in others and others[opt.name] is not opt):
            raise InputError(f"controller.{opt.name}", kind.name,
                             "is already a [controller] key (common, or another kind's)")
    _KINDS[kind.name] = kind
    return kind


def unregister_kind(name: str) -> None:
    """Remove a kind (tests register toy kinds and remove them).

    Parameters
    ----------
    name : str
        The kind's name.
    """
    _KINDS.pop(name, None)


def kind_names(*, n_robots: int | None = None) -> tuple[str, ...]:
    """The registered kinds, in registration order (those supporting ``n_robots``).

    Parameters
    ----------
    n_robots : int, optional
        Keep only the kinds that run rows of this many robots.

    Returns
    -------
    tuple of str
        The names.
    """
    _load_builtins()
    return tuple(n for n, k in _KINDS.items() if n_robots is None or k.supports(n_robots))


def get_kind(name, *, key: str = "controller.kind") -> ControllerKind:
    """The registered kind ``name``.

    Parameters
    ----------
    name : str
        The kind's name.
    key : str, optional
        The scenario key named in the error (default ``controller.kind``).

    Returns
    -------
    ControllerKind
        The kind.

    Raises
    ------
    InputError
        An unknown name (the message lists the known ones).
    """
    _load_builtins()
    kind = _KINDS.get(name) if isinstance(name, str) else None
    if kind is None:
        raise InputError(key, name, f"must be one of {', '.join(_KINDS)}")
    return kind


def option_specs() -> dict[str, OptionSpec]:
    """Every ``[controller]`` key a registered kind brings, by name.

    Returns
    -------
    dict of str to OptionSpec
        The keys and their checks.
    """
    _load_builtins()
    return {o.name: o for k in _KINDS.values() for o in k.options}


def number_check(unit: str = "", *, minimum: float | None = None, above: float | None = None,
                 maximum: float | None = None, optional: bool = False) -> Callable:
    """An :attr:`OptionSpec.check`: a finite number (not a bool) in a range.

    Parameters
    ----------
    unit : str, optional
        The unit named in the message.
    minimum, above, maximum : float, optional
        ``value >= minimum``, ``value > above``, ``value <= maximum``.
    optional : bool, optional
        Accept None (the kind's default, e.g. "one sample period").

    Returns
    -------
    callable
        ``check(key, value) -> float`` raising :class:`InputError` naming ``key``.
    """

    def check(key, value):
        if isinstance(value, bool) or not isinstance(value, (int, float)) or \
                value != value or value in (float("inf"), float("-inf")):
            raise InputError(key, value, "must be a finite number", unit)
        v = float(value)
        if minimum is not None and not v >= minimum:
            raise InputError(key, v, f"must be >= {minimum:g}", unit)
        if above is not None and not v > above:
            raise InputError(key, v, f"must be > {above:g}", unit)
        if maximum is not None and not v <= maximum:
            raise InputError(key, v, f"must be <= {maximum:g}", unit)
        return v

    return _none_passes(check) if optional else check


def integer_check(*, minimum: int = 1, maximum: int | None = None,
                  optional: bool = False) -> Callable:
    """An :attr:`OptionSpec.check`: an integer (not a bool) in ``[minimum, maximum]``.

    Parameters
    ----------
    minimum, maximum : int, optional
        The range (default ``>= 1``, no upper bound).
    optional : bool, optional
        Accept None.

    Returns
    -------
    callable
        ``check(key, value) -> int`` raising :class:`InputError` naming ``key``.
    """

    def check(key, value):
        if isinstance(value, bool) or not isinstance(value, int):
            raise InputError(key, value, "must be an integer")
        if value < minimum or (maximum is not None and value > maximum):
            raise InputError(key, value, f"must be an integer >= {minimum}"
                             + ("" if maximum is None else f" and <= {maximum}"))
        return int(value)

    return _none_passes(check) if optional else check


def _none_passes(check: Callable) -> Callable:
    """``check`` that also accepts None (the kind's default) and returns it."""

    def optional_check(key, value):
        return None if value is None else check(key, value)

    return optional_check


def choice_check(choices: tuple) -> Callable:
    """An :attr:`OptionSpec.check`: one of ``choices`` (strings).

    Parameters
    ----------
    choices : tuple of str
        The accepted values.

    Returns
    -------
    callable
        ``check(key, value) -> str`` raising :class:`InputError` naming ``key``.
    """

    def check(key, value):
        if not isinstance(value, str) or value not in choices:
            raise InputError(key, value, f"must be one of {', '.join(choices)}")
        return value

    return check


#: The ``[controller]`` keys of the ``nmpc`` kind (:mod:`lti_microbots.controllers.nmpc`).
NMPC_OPTIONS = (
    OptionSpec("nmpc_horizon", number_check("s", above=0.0, maximum=60.0), 0.5,
               "prediction horizon [s] (default 0.5 s)"),
    OptionSpec("nmpc_step", number_check("s", above=0.0, optional=True), None,
               "length of one input piece of the prediction [s], a whole number of control "
               "periods (default: the multiple of Ts nearest 10 ms, at least Ts)"),
    OptionSpec("nmpc_substeps", integer_check(minimum=1, maximum=64, optional=True), None,
               "ETDRK4 steps of the prediction per input piece (default: one per control "
               "period)"),
    OptionSpec("nmpc_max_iter", integer_check(minimum=1, maximum=10000), 100,
               "iteration limit of one solve (default 100); a solve that stops there fails"),
    OptionSpec("nmpc_margin", number_check("m", minimum=0.0), 1e-4,
               "clearance kept above every contact distance at the prediction's nodes [m] "
               "(default 1e-4 m)"),
    OptionSpec("nmpc_final_weight", number_check(minimum=0.0), 0.0,
               "multiple of the position weight 1/position_scale^2 added to the terminal "
               "weight at the run's last sample (default 0: the LQR cost-to-go alone)"),
    OptionSpec("nmpc_solver", choice_check(("fatrop", "ipopt")), "ipopt",
               "the NLP solver: ipopt (warm-started primal-dual, each solve bounded to 1 s "
               "of wall time, default) or fatrop (structure-exploiting interior point; no "
               "time bound: a solve may not return)"),
)

#: The ``[controller]`` keys of the ``adaptive`` kind beyond the common ``adapt*`` ones.
ADAPTIVE_OPTIONS = (
    OptionSpec("adapt_target", choice_check(("positions", "gap")), "positions",
               "what the re-plan holds: positions (the nominal reference's positions with the "
               "gap offset the estimated plant needs, default) or gap (the commanded gap at "
               "the velocity the estimated plant holds it with; docs/adaptive.md)"),
)

_PKG = "lti_microbots.controllers"

#: The built-in kinds, registered on first use of the registry.
BUILTIN_KINDS = (
    ControllerKind(
        "backstepping", f"{_PKG}.backstepping:plan_backstepping",
        description="the paper's backstepping law (Lemma 2, Proposition 2; [controller] gains)",
        required=("gains",), starts=("reference",), integral=False),
    ControllerKind(
        "tvlqr", f"{_PKG}.tvlqr:plan_tvlqr",
        description="finite-horizon LQR on the exact sampled-data discretization of (8)",
        max_robots=None, default_start="optimal"),
    ControllerKind(
        "lqg", f"{_PKG}.tvlqr:plan_lqg",
        description="tvlqr fed by a time-varying Kalman filter (--measure)", measures=True,
        default_start="optimal"),
    ControllerKind(
        "adaptive", f"{_PKG}.adaptive:plan_adaptive",
        description="tvlqr re-planned on an augmented EKF's estimate of a, alpha, e and vf",
        measures=True, sensing=False, runner=f"{_PKG}.adaptive:adaptive_runner",
        summary=f"{_PKG}.adaptive:adaptive_summary", in_compare=False,
        options=ADAPTIVE_OPTIONS),
    ControllerKind(
        "nmpc", f"{_PKG}.nmpc:plan_nmpc",
        description="receding horizon on the nonlinear model (6): |u| <= u_max, gaps above "
                    "contact (CasADi; [controller] nmpc_* keys)",
        required=("u_max",), options=NMPC_OPTIONS, max_robots=None,
        runner=f"{_PKG}.nmpc:nmpc_runner", in_compare=False, default_start="optimal",
        batch=False),
)
