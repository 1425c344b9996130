"""Exact contact location for a batch of runs: DOP853 over one held-input period, all runs at once.

When a run of the kernel stops in the period ``[t_k, t_k + Ts)`` because a
neighbour gap fell to its contact distance, the contact time is the first
``t`` at which ``p_i(t) - p_{i+1}(t) = contact_i`` for the model (6)
integrated from the state at ``t_k`` with the input held. A Monte Carlo
study stops hundreds of runs so; :func:`locate_contacts` locates them all in
one call.

The integrator is DOP853 exactly as ``solve_ivp(method="DOP853")`` runs it:
scipy's tableau (:mod:`scipy.integrate._ivp.dop853_coefficients`), the same
initial step (Hairer, Norsett and Wanner, II.4), error norm, step-size control
(safety 0.9, factors 0.2 to 10), smallest step (10 ulp of ``t``) and
tolerances (rtol 1e-10; atol 1e-14 m on positions and 1e-13 m/s on
velocities, those of :func:`~lti_microbots.model.held.integrate_held`). Every
run takes its own steps. The contact lies in the first accepted step after
which a gap is at or below its contact distance; it is the root, in that
step, of ``min_i (p_i - p_{i+1} - contact_i)`` along one DOP853 step of
length ``s`` from the step's start (a function of ``s`` that is the accepted
step at its end), found by the Illinois method to ``4 eps (1 + t)`` seconds.
``solve_ivp`` finds the same root on its interpolant instead (to 1e-12 s
here, tested).

A run's contact time does not depend on the batch it is located in: every
operation is elementwise over runs (or a sum over one run's components in a
fixed order), and the powers of the step-size control are taken on Python
floats, one run at a time. So the kernel gives a run the same contact time
alone, in a batch and after the compiled loop, to the last bit (tested).

If the step size falls below its smallest value before a contact (the
``1/gap^4`` pull of a zero contact distance), the run's contact is the last
time reached, as :func:`~lti_microbots.model.held.integrate_held` counts it.
A trial state that is not finite is a rejected step.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..base.errors import InputError
from .arrays import plant_arrays

__all__ = ["ContactTimes", "locate_contacts", "locate_contact"]

_SAFETY, _MIN_FACTOR, _MAX_FACTOR = 0.9, 0.2, 10.0  # scipy.integrate._ivp.rk
_EXPONENT = -1.0 / 8.0  # DOP853: error estimator of order 7
_EPS = float(np.finfo(float).eps)
_ROOT_ITERATIONS = 100


_TABLEAU = {}


def _tableau():
    """DOP853's stages: for each stage the nonzero ``(j, A[s, j])``; B, E3, E5 likewise
    (read from scipy once, on first use: importing this module imports no scipy)."""
    if not _TABLEAU:
        from scipy.integrate._ivp import dop853_coefficients as d

        def nonzero(row):
            return tuple((j, float(v)) for j, v in enumerate(row) if v != 0.0)

        _TABLEAU.update(stages=tuple(nonzero(d.A[s, :s]) for s in range(1, d.N_STAGES)),
                        B=nonzero(d.B), E3=nonzero(d.E3), E5=nonzero(d.E5))
    return _TABLEAU


@dataclass(frozen=True, eq=False)
class ContactTimes:
    """Where and when each run of a batch touches (:func:`locate_contacts`).

    A run already at or below contact at ``t_start`` touches at ``t_start``; a
    run whose step size collapsed first (the pull of a zero contact distance)
    touches at the last time its integration reached. The gap that touched is
    the one at its least margin at that time.

    Attributes
    ----------
    time : numpy.ndarray (R,)
        Contact time of each run [s]; NaN where the run does not touch in the period.
    pair : numpy.ndarray (R,) of int
        The gap that touched (``i`` for ``p_{i+1} - p_{i+2}``, 0-based); -1 where none.
    """

    time: np.ndarray
    pair: np.ndarray


class _Plants:
    """The held plants of the runs being integrated, component-major: arrays (n, m)."""

    def __init__(self, c, a, E, pairs, contact):
        self.c, self.a, self.E, self.pairs, self.contact = c, a, E, pairs, contact
        self.n = c.shape[0]

    def take(self, idx) -> _Plants:
        return _Plants(self.c[:, idx], self.a[:, idx], self.E[:, :, idx], self.pairs,
                       self.contact[:, idx])

    def rhs(self, x):
        """(6) with the input held: ``x`` (2n, m) -> ``dx/dt`` (2n, m)."""
        n = self.n
        out = np.empty_like(x)
        out[:n] = x[n:]
        out[n:] = self.c - self.a * x[n:]
        for i, j in self.pairs:
            d = x[i] - x[j]
            d2 = d * d
            g = 1.0 / (d2 * d2)
            out[n + i] -= self.E[i, j] * g
            out[n + j] += self.E[j, i] * g
        return out

    def margin(self, x):
        """``min_i (p_i - p_{i+1} - contact_i)`` (m,) and the gap attaining it."""
        g = x[: self.n - 1] - x[1:self.n] - self.contact
        return g.min(axis=0), g.argmin(axis=0)


def _combine(K, coefficients):
    """``sum_j coefficients_j K[j]`` in a fixed order (elementwise: no run depends on another)."""
    (j0, b0), *rest = coefficients
    acc = K[j0] * b0
    for j, b in rest:
        acc = acc + K[j] * b
    return acc


def _step(plants, y, f, h):
    """One DOP853 step of length ``h`` (m,) from ``y`` with ``f = rhs(y)``: y_new, f_new, K."""
    tab = _tableau()
    K = [f]
    for row in tab["stages"]:
        K.append(plants.rhs(y + _combine(K, row) * h))
    y_new = y + h * _combine(K, tab["B"])
    f_new = plants.rhs(y_new)
    K.append(f_new)
    return y_new, f_new, K


def _powers(values: np.ndarray, exponent: float) -> np.ndarray:
    """``values ** exponent`` run by run in Python floats (the same bits in any batch)."""
    return np.array([math.pow(v, exponent) if v > 0.0 and math.isfinite(v) else math.nan
                     for v in values.tolist()])


def _sum_squares(z):
    acc = z[0] * z[0]
    for row in z[1:]:
        acc = acc + row * row
    return acc


def _error_norm(K, h, scale):
    """scipy's DOP853 error norm (its 5th- and 3rd-order estimates), run by run."""
    tab = _tableau()
    n5 = _sum_squares(_combine(K, tab["E5"]) / scale)
    n3 = _sum_squares(_combine(K, tab["E3"]) / scale)
    denom = n5 + 0.01 * n3
    with np.errstate(invalid="ignore", divide="ignore"):
        err = np.abs(h) * n5 / np.sqrt(denom * scale.shape[0])
    return np.where((n5 == 0.0) & (n3 == 0.0), 0.0, err)


def _initial_step(plants, y, f, interval, rtol, atol):
    """scipy's ``select_initial_step`` for DOP853 (no largest step), run by run."""
    width = y.shape[0] ** 0.5
    scale = atol[:, None] + np.abs(y) * rtol
    d0 = np.sqrt(_sum_squares(y / scale)) / width
    d1 = np.sqrt(_sum_squares(f / scale)) / width
    with np.errstate(divide="ignore", invalid="ignore"):
        h0 = np.where((d0 < 1e-5) | (d1 < 1e-5), 1e-6, 0.01 * d0 / d1)
    h0 = np.where(interval < h0, interval, h0)
    f1 = plants.rhs(y + h0 * f)
    d2 = np.sqrt(_sum_squares((f1 - f) / scale)) / width / h0
    flat = (d1 <= 1e-15) & (d2 <= 1e-15)
    big = np.where(d2 > d1, d2, d1)
    with np.errstate(divide="ignore"):
        h1 = np.where(flat, np.maximum(1e-6, h0 * 1e-3), _powers(0.01 / big, 1.0 / 8.0))
    return np.minimum(np.minimum(100.0 * h0, h1), interval)


def _integrate(plants, t, y, t_bound, rtol, atol):
    """DOP853 from ``(t, y)`` to ``t_bound`` for every run, stopping at the first step that
    ends at or below contact. Returns the runs' fates and, for those that touched, their
    last step's start ``(t, y, f)`` and length."""
    R = t.size
    f = plants.rhs(y)
    h_abs = _initial_step(plants, y, f, t_bound - t, rtol, atol)
    fresh, rejected = np.ones(R, bool), np.zeros(R, bool)
    touched = np.zeros(R, bool)
    stuck = np.zeros(R, bool)  # the step size fell below its smallest value
    step = np.zeros(R)
    act = np.arange(R)
    while act.size:
        ta, ha, pl = t[act], h_abs[act], plants.take(act)
        min_step = 10.0 * np.abs(np.nextafter(ta, np.inf) - ta)
        ha = np.where(fresh[act] & (ha < min_step), min_step, ha)
        fail = ~fresh[act] & (ha < min_step)
        stuck[act[fail]] = True
        go = ~fail
        act, ta, ha, pl = act[go], ta[go], ha[go], pl.take(go)
        if not act.size:
            break
        t_new = np.minimum(ta + ha, t_bound[act])
        h = t_new - ta
        ya = y[:, act]
        y_new, f_new, K = _step(pl, ya, f[:, act], h)
        scale = atol[:, None] + np.maximum(np.abs(ya), np.abs(y_new)) * rtol
        err = _error_norm(K, h, scale)
        err = np.where(np.all(np.isfinite(y_new), axis=0), err, np.nan)
        ok = err < 1.0
        grow = np.where(err == 0.0, _MAX_FACTOR,
                        np.minimum(_MAX_FACTOR, _SAFETY * _powers(np.where(ok, err, 1.0),
                                                                 _EXPONENT)))
        grow = np.where(rejected[act], np.minimum(1.0, grow), grow)
        shrink = _SAFETY * _powers(np.where(ok, 1.0, err), _EXPONENT)
        shrink = np.where(shrink > _MIN_FACTOR, shrink, _MIN_FACTOR)  # NaN -> 0.2, as max()
        h_abs[act] = h * np.where(ok, grow, shrink)
        rejected[act] = ~ok
        fresh[act] = ok
        acc = act[ok]
        step[acc] = h[ok]
        hit = pl.take(ok).margin(y_new[:, ok])[0] <= 0.0
        touched[acc[hit]] = True
        keep = ~hit
        done = hit | (t_new[ok] >= t_bound[acc])
        # the runs that touched keep their last step's start (t, y, f) for the root
        moved = acc[keep]
        t[moved], y[:, moved], f[:, moved] = t_new[ok][keep], y_new[:, ok][:, keep], \
            f_new[:, ok][:, keep]
        act = np.concatenate([act[~ok], acc[~done]])
        act.sort()
    return touched, stuck, f, step


def _root(plants, t, y, f, H):
    """Illinois on ``s`` in (0, H]: the margin along one DOP853 step of length ``s``."""
    a, b = np.zeros(t.size), H.copy()
    fa = plants.margin(y)[0]
    fb = plants.margin(_step(plants, y, f, H)[0])[0]
    side = np.zeros(t.size, int)
    act = np.flatnonzero(fb != 0.0)
    for _ in range(_ROOT_ITERATIONS):
        tol = 4 * _EPS * (1.0 + np.abs(t[act] + b[act]))
        act = act[b[act] - a[act] > tol]
        if not act.size:
            break
        A, B, FA, FB = a[act], b[act], fa[act], fb[act]
        c = (A * FB - B * FA) / (FB - FA)
        c = np.where((c > A) & (c < B), c, 0.5 * (A + B))
        sub = plants.take(act)
        fc = sub.margin(_step(sub, y[:, act], f[:, act], c)[0])[0]
        up = fc > 0.0
        a[act], fa[act] = np.where(up, c, A), np.where(up, fc, FA)
        b[act], fb[act] = np.where(up, B, c), np.where(up, FB, fc)
        s = side[act]
        fb[act] = np.where(up & (s == 1), 0.5 * fb[act], fb[act])
        fa[act] = np.where(~up & (s == -1), 0.5 * fa[act], fa[act])
        side[act] = np.where(up, 1, -1)
        act = act[fc != 0.0]
    return np.minimum(t + b, t + H)


def locate_contacts(params, x_start, u, t_start, h, contact, vf=0.0, w=None, *,
                    rtol: float = 1e-10, atol=None) -> ContactTimes:
    """When each run of a batch touches in its period ``[t_start, t_start + h]``, input held.

    Parameters
    ----------
    params : Coefficients, RowCoefficients or mapping
        The plants (:func:`~lti_microbots.model.held.plant_arrays`): one for all
        runs, or one per run.
    x_start : array_like (R, 2N)
        State of each run at ``t_start`` [m, m/s], robots in order.
    u : float or array_like (R,)
        Held input of each run [T/m].
    t_start : float or array_like (R,)
        Start of each run's period [s].
    h : float or array_like (R,)
        Length of the period [s], > 0.
    contact : float or array_like (N-1,) or (R, N-1)
        Contact distance of each neighbour gap [m].
    vf : float or array_like (R,), optional
        Held blood velocity [m/s].
    w : array_like (R, N), optional
        Held extra acceleration of each robot [m/s^2].
    rtol : float, optional
        Relative tolerance of DOP853.
    atol : float or array_like (2N,), optional
        Absolute tolerance (default 1e-14 m on positions, 1e-13 m/s on velocities).

    Returns
    -------
    ContactTimes
        The contact time of each run (``t_start`` when it already touches; NaN
        when it does not touch within its period) and the gap that touched.

    Raises
    ------
    InputError
        Inconsistent shapes, a period that is not > 0, or a state or input that
        is not finite.
    """
    x = np.atleast_2d(np.asarray(x_start, float))
    R, n2 = x.shape
    n = n2 // 2
    a, alpha, E = plant_arrays(params)
    if a.shape[-1] != n or a.shape[0] not in (1, R):
        raise InputError("params", f"{a.shape[0]} plants of {a.shape[-1]} robots",
                         f"must be 1 or {R} plants of N = {n} robots (x_start {x.shape})")
    u, t0, hh, vf = (np.broadcast_to(np.asarray(v, float), (R,)) for v in (u, t_start, h, vf))
    wv = np.zeros((R, n)) if w is None else np.broadcast_to(np.asarray(w, float), (R, n))
    cd = np.broadcast_to(np.asarray(contact, float), (R, n - 1))
    for key, v in (("x_start", x), ("u", u), ("t_start", t0), ("vf", vf), ("w", wv)):
        if not np.all(np.isfinite(v)):
            raise InputError(key, "not finite", "must be finite to locate a contact")
    if not np.all(hh > 0) or not np.all(np.isfinite(hh)):
        raise InputError("h", hh.tolist(), "must be finite and > 0", "s")
    tol = (np.concatenate([np.full(n, 1e-14), np.full(n, 1e-13)]) if atol is None
           else np.broadcast_to(np.asarray(atol, float), (n2,)))
    a, alpha, E = (np.broadcast_to(v, (R,) + v.shape[1:]) for v in (a, alpha, E))
    pairs = tuple((i, j) for i in range(n) for j in range(i + 1, n)
                  if np.any(E[:, i, j]) or np.any(E[:, j, i]))
    c = alpha * u[:, None] + a * vf[:, None] + wv
    plants = _Plants(np.ascontiguousarray(c.T), np.ascontiguousarray(a.T),
                     np.ascontiguousarray(np.moveaxis(E, 0, -1)), pairs,
                     np.ascontiguousarray(cd.T))
    y = np.ascontiguousarray(x.T)
    time, pair = np.full(R, np.nan), np.full(R, -1)
    margin0, pair0 = plants.margin(y)
    now = ~(margin0 > 0.0)
    time[now], pair[now] = t0[now], pair0[now]
    rest = np.flatnonzero(~now)
    if rest.size:
        sub = plants.take(rest)
        t, ys = t0[rest].copy(), y[:, rest].copy()
        touched, stuck, f, step = _integrate(sub, t, ys, t0[rest] + hh[rest], rtol, tol)
        time[rest[stuck]] = t[stuck]
        pair[rest[stuck]] = sub.take(stuck).margin(ys[:, stuck])[1]
        if touched.any():
            hit = sub.take(touched)
            tc = _root(hit, t[touched], ys[:, touched], f[:, touched], step[touched])
            time[rest[touched]] = tc
            pair[rest[touched]] = _touching_pair(hit, ys[:, touched], f[:, touched],
                                                 tc - t[touched])
    return ContactTimes(time, pair)


def _touching_pair(plants, y, f, s):
    """The gap at its least margin at the contact (the one that touched)."""
    return plants.margin(_step(plants, y, f, np.where(s > 0.0, s, 0.0))[0])[1]


def locate_contact(params, x_start, u, t_start, h, contact, vf=0.0, w=None) -> float | None:
    """Exact time in [t_start, t_start + h] at which a neighbour gap reaches ``contact``.

    One run of :func:`locate_contacts` (DOP853, rtol 1e-10), the kernel's contact
    location.

    Parameters
    ----------
    params : Coefficients, RowCoefficients or mapping
        One plant (:func:`~lti_microbots.model.arrays.plant_arrays`).
    x_start : array_like (2N,)
        State at ``t_start`` [m, m/s].
    u : float
        Held input [T/m].
    t_start : float
        Start of the period [s].
    h : float
        Length of the period [s].
    contact : float or array_like (N-1,)
        Contact gap of each neighbour pair [m].
    vf : float, optional
        Blood velocity [m/s].
    w : array_like (N,), optional
        Held extra acceleration per robot [m/s^2].

    Returns
    -------
    float or None
        The contact time [s] (``t_start`` when already touching), or None
        when the robots do not touch within the period.
    """
    found = locate_contacts(params, np.asarray(x_start, float)[None], u, t_start, h, contact,
                            vf, None if w is None else np.asarray(w, float)[None])
    tc = float(found.time[0])
    return None if np.isnan(tc) else tc
