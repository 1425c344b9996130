"""ETDRK4 steps of (6) for N robots with the input held, and the actuator limit.

* :class:`ETDStepper`: exponential Runge-Kutta steps (ETDRK4, Cox and
  Matthews 2002) of the model of N robots in a row, for one plant or a batch,
  on plain floats (one run) or on contiguous ``(R,)`` arrays (a batch of
  runs): the same code on both;
* :func:`saturate`: the actuator limit of Section VI.

The exact contact location is :mod:`lti_microbots.model.contact`
(:func:`locate_contact` is re-exported here), the held-input integration by
``solve_ivp`` :mod:`lti_microbots.model.held`. The closed loop that uses these steps is
:func:`lti_microbots.engine.kernel.run_loop`.
"""

from __future__ import annotations

import functools

import numpy as np

from ..base.errors import InputError
from ..numerics.expm import expm_batch, phi_functions
from .arrays import plant_arrays
from .contact import locate_contact

__all__ = ["ETDStepper", "FEW_RUNS", "saturate"]

#: Up to this many runs, array lanes are stepped run by run on float lanes
#: (:meth:`ETDStepper.advance_runs`): numpy's cost per operation outweighs
#: the arrays' gain below it.
FEW_RUNS = 16

# expm_batch (numerics.expm) and locate_contact (model.contact) stay importable from here
_REEXPORTED = (expm_batch, locate_contact)

#: The scheme's matrices, each reduced to a robot's position-from-velocity (pv) and
#: velocity-from-velocity (vv) entries (the linear part is one 2 x 2 block per robot).
_MATRICES = ("E", "E2", "Q", "F1", "F2", "F3")
#: Their entries in one order: ``Epv, Evv, E2pv, E2vv, ..., F3pv, F3vv``.
_ENTRIES = tuple(m + c for m in _MATRICES for c in ("pv", "vv"))


class ETDStepper:
    """ETDRK4 steps of (6) with the input held, for N robots and a batch of plants.

    ``x' = L x + N(x, u)`` splits the model into the drag part ``L`` (one
    block ``[[0, 1], [0, -a_i]]`` per robot, propagated exactly) and
    ``N_i = c_i - sum_{j != i} sign(p_i - p_j) e_ij / (p_i - p_j)^4`` on the
    velocities, with the held ``c_i = alpha_i u + a_i vf + w_i``. Each matrix
    of the scheme (``e^{hL}``, ``phi_k(hL)``: one batched exponential of an
    augmented matrix) reduces to two numbers per robot, so a step is a few
    dozen elementwise operations per robot and neighbour pair. A test checks
    ``L x + N`` against :func:`lti_microbots.model.row.dynamics`, and the
    steps against ``solve_ivp``.

    Parameters
    ----------
    params : Coefficients, RowCoefficients or mapping
        A plant or a batch of plants (:func:`lti_microbots.model.arrays.plant_arrays`).
    h : float
        Step [s].

    Attributes
    ----------
    a, alpha : numpy.ndarray (P, N)
        Drag [1/s] and magnetic sensitivity [m/s^2 per T/m] of each plant.
    e : numpy.ndarray (P, N, N)
        Interaction coefficients e_ij [m^5/s^2].
    h : float
        Step [s].
    pairs : tuple of (int, int)
        The robot pairs ``(i, j)``, ``i < j``, that interact in some plant.
    """

    def __init__(self, params, h: float):
        a, alpha, e = plant_arrays(params)
        self.a, self.alpha, self.e = (np.ascontiguousarray(v) for v in (a, alpha, e))
        self.h = float(h)
        if not (np.isfinite(self.h) and self.h > 0):
            raise InputError("h", h, "must be finite and > 0", "s")
        n = self.a.shape[1]
        self.pairs = tuple((i, j) for i in range(n) for j in range(i + 1, n)
                           if np.any(self.e[:, i, j]) or np.any(self.e[:, j, i]))
        L = np.zeros(self.a.shape + (2, 2))  # one 2 x 2 block per plant and robot
        L[..., 0, 1] = 1.0
        L[..., 1, 1] = -self.a
        E, p1, p2, p3 = phi_functions(L, self.h)
        E2, q1, _, _ = phi_functions(L, self.h / 2)
        mats = {"E": E, "E2": E2, "Q": self.h / 2 * q1,
                "F1": self.h * (p1 - 3 * p2 + 4 * p3), "F2": self.h * 2 * (p2 - 2 * p3),
                "F3": self.h * (4 * p3 - p2)}
        self.matrices = mats
        for name, m in mats.items():  # (P, N): robot i's position from its velocity, ...
            setattr(self, name + "pv", np.ascontiguousarray(m[..., 0, 1]))
            setattr(self, name + "vv", np.ascontiguousarray(m[..., 1, 1]))

    @property
    def plants(self) -> int:
        """Number of plants in the batch (1 for a single plant shared by all runs)."""
        return self.a.shape[0]

    @property
    def n_robots(self) -> int:
        """Number of robots N."""
        return self.a.shape[1]

    def row_params(self, r: int) -> dict:
        """Coefficients of plant ``r`` (plant 0 when the batch holds one plant)."""
        i = r if self.plants > 1 else 0
        return {"a": self.a[i], "alpha": self.alpha[i], "e_matrix": self.e[i]}

    def _lane(self, values: np.ndarray, scalar: bool):
        """Column ``values`` (P,) as a float (scalar lanes) or a contiguous array."""
        return float(values[0]) if scalar else np.ascontiguousarray(values)

    def scheme_entries(self) -> np.ndarray:
        """The scheme's entries as one array (12, P, N), in the order ``Epv, Evv, E2pv, E2vv,
        Qpv, Qvv, F1pv, F1vv, F2pv, F2vv, F3pv, F3vv`` (the compiled loop's ``mats``)."""
        return np.stack([getattr(self, name) for name in _ENTRIES])

    def advance_function(self, substeps: int, scalar: bool = False):
        """``advance(x, c) -> x``: ``substeps`` ETDRK4 steps of length ``h``.

        ``x`` is a sequence of 2N lanes ``(p1..pN, v1..vN)`` and ``c`` of N
        lanes ``c_i = alpha_i u + a_i vf + w_i`` (:meth:`forcing`), each lane a
        float (``scalar``, one plant) or an array (R,). The function uses only
        ``+ - * **`` on lanes, so it runs on floats and arrays alike (the
        robots in order, ``p_i > p_j`` for ``i < j``). Its body is the scheme
        unrolled for this N and these pairs (:func:`_advance_source`, written
        once for every N), so a float step costs no Python loop.
        """
        n = self.n_robots
        lanes = {}
        for name in _ENTRIES:
            m = getattr(self, name)
            for i in range(n):
                lanes[f"{name}{i}"] = self._lane(m[:, i], scalar)
        for i, j in self.pairs:
            lanes[f"e{i}_{j}"] = self._lane(self.e[:, i, j], scalar)
            lanes[f"e{j}_{i}"] = self._lane(self.e[:, j, i], scalar)
        return _advance_factory(n, self.pairs)(lanes, range(int(substeps)))

    def advance_runs(self, substeps: int, runs: int):
        """``advance(x, c) -> x`` on array lanes of ``runs`` runs, each run on float lanes.

        The same numbers as :meth:`advance_function` on arrays, bit for bit
        (the scheme is ``+ - * /`` only, rounded alike on floats and arrays),
        with numpy's per-operation cost replaced by the float step's: for a
        few runs (``runs <=`` :data:`FEW_RUNS`) it is several times faster.
        A run whose step divides by zero (robots on top of each other) gets
        ``nan`` lanes, as arrays give a non-finite state there.

        Parameters
        ----------
        substeps : int
            ETDRK4 steps of length ``h`` per call.
        runs : int
            R, the length of the lanes; the batch holds one plant or ``R``.

        Returns
        -------
        callable
            ``advance(x, c)``: ``x`` 2N arrays (R,), ``c`` N arrays (R,) or floats.
        """
        if self.plants not in (1, runs):
            raise InputError("runs", runs, f"must be the number of plants ({self.plants}) "
                             "when the batch holds more than one")
        n, steps = self.n_robots, range(int(substeps))
        factory = _advance_factory(n, self.pairs)
        per_plant = []
        for r in range(self.plants):
            lanes = {f"{name}{i}": float(getattr(self, name)[r, i])
                     for name in _ENTRIES for i in range(n)}
            for i, j in self.pairs:
                lanes[f"e{i}_{j}"], lanes[f"e{j}_{i}"] = float(self.e[r, i, j]), float(
                    self.e[r, j, i])
            per_plant.append(factory(lanes, steps))
        per_run = per_plant * runs if self.plants == 1 else per_plant
        failed = (float("nan"),) * (2 * n)

        def advance(x, c):
            xs = [v.tolist() for v in x]
            cs = [ci.tolist() if isinstance(ci, np.ndarray) else [float(ci)] * runs for ci in c]
            rows = []
            for r, step in enumerate(per_run):
                try:
                    rows.append(step([v[r] for v in xs], [ci[r] for ci in cs]))
                except ZeroDivisionError:
                    rows.append(failed)
            return tuple(np.array(col) for col in zip(*rows, strict=True))

        return advance

    def forcing(self, u, vf=0.0, w=None, scalar: bool = False) -> tuple:
        """The held part ``c_i = alpha_i u + a_i vf + w_i`` of N, as N lanes.

        Parameters
        ----------
        u : float or numpy.ndarray (R,)
            Held input(s) [T/m].
        vf : float or numpy.ndarray (R,), optional
            Blood velocity [m/s].
        w : numpy.ndarray (N, R) or (N,), optional
            Held extra accelerations [m/s^2] (robot first).
        scalar : bool, optional
            Float lanes (one plant, one run).

        Returns
        -------
        tuple of N floats or arrays
            ``c_1 .. c_N`` [m/s^2].
        """
        lanes = self.__dict__.get("_forcing_lanes")
        if lanes is None:  # (a_i, alpha_i) per robot, as floats and as arrays, built once
            lanes = self._forcing_lanes = {
                flag: [(self._lane(self.a[:, i], flag), self._lane(self.alpha[:, i], flag))
                       for i in range(self.n_robots)] for flag in (True, False)}
        if w is None:
            return tuple(al * u + a * vf for a, al in lanes[scalar])
        return tuple(al * u + a * vf + wi for (a, al), wi in zip(lanes[scalar], w, strict=True))

    def nonlinear(self, p, u, vf=0.0):
        """Velocity part of N at positions ``p`` (R, N): shape (R, N) [m/s^2]."""
        p = np.asarray(p, float)
        c = self.forcing(np.asarray(u, float), vf)
        out = np.empty(np.broadcast_shapes(p.shape, (self.plants, self.n_robots)))
        for i in range(self.n_robots):
            out[:, i] = c[i]
        for i, j in self.pairs:
            g = (p[:, i] - p[:, j]) ** -4
            out[:, i] -= self.e[:, i, j] * g
            out[:, j] += self.e[:, j, i] * g
        return out

    def step(self, x, u, vf=0.0):
        """One ETDRK4 step of length ``h`` from states x (R, 2N) with held inputs u (R,)."""
        adv = self.__dict__.get("_advance_one")
        if adv is None:  # built once: step() is called every substep by the filters
            adv = self._advance_one = self.advance_function(1)
        x = np.asarray(x, float)
        out = adv(tuple(x.T), self.forcing(np.asarray(u, float), vf))
        return np.stack(out, -1)


def _accel_lines(n: int, pairs, p: str, out: str) -> list[str]:
    """Source lines of ``out_i = c_i - sum_j sign(p_i - p_j) e_ij / (p_i - p_j)^4``.

    ``(p_i - p_j)^-4`` is ``1 / ((d d)(d d))``: basic operations only, which are
    rounded alike on Python floats, numpy arrays and compiled code (``pow`` is
    not: numpy's vectorised one differs from the C library's by an ulp), so one
    run's numbers are the same to the last bit on every lane kind and in any
    batch (:mod:`lti_microbots.engine.compiled` writes the same operations).
    """
    lines = [f"{out}{i} = c{i}" for i in range(n)]
    for i, j in pairs:
        lines += [f"g = {p}{i} - {p}{j}", "g = g * g", "g = 1.0 / (g * g)",
                  f"{out}{i} = {out}{i} - e{i}_{j} * g",
                  f"{out}{j} = {out}{j} + e{j}_{i} * g"]
    return lines


def _advance_source(n: int, pairs) -> str:
    """The ETDRK4 substeps for N robots, unrolled: the source of a closure factory.

    One stage of the scheme per block below, each written once for every robot
    ``i`` (``p``: positions, ``v``: velocities, ``c``: the held forcing).
    """
    R = range(n)
    names = sorted({f"{m}{i}" for m in ("Epv", "Evv", "E2pv", "E2vv", "Qpv", "Qvv", "F1pv",
                                         "F1vv", "F2pv", "F2vv", "F3pv", "F3vv") for i in R}
                   | {f"e{i}_{j}" for i, j in pairs} | {f"e{j}_{i}" for i, j in pairs})
    body = [f"{nm} = K[{nm!r}]" for nm in names]
    state = ", ".join([f"p{i}" for i in R] + [f"v{i}" for i in R])
    step = (_accel_lines(n, pairs, "p", "n")
            + [f"e2p{i} = p{i} + E2pv{i} * v{i}" for i in R]
            + [f"ap{i} = e2p{i} + Qpv{i} * n{i}" for i in R]
            + [f"av{i} = E2vv{i} * v{i} + Qvv{i} * n{i}" for i in R]
            + _accel_lines(n, pairs, "ap", "na")
            + [f"bp{i} = e2p{i} + Qpv{i} * na{i}" for i in R]
            + _accel_lines(n, pairs, "bp", "nb")
            + [f"cp{i} = ap{i} + E2pv{i} * av{i} + Qpv{i} * (2 * nb{i} - n{i})" for i in R]
            + _accel_lines(n, pairs, "cp", "nc")
            + [f"s{i} = na{i} + nb{i}" for i in R]
            + [f"{state} = ("
               + ", ".join([f"p{i} + Epv{i} * v{i} + F1pv{i} * n{i} + F2pv{i} * s{i} "
                            f"+ F3pv{i} * nc{i}" for i in R]
                           + [f"Evv{i} * v{i} + F1vv{i} * n{i} + F2vv{i} * s{i} "
                              f"+ F3vv{i} * nc{i}" for i in R]) + ")"])
    lines = (["def factory(K, steps):"] + ["    " + b for b in body]
             + ["    def advance(x, c):", f"        {state}, = x",
                f"        {', '.join(f'c{i}' for i in R)}, = c",
                "        for _ in steps:"] + ["            " + s for s in step]
             + [f"        return ({state},)", "    return advance"])
    return "\n".join(lines) + "\n"


@functools.lru_cache(maxsize=64)
def _advance_factory(n: int, pairs: tuple):
    """The compiled closure factory of :func:`_advance_source` (our own template: only N and
    the robot pairs enter it, never anything from a scenario)."""
    namespace: dict = {}
    exec(compile(_advance_source(n, pairs), f"<ETDRK4 step, N = {n}>", "exec"), namespace)
    return namespace["factory"]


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
