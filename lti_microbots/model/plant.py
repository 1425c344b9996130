"""The nonlinear plant (6) of two magnetic microrobots and its linearization (8).

State ``x = [p1, p2, v1, v2]`` (positions [m], velocities [m/s]); inputs the
field gradient ``u`` [T/m] and the blood velocity ``vf`` [m/s]::

    p1' = v1
    p2' = v2
    v1' = -a1 (v1 - vf) - e1 / (p1 - p2)^4 + alpha1 u
    v2' = -a2 (v2 - vf) + e2 / (p1 - p2)^4 + alpha2 u

(the paper's (6) is the case ``vf = 0``). The plain functions work on a batch:
``x`` of shape ``(..., 4)``, ``u`` and ``vf`` broadcast against ``x[..., 0]``,
and coefficients of shape ``(2,)`` or ``(..., 2)`` (a batch of plants).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import TYPE_CHECKING

import numpy as np

from ..base.errors import InputError
from .parameters import Coefficients

if TYPE_CHECKING:  # python-control loads when a block is built (plant_system)
    import control

__all__ = [
    "STATE_NAMES",
    "INPUT_NAMES",
    "coefficient_arrays",
    "dynamics",
    "scalar_dynamics",
    "state_matrix",
    "jacobian_state",
    "jacobian_input",
    "plant_system",
]

STATE_NAMES = ("p1", "p2", "v1", "v2")
INPUT_NAMES = ("u", "vf")


def coefficient_arrays(params) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Return ``(a, alpha, e)`` arrays of shape ``(..., 2)``.

    Parameters
    ----------
    params : Coefficients or mapping
        A :class:`Coefficients`, a python-control params mapping with keys
        ``a1 a2 alpha1 alpha2 e1 e2``, or a mapping with array entries ``a``,
        ``alpha``, ``e`` of shape ``(..., 2)`` (a batch of plants).

    Returns
    -------
    a : numpy.ndarray, shape (..., 2)
        Drag coefficients a_i [1/s].
    alpha : numpy.ndarray, shape (..., 2)
        Magnetic sensitivities alpha_i [m/s^2 per T/m].
    e : numpy.ndarray, shape (..., 2)
        Interaction coefficients e_i [m^5/s^2].

    Raises
    ------
    InputError
        If ``params`` is neither Coefficients nor a mapping, or a
        python-control params mapping lacks one of its six keys.
    """
    if isinstance(params, Coefficients):
        return np.asarray(params.a), np.asarray(params.alpha), np.asarray(params.e)
    if isinstance(params, Mapping):
        if "a" in params:
            return (np.asarray(params["a"], float), np.asarray(params["alpha"], float),
                    np.asarray(params["e"], float))
        try:
            return (
                np.array([params["a1"], params["a2"]], float),
                np.array([params["alpha1"], params["alpha2"]], float),
                np.array([params["e1"], params["e2"]], float),
            )
        except KeyError as exc:
            raise InputError(f"params[{exc.args[0]!r}]", "<missing>",
                             "python-control plant params need a1 a2 alpha1 alpha2 e1 e2") from None
    raise InputError("params", type(params).__name__, "must be Coefficients or a mapping")


def dynamics(t, x, u, params, *, vf=0.0) -> np.ndarray:
    """Right-hand side of (6) with blood velocity ``vf``.

    Parameters
    ----------
    t : float
        Time [s] (unused: the plant is time invariant).
    x : array_like, shape (..., 4)
        ``[p1, p2, v1, v2]`` [m, m, m/s, m/s].
    u : array_like, broadcastable to ``x[..., 0]``
        Field gradient [T/m].
    params : Coefficients or mapping
        See :func:`coefficient_arrays`.
    vf : array_like, optional
        Blood velocity [m/s] (keyword only; the paper's (6) is ``vf = 0``).

    Returns
    -------
    numpy.ndarray, shape (..., 4)
        ``dx/dt`` [m/s, m/s, m/s^2, m/s^2].

    Examples
    --------
    (6) by hand at a gap of 10 mm, where ``e_i / gap^4 = e_i * 1e8``: robot 1
    is pulled back by ``e1 1e8 = 1`` m/s^2, robot 2 forward by ``e2 1e8 = 2``,
    and ``u = 0.1`` T/m adds ``alpha_i u``; robot 1 also feels its drag
    ``-a1 v1``:

    >>> import numpy as np
    >>> from lti_microbots.model.parameters import Coefficients
    >>> from lti_microbots.model.plant import dynamics
    >>> c = Coefficients(a=(1.0, 2.0), alpha=(3.0, 4.0), e=(1e-8, 2e-8))
    >>> xdot = dynamics(0.0, [0.01, 0.0, 0.01, 0.0], 0.1, c)
    >>> np.round(xdot, 9).tolist()                  # [v1, v2, -a1 v1 - 1 + 0.3, 2 + 0.4]
    [0.01, 0.0, -0.71, 2.4]
    """
    x = np.asarray(x, float)
    a, alpha, e = coefficient_arrays(params)
    gap = x[..., 0] - x[..., 1]
    g = gap**-4
    v1, v2 = x[..., 2], x[..., 3]
    out = np.empty(np.broadcast_shapes(x.shape, np.shape(u) + (4,), np.shape(vf) + (4,),
                                       a.shape[:-1] + (4,)))
    out[..., 0] = v1
    out[..., 1] = v2
    out[..., 2] = -a[..., 0] * (v1 - vf) - e[..., 0] * g + alpha[..., 0] * u
    out[..., 3] = -a[..., 1] * (v2 - vf) + e[..., 1] * g + alpha[..., 1] * u
    return out


def scalar_dynamics(params, u: float, *, vf: float = 0.0, w=None):
    """``f(t, x) -> list`` of (6) for ONE plant with the input held, in plain floats.

    The same right-hand side as :func:`dynamics` (tested equal), for integrators
    that call it many times on one state (``solve_ivp`` locating a contact):
    no array overhead per call.

    Parameters
    ----------
    params : Coefficients or mapping
        One plant (see :func:`coefficient_arrays`).
    u : float
        Held field gradient [T/m].
    vf : float, optional
        Held blood velocity [m/s].
    w : array_like, shape (2,), optional
        Held extra accelerations of the robots [m/s^2] (added to v1', v2').

    Returns
    -------
    callable
        ``f(t, x)`` with ``x = [p1, p2, v1, v2]`` [m, m, m/s, m/s], returning
        ``dx/dt`` as a list of 4 floats.
    """
    a, alpha, e = (np.asarray(v, float).reshape(-1)[:2].tolist()
                   for v in coefficient_arrays(params))
    (a1, a2), (al1, al2), (e1, e2) = a, alpha, e
    w1, w2 = (0.0, 0.0) if w is None else (float(w[0]), float(w[1]))
    c1 = a1 * vf + al1 * float(u) + w1
    c2 = a2 * vf + al2 * float(u) + w2

    def f(t, x):
        p1, p2, v1, v2 = x
        g = (p1 - p2) ** -4
        return [v1, v2, -a1 * v1 - e1 * g + c1, -a2 * v2 + e2 * g + c2]

    return f


def state_matrix(params, g, *, jet: bool = False) -> np.ndarray:
    """The A of (8) from ``g = 4 / (p1 - p2)^5`` [1/m^5]: the one source of (8).

    Parameters
    ----------
    params : Coefficients or mapping
        See :func:`coefficient_arrays` (one plant, or a batch broadcasting
        against ``g``).
    g : array_like
        ``4 / gap^5`` at any shape; with ``jet=True`` a jet ``(K+1, ...)`` of it
        (g and its time derivatives), and the result is the jet of A: the
        constant entries (1, -a_i) appear in order 0 only.
    jet : bool, optional
        Whether ``g`` is a jet (leading axis = derivative order).

    Returns
    -------
    numpy.ndarray, shape ``g.shape + (4, 4)``
        A of (8) (entries [1/s] and [1/s^2]), or its jet.
    """
    a, _, e = coefficient_arrays(params)
    g = np.asarray(g, float)
    shape = np.broadcast_shapes(g.shape, (g.shape[:1] if jet else ()) + a.shape[:-1]) \
        if not jet else g.shape
    gb = np.broadcast_to(g, shape)
    jac = np.zeros(shape + (4, 4))
    const = jac[0] if jet else jac
    const[..., 0, 2] = 1.0
    const[..., 1, 3] = 1.0
    const[..., 2, 2] = -a[..., 0]
    const[..., 3, 3] = -a[..., 1]
    jac[..., 2, 0] = e[..., 0] * gb
    jac[..., 2, 1] = -e[..., 0] * gb
    jac[..., 3, 0] = -e[..., 1] * gb
    jac[..., 3, 1] = e[..., 1] * gb
    return jac


def jacobian_state(x, params) -> np.ndarray:
    """Jacobian d(dx/dt)/dx of (6): the A(t) of (8) along x(t).

    Parameters
    ----------
    x : array_like, shape (..., 4)
        States ``[p1, p2, v1, v2]`` [m, m, m/s, m/s].
    params : Coefficients or mapping
        See :func:`coefficient_arrays`.

    Returns
    -------
    numpy.ndarray, shape (..., 4, 4)
        A (SI units: entries [1/s] and [1/s^2]).
    """
    x = np.asarray(x, float)
    a = coefficient_arrays(params)[0]
    gap = x[..., 0] - x[..., 1]
    shape = np.broadcast_shapes(gap.shape, a.shape[:-1])
    return state_matrix(params, 4.0 * np.broadcast_to(gap, shape) ** -5)


def jacobian_input(params) -> np.ndarray:
    """Jacobian d(dx/dt)/d[u, vf] of (6); column 0 is the B of (8).

    Parameters
    ----------
    params : Coefficients or mapping
        See :func:`coefficient_arrays`.

    Returns
    -------
    numpy.ndarray, shape (..., 4, 2)
        Column 0: ``[0, 0, alpha1, alpha2]`` [m/s^2 per T/m]; column 1:
        ``[0, 0, a1, a2]`` [1/s].
    """
    a, alpha, _ = coefficient_arrays(params)
    jac = np.zeros(a.shape[:-1] + (4, 2))
    jac[..., 2, 0] = alpha[..., 0]
    jac[..., 3, 0] = alpha[..., 1]
    jac[..., 2, 1] = a[..., 0]
    jac[..., 3, 1] = a[..., 1]
    return jac


def plant_system(coefficients: Coefficients, *, name: str = "plant") -> control.NonlinearIOSystem:
    """The nonlinear plant (6) as a python-control block.

    Parameters
    ----------
    coefficients : Coefficients
        Nominal coefficients; they become the block's default ``params``
        (``a1 a2 alpha1 alpha2 e1 e2``), which ``input_output_response`` may
        override.
    name : str
        Block name.

    Returns
    -------
    control.NonlinearIOSystem
        States and outputs ``p1 p2 v1 v2``; inputs ``u`` [T/m] and ``vf`` [m/s].
    """
    import control

    def updfcn(t, x, u, params):
        # (6) in plain floats, the operations of dynamics() in its order (called per solver step)
        try:
            a1, a2, al1, al2 = params["a1"], params["a2"], params["alpha1"], params["alpha2"]
            e1, e2 = params["e1"], params["e2"]
        except (KeyError, TypeError):
            return dynamics(t, x, u[0], params, vf=u[1])  # the error message of dynamics()
        p1, p2, v1, v2 = (float(v) for v in x)
        ui, vf = float(u[0]), float(u[1])
        g = (p1 - p2) ** -4
        return np.array([v1, v2, -float(a1) * (v1 - vf) - float(e1) * g + float(al1) * ui,
                         -float(a2) * (v2 - vf) + float(e2) * g + float(al2) * ui])

    def outfcn(t, x, u, params):
        return np.asarray(x, float)

    return control.NonlinearIOSystem(
        updfcn,
        outfcn,
        inputs=list(INPUT_NAMES),
        outputs=list(STATE_NAMES),
        states=list(STATE_NAMES),
        params=coefficients.as_params(),
        name=name,
    )
