"""The model (6) of N robots with the input held: a fast right-hand side, and integration
over held-input pieces that stops exactly where neighbours touch.

Every loop and planner of the toolbox integrates (6) over periods on which
the input ``u``, the blood velocity ``vf`` and an optional extra acceleration
``w`` are constant. :func:`integrate_held` is that integration, written once:
``solve_ivp`` (DOP853) over each piece, with an event on every neighbour gap
``p_i - p_{i+1} - contact_i`` so that a contact is located exactly (to the
solver's tolerance) and the integration stops there. The N-robot planners and
the atlas use it. The kernel locates the contacts of many runs at once with the
same method and tolerances, vectorised over runs
(:func:`lti_microbots.model.contact.locate_contacts`, tested against this one);
:func:`locate_contact` is its one-run form.

:func:`plant_arrays` (:mod:`lti_microbots.model.arrays`) and :func:`locate_contact`
(:mod:`lti_microbots.model.contact`) stay importable from here."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..base.errors import InputError
from .arrays import plant_arrays
from .contact import locate_contact

# plant_arrays (model.arrays) and locate_contact (model.contact) stay importable from here
_REEXPORTED = (plant_arrays, locate_contact)

__all__ = ["plant_arrays", "held_rhs", "HeldRun", "integrate_held", "locate_contact"]


def held_rhs(params, u: float, *, vf: float = 0.0, w=None):
    """``f(t, x) -> list``: (6) for ONE plant of N robots with ``u``, ``vf`` and ``w`` held.

    Plain floats (no array overhead per call), for integrators that call it
    many times on one state; the same equations as
    :func:`lti_microbots.model.row.dynamics` (tested equal), with the robots in
    order (``p_1 > ... > p_N``).

    Parameters
    ----------
    params : Coefficients, RowCoefficients or mapping
        One plant (:func:`plant_arrays`; the first of a batch).
    u : float
        Held field gradient [T/m].
    vf : float, optional
        Held blood velocity [m/s].
    w : array_like (N,), optional
        Held extra acceleration of each robot [m/s^2].

    Returns
    -------
    callable
        ``f(t, x)`` with ``x = [p1..pN, v1..vN]`` [m, m/s]; returns ``dx/dt``
        as a list of 2N floats.
    """
    a, alpha, E = (v[0] for v in plant_arrays(params))
    n = a.size
    wv = np.zeros(n) if w is None else np.asarray(w, float).reshape(n)
    c = (alpha * float(u) + a * float(vf) + wv).tolist()
    a = a.tolist()
    pairs = [(i, j, float(E[i, j]), float(E[j, i])) for i in range(n) for j in range(i + 1, n)
             if E[i, j] != 0.0 or E[j, i] != 0.0]
    rn = range(n)

    def f(t, x):
        acc = [c[i] - a[i] * x[n + i] for i in rn]
        for i, j, eij, eji in pairs:
            g = (x[i] - x[j]) ** -4
            acc[i] -= eij * g
            acc[j] += eji * g
        return [x[n + i] for i in rn] + acc

    return f


@dataclass(frozen=True, eq=False)
class HeldRun:
    """An integration of (6) over held-input pieces (:func:`integrate_held`).

    Attributes
    ----------
    t : numpy.ndarray (K,)
        Times reached: the piece boundaries, and the contact time last when the
        robots touched [s].
    x : numpy.ndarray (K, 2N)
        States at those times [m, m/s].
    contact_time : float or None
        When a neighbour gap reached its contact distance [s], or None.
    contact_pair : int or None
        Which gap touched (``i`` for ``p_{i+1} - p_{i+2}``, 0-based), or None.
    dense : tuple of scipy.integrate.OdeSolution, or None
        With ``dense=True``: each piece's dense output ``t -> x(t)`` (the
        pieces completed), else None.
    """

    t: np.ndarray
    x: np.ndarray
    contact_time: float | None = None
    contact_pair: int | None = None
    dense: tuple | None = None


def integrate_held(params, x0, t_nodes, u, *, vf: float = 0.0, w=None, contact=0.0,
                   rtol: float = 1e-10, atol=None, dense: bool = False) -> HeldRun:
    """Integrate (6) over pieces ``[t_k, t_{k+1})`` with ``u_k`` held; stop at a contact.

    DOP853 with an event on every neighbour gap ``p_i - p_{i+1} - contact_i``
    (terminal): the contact time is located to the solver's tolerance. When
    the ``1/gap^4`` force stops the integrator first (it can, as the gap
    closes fast), that time counts as the contact.

    Parameters
    ----------
    params : Coefficients, RowCoefficients or mapping
        One plant (:func:`plant_arrays`).
    x0 : array_like (2N,)
        State at ``t_nodes[0]`` [m, m/s], robots in order.
    t_nodes : array_like (K+1,)
        Piece boundaries [s], increasing.
    u : array_like (K,)
        The held input of each piece [T/m].
    vf : float, optional
        Blood velocity [m/s].
    w : array_like (K, N) or (N,), optional
        Held extra accelerations per piece [m/s^2].
    contact : float or array_like (N-1,)
        Contact distance of each neighbour gap [m].
    rtol : float, optional
        Relative tolerance of DOP853.
    atol : float or array_like (2N,), optional
        Absolute tolerance (default 1e-14 m on positions, 1e-13 m/s on velocities).
    dense : bool, optional
        Keep each piece's dense output (DOP853's interpolant, of the solver's
        order) in :attr:`HeldRun.dense`.

    Returns
    -------
    HeldRun
        The states at the piece boundaries reached, and the contact if any.

    Raises
    ------
    InputError
        Inconsistent shapes.
    """
    from scipy.integrate import solve_ivp

    x = np.asarray(x0, float).reshape(-1)
    n = x.size // 2
    t_nodes = np.asarray(t_nodes, float).reshape(-1)
    u = np.asarray(u, float).reshape(-1)
    if u.size != t_nodes.size - 1:
        raise InputError("u", f"{u.size} pieces", f"must have len(t_nodes) - 1 = "
                         f"{t_nodes.size - 1} values")
    ws = None if w is None else np.broadcast_to(np.asarray(w, float), (u.size, n))
    cd = np.broadcast_to(np.asarray(contact, float), (n - 1,))
    if atol is None:
        atol = np.concatenate([np.full(n, 1e-14), np.full(n, 1e-13)])
    events = [_gap_event(i, float(cd[i])) for i in range(n - 1)]
    ts, xs, pieces = [t_nodes[0]], [x.copy()], []
    kept = (lambda: tuple(pieces)) if dense else (lambda: None)
    for k in range(u.size):
        gaps = x[: n - 1] - x[1:n] - cd
        if np.any(~(gaps > 0)):
            return HeldRun(np.array(ts), np.array(xs), float(t_nodes[k]),
                           int(np.argmin(gaps)), kept())
        f = held_rhs(params, float(u[k]), vf=vf, w=None if ws is None else ws[k])
        sol = solve_ivp(f, (t_nodes[k], t_nodes[k + 1]), x, method="DOP853", rtol=rtol,
                        atol=atol, events=events, dense_output=dense)
        hit = [(ev[0], i) for i, ev in enumerate(sol.t_events) if ev.size]
        if hit or sol.status == -1 or not np.all(np.isfinite(sol.y[:, -1])):
            tc, pair = min(hit) if hit else (float(sol.t[-1]), None)
            if pair is None:  # stopped by the force: the closest gap is the one touching
                last = sol.y[:, -1]
                pair = int(np.nanargmin(last[: n - 1] - last[1:n] - cd))
            return HeldRun(np.array(ts), np.array(xs), float(tc), pair, kept())
        x = sol.y[:, -1]
        ts.append(t_nodes[k + 1])
        xs.append(x.copy())
        if dense:
            pieces.append(sol.sol)
    return HeldRun(np.array(ts), np.array(xs), dense=kept())


def _gap_event(i: int, contact: float):
    def event(t, x):
        return (x[i] - x[i + 1]) - contact

    event.terminal = True
    return event
