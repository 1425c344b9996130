"""Integrator steps of the plant (6): the core primitives every loop is built from.

* :func:`expm_batch`: matrix exponentials of a batch of small matrices;
* :class:`ETDStepper`: ETDRK4 steps of (6) with the input held (Cox and
  Matthews 2002), for one plant or a batch, on floats or contiguous lanes;
* :func:`saturate`: the actuator limit of Section VI;
* :func:`locate_contact`: the exact time at which the robots touch within a
  period.

These are pure functions of the plant and the held input; the closed loop that
uses them is :func:`lti_microbots.engine.kernel.run_loop` (the engine), the
python-control blocks of :mod:`lti_microbots.blocks.sampled` use them too.
"""

from __future__ import annotations

import numpy as np
from scipy.integrate import solve_ivp

from .plant import coefficient_arrays, scalar_dynamics

__all__ = ["ETDStepper", "expm_batch", "saturate", "locate_contact"]


# ---------------------------------------------------------------------------
# matrix functions


def expm_batch(m: np.ndarray, order: int = 14) -> np.ndarray:
    """Matrix exponentials of a large batch of small matrices (..., n, n).

    Scaling and squaring with a Taylor polynomial, vectorised across the batch
    (scipy's expm loops over the batch in Python, which is slow for 10^4+
    matrices). With the scaled norm <= 1/2, order 14 truncates below 1e-16.

    Parameters
    ----------
    m : numpy.ndarray (..., n, n)
        The matrices (dimensionless, e.g. ``h L``).
    order : int, optional
        Degree of the Taylor polynomial.

    Returns
    -------
    numpy.ndarray (..., n, n)
        ``expm(m)``.
    """
    norm = np.max(np.sum(np.abs(m), axis=-1))  # largest inf-norm over the batch
    squarings = max(0, int(np.ceil(np.log2(max(norm, 1e-300) / 0.5)))) if norm > 0.5 else 0
    a = m / 2.0**squarings
    n = m.shape[-1]
    out = np.broadcast_to(np.eye(n), m.shape).copy()
    term = out.copy()
    for j in range(1, order + 1):
        term = term @ a / j
        out = out + term
    for _ in range(squarings):
        out = out @ out
    return out


def _phi_functions(L: np.ndarray, h: float):
    """e^{hL}, phi_1, phi_2, phi_3 of h L for a batch of n x n matrices L (..., n, n)."""
    n = L.shape[-1]
    m = np.zeros(L.shape[:-2] + (4 * n, 4 * n))
    eye = np.eye(n)
    m[..., :n, :n] = h * L
    m[..., :n, n:2 * n] = eye
    m[..., n:2 * n, 2 * n:3 * n] = eye
    m[..., 2 * n:3 * n, 3 * n:] = eye
    ex = expm_batch(m)
    return (ex[..., :n, :n], ex[..., :n, n:2 * n], ex[..., :n, 2 * n:3 * n],
            ex[..., :n, 3 * n:])


# ---------------------------------------------------------------------------
# the plant stepper


class ETDStepper:
    """ETDRK4 steps of (6) with the input held, for a batch of plants.

    ``x' = L x + N(x, u)`` splits :func:`lti_microbots.model.plant.dynamics` into
    the drag part ``L`` (propagated exactly) and
    ``N = [0, 0, -e1 g + alpha1 u + a1 vf + w1, e2 g + alpha2 u + a2 vf + w2]``,
    ``g = (p1 - p2)^-4`` (``w`` an optional held extra acceleration [m/s^2]);
    a test checks ``L x + N`` against ``dynamics``. ``L`` is block diagonal
    (one ``[[0, 1], [0, -a_i]]`` block per robot) and ``N`` only acts on the
    velocities, so each matrix of the scheme (``e^{hL}``, ``phi_k(hL)``,
    computed once by a vectorised matrix exponential of an augmented matrix)
    reduces to its position-from-velocity and velocity-from-velocity entries:
    a step is a few dozen elementwise operations.

    Parameters
    ----------
    params : Coefficients or mapping
        A plant or a batch of plants (arrays of shape (R, 2)).
    h : float
        Step [s].
    """

    def __init__(self, params, h: float):
        a, alpha, e = coefficient_arrays(params)
        self.a, self.alpha, self.e = (np.atleast_2d(v) for v in (a, alpha, e))
        self.h = float(h)
        L = np.zeros(self.a.shape[:-1] + (4, 4))
        L[..., 0, 2] = 1.0
        L[..., 1, 3] = 1.0
        L[..., 2, 2] = -self.a[..., 0]
        L[..., 3, 3] = -self.a[..., 1]
        E, p1, p2, p3 = _phi_functions(L, self.h)
        E2, q1, _, _ = _phi_functions(L, self.h / 2)
        mats = {"E": E, "E2": E2, "Q": self.h / 2 * q1,
                "F1": self.h * (p1 - 3 * p2 + 4 * p3), "F2": self.h * 2 * (p2 - 2 * p3),
                "F3": self.h * (4 * p3 - p2)}
        self.matrices = mats
        for name, m in mats.items():  # robot i: position i from velocity i, velocity i from itself
            setattr(self, name + "pv", np.stack([m[..., 0, 2], m[..., 1, 3]], -1))
            setattr(self, name + "vv", np.stack([m[..., 2, 2], m[..., 3, 3]], -1))

    @property
    def plants(self) -> int:
        """Number of plants in the batch (1 for a single plant shared by all runs)."""
        return self.a.shape[0]

    def row_params(self, r: int) -> dict:
        """Coefficients of plant ``r`` (plant 0 when the batch holds one plant)."""
        i = r if self.plants > 1 else 0
        return {"a": self.a[i], "alpha": self.alpha[i], "e": self.e[i]}

    def lanes(self, scalar: bool = False) -> dict:
        """The scheme's coefficients as lanes: floats (``scalar``) or contiguous (R,) arrays."""
        out = {}
        for name in ("a", "alpha", "e", "Epv", "Evv", "E2pv", "E2vv", "Qpv", "Qvv", "F1pv",
                     "F1vv", "F2pv", "F2vv", "F3pv", "F3vv"):
            v = getattr(self, name)
            for i in range(2):
                col = v[:, i]
                out[f"{name}{i + 1}"] = (float(col[0]) if scalar
                                         else np.ascontiguousarray(col))
        return out

    def advance_function(self, substeps: int, scalar: bool = False):
        """``advance(p1, p2, v1, v2, c1, c2) -> (p1, p2, v1, v2)``: ``substeps`` ETDRK4 steps.

        ``c_i = alpha_i u + a_i vf + w_i`` is the held part of N. The function
        only uses ``+ - * **``, so it runs on floats and on (R,) arrays alike.
        """
        c = self.lanes(scalar)
        e1, e2 = c["e1"], c["e2"]
        Epv1, Epv2, Evv1, Evv2 = c["Epv1"], c["Epv2"], c["Evv1"], c["Evv2"]
        E2pv1, E2pv2, E2vv1, E2vv2 = c["E2pv1"], c["E2pv2"], c["E2vv1"], c["E2vv2"]
        Qpv1, Qpv2, Qvv1, Qvv2 = c["Qpv1"], c["Qpv2"], c["Qvv1"], c["Qvv2"]
        F1pv1, F1pv2, F1vv1, F1vv2 = c["F1pv1"], c["F1pv2"], c["F1vv1"], c["F1vv2"]
        F2pv1, F2pv2, F2vv1, F2vv2 = c["F2pv1"], c["F2pv2"], c["F2vv1"], c["F2vv2"]
        F3pv1, F3pv2, F3vv1, F3vv2 = c["F3pv1"], c["F3pv2"], c["F3vv1"], c["F3vv2"]
        steps = range(int(substeps))

        def advance(p1, p2, v1, v2, c1, c2):
            for _ in steps:
                g = (p1 - p2) ** -4
                n1, n2 = -e1 * g + c1, e2 * g + c2
                e2p1, e2p2, e2v1, e2v2 = p1 + E2pv1 * v1, p2 + E2pv2 * v2, E2vv1 * v1, E2vv2 * v2
                ap1, ap2 = e2p1 + Qpv1 * n1, e2p2 + Qpv2 * n2
                av1, av2 = e2v1 + Qvv1 * n1, e2v2 + Qvv2 * n2
                g = (ap1 - ap2) ** -4
                na1, na2 = -e1 * g + c1, e2 * g + c2
                bp1, bp2 = e2p1 + Qpv1 * na1, e2p2 + Qpv2 * na2
                g = (bp1 - bp2) ** -4
                nb1, nb2 = -e1 * g + c1, e2 * g + c2
                q1, q2 = 2 * nb1 - n1, 2 * nb2 - n2
                cp1, cp2 = ap1 + E2pv1 * av1 + Qpv1 * q1, ap2 + E2pv2 * av2 + Qpv2 * q2
                g = (cp1 - cp2) ** -4
                nc1, nc2 = -e1 * g + c1, e2 * g + c2
                s1, s2 = na1 + nb1, na2 + nb2
                p1, p2, v1, v2 = (p1 + Epv1 * v1 + F1pv1 * n1 + F2pv1 * s1 + F3pv1 * nc1,
                                  p2 + Epv2 * v2 + F1pv2 * n2 + F2pv2 * s2 + F3pv2 * nc2,
                                  Evv1 * v1 + F1vv1 * n1 + F2vv1 * s1 + F3vv1 * nc1,
                                  Evv2 * v2 + F1vv2 * n2 + F2vv2 * s2 + F3vv2 * nc2)
            return p1, p2, v1, v2

        return advance

    def forcing(self, u, vf=0.0, w=None, scalar: bool = False):
        """``(c1, c2)``, the held part of N for input ``u`` [T/m], ``vf`` [m/s], ``w`` (R, 2)."""
        if scalar:
            a1, a2 = float(self.a[0, 0]), float(self.a[0, 1])
            al1, al2 = float(self.alpha[0, 0]), float(self.alpha[0, 1])
        else:
            a1, a2, al1, al2 = self.a[:, 0], self.a[:, 1], self.alpha[:, 0], self.alpha[:, 1]
        c1, c2 = al1 * u + a1 * vf, al2 * u + a2 * vf
        if w is not None:
            c1, c2 = c1 + w[..., 0], c2 + w[..., 1]
        return c1, c2

    def nonlinear(self, p, u, vf=0.0):
        """Velocity part of N at positions p (R, 2): shape (R, 2)."""
        g = (p[:, 0] - p[:, 1]) ** -4
        out = np.empty_like(p)
        out[:, 0] = -self.e[:, 0] * g + self.alpha[:, 0] * u + self.a[:, 0] * vf
        out[:, 1] = self.e[:, 1] * g + self.alpha[:, 1] * u + self.a[:, 1] * vf
        return out

    def step(self, x, u, vf=0.0):
        """One ETDRK4 step of length h from states x (R, 4) with held inputs u (R,)."""
        c1, c2 = self.forcing(np.asarray(u, float), vf)
        adv = self.__dict__.get("_advance_one")
        if adv is None:  # built once: step() is called every substep by the filters
            adv = self._advance_one = self.advance_function(1)
        x = np.asarray(x, float)
        out = adv(x[:, 0], x[:, 1], x[:, 2], x[:, 3], c1, c2)
        return np.stack(out, -1)


# ---------------------------------------------------------------------------
# pieces of the loop


def saturate(u, u_max):
    """The actuator limit of Section VI: ``u / max(1, |u| / u_max)``.

    Parameters
    ----------
    u : float or numpy.ndarray
        Commanded input(s) ``u_cmd`` [T/m] (a float keeps the float fast path).
    u_max : float or None
        Limit [T/m]; None: no limit.

    Returns
    -------
    u_applied : float or numpy.ndarray
        The applied input(s) [T/m].
    saturated : bool or numpy.ndarray of bool
        Whether the limit was active.

    Examples
    --------
    >>> from lti_microbots.model.stepping import saturate
    >>> saturate(0.5, 0.2)
    (0.2, True)
    """
    if u_max is None:
        return u, (False if isinstance(u, float) else np.zeros(np.shape(u), bool))
    if isinstance(u, float):
        scale = max(1.0, abs(u) / u_max)
        return u / scale, scale > 1.0
    scale = np.maximum(1.0, np.abs(u) / u_max)
    return u / scale, scale > 1.0


def locate_contact(params, x_start, u, t_start, h, contact, vf=0.0, w=None) -> float | None:
    """Exact time in [t_start, t_start + h] at which p1 - p2 reaches ``contact``.

    An event of ``solve_ivp`` (DOP853, rtol 1e-10) on (6) with the held
    input ``u``, blood velocity ``vf`` and extra acceleration ``w``.

    Parameters
    ----------
    params : Coefficients or mapping
        One plant (:func:`lti_microbots.model.plant.coefficient_arrays`).
    x_start : array_like (4,)
        State at ``t_start`` [m, m, m/s, m/s].
    u : float
        Held input [T/m].
    t_start : float
        Start of the period [s].
    h : float
        Length of the period [s].
    contact : float
        Contact gap [m].
    vf : float, optional
        Blood velocity [m/s].
    w : array_like (2,), optional
        Held extra acceleration per robot [m/s^2].

    Returns
    -------
    float or None
        The contact time [s] (``t_start`` when already touching), or None
        when the robots do not touch within the period.
    """
    x_start = np.asarray(x_start, float)
    if not x_start[0] - x_start[1] > contact:  # already touching at the start of the period
        return float(t_start)
    rhs = scalar_dynamics(params, u, vf=vf, w=w)

    def event(t, x):
        return (x[0] - x[1]) - contact

    event.terminal = True
    sol = solve_ivp(rhs, (t_start, t_start + h), x_start, method="DOP853",
                    rtol=1e-10, atol=1e-14, events=event)
    if sol.t_events[0].size:
        return float(sol.t_events[0][0])
    if sol.status == -1:  # the 1/gap^4 force stopped the integrator: the robots meet there
        return float(sol.t[-1])
    return None
