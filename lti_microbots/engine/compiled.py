"""The kernel's compiled path: the gain-schedule loop with full-state feedback, in numba.

Most runs of the toolbox are the loop of :mod:`lti_microbots.engine.kernel`
with a :class:`~lti_microbots.controllers.schedule.GainScheduleController`
(backstepping, tvlqr, with or without integral action) fed the measured
state, no estimator. For those, :func:`gain_schedule_loop` is the same loop,
operation for operation (the same sums in the same order, the same ETDRK4
stages as :func:`lti_microbots.model.stepping._advance_source`), written as
one function over plain arrays that numba compiles (``cache=True``: compiled
once per machine). Runs are independent, so it loops over runs outside and
over samples inside, with no Python work per step.

The numpy path stays the reference: :func:`gain_schedule_loop` is plain
Python and runs without numba (slowly; the tests run it so on small cases),
and ``tests/test_compiled.py`` checks the compiled loop against the kernel's
float and array lanes, bit for bit.

Which path runs
---------------
:func:`choose` decides, for a loop the compiled path can run:

* ``LTI_MICROBOTS_COMPILED=0`` (or ``off``) in the environment: never;
  ``=1`` (or ``on``): always (an error if numba is missing);
* otherwise ("auto"), when numba is installed and the work pays for its
  start (importing numba and loading its compiled loop take about 1 s):
  the work is estimated at :data:`AUTO_SECONDS` or more on the numpy path
  (:func:`numpy_seconds`), or numba is already loaded. A caller that runs
  several loops of one plan asks once for all of them
  (:func:`lti_microbots.engine.runs.simulate_runs`). A single ``simulate
  sim1`` (0.2 s) and ``compare``'s pairs of runs stay on numpy;
  ``reproduce``'s sets of runs and a Monte Carlo batch go compiled. (An
  earlier rule also counted the numpy time a process had spent: it loaded
  numba in ``compare`` for runs too few to repay it, 1 s of CPU more.)

The compiled loop gives the numpy path's numbers bit for bit, float lanes
and array lanes alike (the same basic operations in the same order, no
``pow``: see :func:`lti_microbots.model.stepping._accel_lines`), so the
choice changes no number; the tests check it.
"""

from __future__ import annotations

import importlib.util
import os
import sys

import numpy as np

from ..base.errors import InputError

__all__ = ["AUTO_SECONDS", "available", "choose", "compiled_loop", "gain_schedule_loop", "mode",
           "numpy_seconds"]

#: Seconds of numpy-path work from which "auto" takes the compiled path (numba's start).
AUTO_SECONDS = 1.0

#: Numpy-path cost per sample [s], measured on the 2-core reference machine: one run in
#: float lanes, and a batch in array lanes (per step, plus per run-step).
_FLOAT_STEP, _ARRAY_STEP, _ARRAY_RUN_STEP = 7e-6, 4e-5, 1e-6

_ENV = "LTI_MICROBOTS_COMPILED"
_state = {"compiled": None}


def available() -> bool:
    """Whether numba can be imported (without importing it).

    Returns
    -------
    bool
        True when numba is installed.
    """
    return importlib.util.find_spec("numba") is not None


def mode() -> str:
    """The setting of ``LTI_MICROBOTS_COMPILED``: ``"off"``, ``"on"`` or ``"auto"``.

    Returns
    -------
    str
        ``"auto"`` when the variable is unset.

    Raises
    ------
    InputError
        Another value (the command line checks it first: exit 2).
    """
    value = os.environ.get(_ENV, "auto").strip().lower()
    if value in ("0", "off", "no", "false"):
        return "off"
    if value in ("1", "on", "yes", "true"):
        return "on"
    if value in ("", "auto"):
        return "auto"
    raise InputError(_ENV, value, "must be 0/off, 1/on or auto (environment variable)")


def numpy_seconds(runs: int, samples: int) -> float:
    """Estimated time of a loop on the numpy path (float lanes for one run).

    Parameters
    ----------
    runs, samples : int
        Size of the loop.

    Returns
    -------
    float
        Seconds on the 2-core reference machine.
    """
    if runs == 1:
        return samples * _FLOAT_STEP
    return samples * (_ARRAY_STEP + runs * _ARRAY_RUN_STEP)


def choose(runs: int, samples: int, requested: bool = False) -> bool:
    """Whether a compilable loop of ``runs`` runs on ``samples`` samples goes compiled.

    Parameters
    ----------
    runs, samples : int
        Size of the call.
    requested : bool
        The caller asked for it (``lanes="compiled"``): numba must be there.

    Returns
    -------
    bool
        True: the compiled loop; False: the numpy path.

    Raises
    ------
    InputError
        ``requested`` (or ``LTI_MICROBOTS_COMPILED=1``) without numba, or a
        bad value of the environment variable.
    """
    setting = mode()
    if requested or setting == "on":
        if not available():
            raise InputError("lanes" if requested else _ENV, "compiled" if requested else "1",
                             "needs numba (pip install numba, or the `fast` extra)")
        return True
    if setting == "off" or not available():
        return False
    return numpy_seconds(runs, samples) >= AUTO_SECONDS or "numba" in sys.modules


def compiled_loop():
    """:func:`gain_schedule_loop` compiled by numba (built, or loaded from cache, once).

    Returns
    -------
    numba dispatcher
        Called with the arguments of :func:`gain_schedule_loop`.
    """
    fn = _state["compiled"]
    if fn is None:
        import numba

        # the loop calls its helpers by their global names, which numba resolves when it
        # compiles: the compiled helpers (inlined) take the place of the Python ones
        for name, helper in _HELPERS.items():
            globals()[name] = numba.njit(cache=True, error_model="numpy",
                                         inline="always")(helper)
        fn = _state["compiled"] = numba.njit(cache=True, error_model="numpy")(
            gain_schedule_loop)
    return fn


def gain_schedule_loop(x0, noise, u_ref, x_ref, K, K_int, int_row, integral, ts, u_max,
                       vf, accel, mats, a, alpha, e, pairs, substeps, contact,
                       xs, xh, u_cmd, u_app, sat, stop):
    """R closed loops of the kernel with a gain schedule fed ``x + w`` (plain arrays).

    Parameters
    ----------
    x0 : ndarray (R, 2N)
        Initial states [m, m/s].
    noise : ndarray (R, T, 2N)
        Measurement noise of each sample.
    u_ref, x_ref, K, K_int, int_row : ndarray (T,), (T, 2N), (T, 2N), (T,), (2N,)
        The schedule (:class:`~lti_microbots.controllers.schedule.GainScheduleController`).
    integral : bool
        Integral action on ``int_row`` (anti-windup: frozen while saturated).
    ts : float
        Period [s] (the integration step of the integral).
    u_max : float
        Actuator limit [T/m] (``inf``: none).
    vf : ndarray (R,)
        Blood velocity of each run [m/s].
    accel : ndarray (R, T, N) or (0, 0, 0)
        Held extra accelerations [m/s^2]; empty: none.
    mats : ndarray (12, P, N)
        The scheme's entries in the order ``Epv, Evv, E2pv, E2vv, Qpv, Qvv,
        F1pv, F1vv, F2pv, F2vv, F3pv, F3vv`` (:class:`~lti_microbots.model.stepping.ETDStepper`).
    a, alpha : ndarray (P, N)
        Drag [1/s] and magnetic sensitivity of each plant.
    e : ndarray (P, N, N)
        Interaction coefficients [m^5/s^2].
    pairs : ndarray of int (M, 2)
        Interacting pairs ``(i, j)``, ``i < j``, in the stepper's order.
    substeps : int
        ETDRK4 steps per period.
    contact : ndarray (R, N-1)
        Contact distance of each run and neighbour pair [m].
    xs, xh, u_cmd, u_app, sat : ndarray (R, T, 2N), (R, T, 2N), (R, T), (R, T), (R, T)
        Filled: true and measured states, commanded and applied input, saturation.
    stop : ndarray of int (R,)
        Filled: the sample whose period a run could not complete (-1: none).
    """
    R, n2 = x0.shape
    N = n2 // 2
    T = xs.shape[1]
    P = a.shape[0]
    has_acc = accel.shape[0] > 0
    x, m, c = np.empty((2, N)), np.empty(n2), np.empty(N)  # x: positions, velocities
    work = np.empty((9, N))  # the stages of one ETDRK4 step
    for r in range(R):
        q = r if P > 1 else 0
        for i in range(N):
            x[0, i], x[1, i] = x0[r, i], x0[r, N + i]
        xi = 0.0
        stop[r] = -1
        for k in range(T):
            for i in range(N):
                xs[r, k, i], xs[r, k, N + i] = x[0, i], x[1, i]
                m[i] = x[0, i] + noise[r, k, i]
                m[N + i] = x[1, i] + noise[r, k, N + i]
            u, last = _command(m, u_ref[k], x_ref, K, int_row, k)
            if integral:
                u = u + K_int[k] * xi
            scale = abs(u) / u_max
            if scale <= 1.0:  # max(1, |u| / u_max); NaN stays NaN, as on the numpy path
                scale = 1.0
            ua = u / scale
            s = scale > 1.0
            for i in range(n2):
                xh[r, k, i] = m[i]
            u_cmd[r, k], u_app[r, k], sat[r, k] = u, ua, s
            if k == T - 1:
                break
            if integral:
                xi = xi + ts * last * (1.0 - s)
            for i in range(N):
                c[i] = alpha[q, i] * ua + a[q, i] * vf[r]
                if has_acc:
                    c[i] = c[i] + accel[r, k, i]
            for _ in range(substeps):
                _etdrk4(x, c, mats, e, q, pairs, work)
            good = True
            for i in range(N):
                if not (np.isfinite(x[0, i]) and np.isfinite(x[1, i])):
                    good = False
            for i in range(N - 1):
                if not x[0, i] - x[0, i + 1] > contact[r, i]:
                    good = False
            if not good:
                stop[r] = k
                break


def _command(m, u_ref, x_ref, K, int_row, k):
    """``u_ref + K_k (m - x_ref,k)`` and ``int_row (m - x_ref,k)``, summed as the controller sums.

    (Rows are indexed, not sliced: a slice is a new array, and its reference
    count costs more than the sum.)
    """
    d = m[0] - x_ref[k, 0]
    fb = d * K[k, 0]
    last = d * int_row[0]
    for i in range(1, m.shape[0]):
        d = m[i] - x_ref[k, i]
        fb = fb + d * K[k, i]
        last = last + d * int_row[i]
    return u_ref + fb, last


def _etdrk4(x, c, mats, e, q, pairs, w):
    """One ETDRK4 step of plant ``q`` in place on ``x`` (2, N): positions, velocities.

    The stages of :func:`lti_microbots.model.stepping._advance_source`; ``w``
    (9, N) holds ``n, na, nb, nc, e2p, ap, av, bp, cp`` (rows 0-8). Rows are
    indexed, never sliced: a slice is a new array, whose reference counting
    costs more than the arithmetic.
    """
    _accel(x, 0, c, e, q, pairs, w, 0)
    for i in range(x.shape[1]):
        w[4, i] = x[0, i] + mats[2, q, i] * x[1, i]
        w[5, i] = w[4, i] + mats[4, q, i] * w[0, i]
        w[6, i] = mats[3, q, i] * x[1, i] + mats[5, q, i] * w[0, i]
    _accel(w, 5, c, e, q, pairs, w, 1)
    for i in range(x.shape[1]):
        w[7, i] = w[4, i] + mats[4, q, i] * w[1, i]
    _accel(w, 7, c, e, q, pairs, w, 2)
    for i in range(x.shape[1]):
        w[8, i] = w[5, i] + mats[2, q, i] * w[6, i] + mats[4, q, i] * (2 * w[2, i] - w[0, i])
    _accel(w, 8, c, e, q, pairs, w, 3)
    for i in range(x.shape[1]):
        si = w[1, i] + w[2, i]
        pi = (x[0, i] + mats[0, q, i] * x[1, i] + mats[6, q, i] * w[0, i]
              + mats[8, q, i] * si + mats[10, q, i] * w[3, i])
        x[1, i] = (mats[1, q, i] * x[1, i] + mats[7, q, i] * w[0, i] + mats[9, q, i] * si
                   + mats[11, q, i] * w[3, i])
        x[0, i] = pi


def _accel(src, at, c, e, q, pairs, out, row):
    """``out[row, i] = c_i - sum_j sign(p_i - p_j) e_ij / (p_i - p_j)^4``, ``p = src[at]``:
    the stepper's operations (``1 / ((d d)(d d))``, no ``pow``) in its order."""
    for i in range(src.shape[1]):
        out[row, i] = c[i]
    for k in range(pairs.shape[0]):
        i, j = pairs[k, 0], pairs[k, 1]
        g = src[at, i] - src[at, j]
        g = g * g
        g = 1.0 / (g * g)
        out[row, i] = out[row, i] - e[q, i, j] * g
        out[row, j] = out[row, j] + e[q, j, i] * g


#: The loop's helpers, in the order compiled_loop compiles them (callees first).
_HELPERS = {"_accel": _accel, "_command": _command, "_etdrk4": _etdrk4}
