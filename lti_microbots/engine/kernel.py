"""The sampled-data closed loop, written once (the engine's kernel), for N robots.

Every closed loop of the toolbox (``simulate``, ``simulate_batch``, the Monte
Carlo study, the observer loops, the python-control sampled blocks, N-robot
tracking) runs through :func:`run_loop`::

    for k in samples:
        y_k     = H x_k + w_k                        # measurement (noise given)
        xhat_k  = estimator.update(k, y_k)           # y_k itself without an estimator
        u_cmd_k = controller.command(k, xhat_k)      # whatever the registry holds
        u_k     = saturate(u_cmd_k, u_max)           # the time scaling of Section VI
        controller.applied(k, u_k, saturated_k)      # integral action, anti-windup
        estimator.predict(k, u_k)
        x_{k+1} = plant.advance(x_k, u_k, vf)        # ETDRK4 substeps of (6), input held
        stop a run whose neighbours touch (contact located exactly) or whose estimate diverged

Protocols (all batched over R runs)
-----------------------------------
controller
    ``start(runs)`` resets its state; ``command(k, x)`` takes the 2N state
    lanes ``x = (p1..pN, v1..vN)`` (each a float for the single-run fast path,
    or an array (R,)) and returns ``u_cmd`` [T/m] of the same kind;
    ``applied(k, u, saturated)`` is told the applied input (optional);
    ``report(run) -> dict`` (optional) gives JSON-safe summary fields of run
    ``run`` after the loop (the nmpc kind: its solve times and failures),
    which :func:`~lti_microbots.engine.simulation.simulate_batch` collects.
estimator
    ``start(runs)``; ``update(k, y)`` with ``y`` (R, p) returns the estimate
    (R, n >= 2N) whose first 2N columns the controller gets;
    ``predict(k, u)`` with ``u`` (R,); optional ``reset(mask)`` puts runs
    that stopped back on a finite state. No estimator = full-state feedback
    (the identity estimator: the controller gets ``y = x + w``).
sensing (optional, :class:`lti_microbots.estimation.sensing.Schedule`)
    A measurement every ``stride`` steps (step k measured when k % stride
    == 0), reaching the estimator ``lag`` steps later; the kernel then calls
    the estimator's ``receive(k, y, taken)`` at every step instead of
    ``update`` (``y`` the measurement taken at step ``taken``, or None) and
    ``predict`` as before. Without a schedule (or a trivial one) the loop is
    the one above, bit for bit.

The state is kept as 2N contiguous lanes (structure of arrays): every ETDRK4
operation is elementwise on contiguous (R,) arrays, or on plain Python floats
when one run is simulated (``lanes="float"``, the fast single-run path). The
same code runs on both; tests check that they agree.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from operator import add

import numpy as np

from ..base.errors import InputError
from ..model.contact import locate_contacts
from ..model.stepping import FEW_RUNS, ETDStepper, saturate
from . import compiled

__all__ = ["LoopOutput", "run_loop"]


@dataclass(frozen=True, eq=False)
class LoopOutput:
    """What :func:`run_loop` recorded for R runs on a grid of T samples (NaN after a stop).

    Attributes
    ----------
    t : ndarray (T,)
        Sample times [s].
    x : ndarray (R, T, 2N)
        True states [m, m/s].
    x_hat : ndarray (R, T, 2N)
        What the controller used (the measured state, or the estimate).
    y : ndarray (R, T, p) or None
        Measurements (with an estimator).
    u_cmd, u : ndarray (R, T)
        Commanded and applied input [T/m].
    saturated : ndarray of bool (R, T)
        Whether the limit was active at each sample of each run.
    alive_until : ndarray of int (R,)
        Samples each run reached.
    contact_time, contact_gap : ndarray (R,)
        When [s] and at which gap [m] a run's robots touched (NaN otherwise).
    status : tuple of str
        "completed", "contact at t = ... s" or "estimator diverged at t = ... s".
    """

    t: np.ndarray
    x: np.ndarray
    x_hat: np.ndarray
    y: np.ndarray | None
    u_cmd: np.ndarray
    u: np.ndarray
    saturated: np.ndarray
    alive_until: np.ndarray
    contact_time: np.ndarray
    contact_gap: np.ndarray
    status: tuple = field(default_factory=tuple)

    @property
    def completed(self) -> np.ndarray:
        """Runs that reached the last sample."""
        return self.alive_until == self.t.size

    def as_dict(self) -> dict:
        """The arrays as the mapping ``simulate_batch`` returns."""
        out = {"x": self.x, "x_meas": self.x_hat, "u_cmd": self.u_cmd, "u": self.u,
               "saturated": self.saturated, "alive_until": self.alive_until,
               "contact_time": self.contact_time, "contact_gap": self.contact_gap,
               "status": list(self.status)}
        if self.y is not None:
            out["y"] = self.y
        return out


def _checked(noise, R, n, p, key="noise"):
    noise = np.asarray(noise, float)
    if noise.shape != (R, n, p):
        raise InputError(key, f"array of shape {noise.shape}",
                         f"must have shape (runs, samples, outputs) = {(R, n, p)}")
    return noise


def _arg(a, dtype=float):
    """An argument of the compiled loop: C-contiguous and writeable (one numba signature)."""
    return np.require(a, dtype, ("C", "W"))


def _time_major(noise, R, n, p, key="noise"):
    return np.ascontiguousarray(np.moveaxis(_checked(noise, R, n, p, key), 0, -1))  # (n, p, R)


def run_loop(t, plant: ETDStepper, controller, x0, noise, *, estimator=None, measurement=None,
             u_max=None, vf=0.0, substeps: int = 4, contact_distance=0.0, accel=None,
             lanes: str = "auto", on_update=None, sensing=None) -> LoopOutput:
    """Run R sampled-data closed loops on the grid ``t`` (the loop of the module docstring).

    Parameters
    ----------
    t : array_like (T,)
        Sample times t_k [s], uniform with period ``t[1] - t[0]``.
    plant : ETDStepper
        The true plants (one, shared, or one per run) of N robots, built with
        step ``Ts / substeps``.
    controller : object
        The controller protocol (module docstring).
    x0 : array_like (R, 2N)
        Initial true states [m, m/s].
    noise : array_like (R, T, p)
        Measurement noise added at each sample (already scaled).
    estimator : object, optional
        The estimator protocol; None: the controller gets ``x + noise``.
    measurement : array_like (p, 2N), optional
        H of ``y = H x + w``; default the identity. Without an estimator it
        must be the identity.
    u_max : float, optional
        Actuator limit [T/m].
    vf : float
        Blood velocity [m/s] acting on the true plants.
    substeps : int
        ETDRK4 steps per period.
    contact_distance : float or array_like (R,) or (1 or R, N-1)
        Gap [m] at or below which a run stops (located exactly): one for all,
        one per run (R,), or one per run and neighbour pair (2-D).
    accel : array_like (R, T, N), optional
        Unmodelled accelerations [m/s^2] on the true plants, held over each
        period.
    lanes : "auto", "float", "array" or "compiled"
        "float" runs one run in plain Python floats (far less overhead);
        "compiled" runs the loop compiled by numba
        (:mod:`lti_microbots.engine.compiled`: a controller with
        ``schedule_arrays()`` fed the measured state); "auto" takes the
        compiled loop where it applies and pays (its ``choose``), else floats
        for one run without an estimator, else arrays (up to
        :data:`~lti_microbots.model.stepping.FEW_RUNS` runs, each plant step
        taken run by run on float lanes: ``ETDStepper.advance_runs``). Same
        numbers on all.
    on_update : callable, optional
        ``on_update(k, x, x_hat)`` after each estimator update, with the true
        states (R, 2N) and the full estimate (R, n): for diagnostics (NEES).
    sensing : Schedule, optional
        Measurement period (``stride`` steps) and latency (``lag`` steps), and
        an optional nonlinear measurement ``sensing.observe(x)``; needs an
        estimator with ``receive`` (:mod:`lti_microbots.estimation.sensing`).
        ``y`` then records the measurements at the instants taken (NaN between).

    Returns
    -------
    LoopOutput
        The R runs on the grid (NaN after a run stopped).

    Raises
    ------
    InputError
        Inconsistent plant, grid, measurement, schedule or lanes.
    """
    loop = _Loop(t, plant, controller, x0, estimator=estimator, measurement=measurement,
                 u_max=u_max, vf=vf, substeps=substeps, contact_distance=contact_distance,
                 lanes=lanes, on_update=on_update, sensing=sensing)
    out = loop.run_compiled(noise, accel)
    if out is None:  # the numpy path (the reference; any controller and estimator)
        loop.prepare_inputs(noise, accel)
        out = loop.run()
    return out


class _Loop:
    """One call of :func:`run_loop`: its checked set-up and the steps of the loop."""

    def __init__(self, t, plant, controller, x0, *, estimator, measurement, u_max, vf,
                 substeps, contact_distance, lanes, on_update, sensing):
        self.t = t = np.asarray(t, float)
        self.T = t.size
        self.ts = float(t[1] - t[0]) if t.size > 1 else plant.h * substeps
        self.x = np.array(np.atleast_2d(x0), float)
        self.R, width = self.x.shape
        self.N = plant.n_robots
        if width != 2 * self.N:
            raise InputError("x0", f"{width} columns", f"must have 2N = {2 * self.N} (the "
                             f"plant has N = {self.N} robots)")
        if plant.plants not in (1, self.R):
            raise InputError("plant", f"{plant.plants} plants",
                             f"must be 1 or one per run ({self.R} runs)")
        if t.size > 1 and not np.isclose(plant.h * substeps, self.ts, rtol=1e-9, atol=0.0):
            raise InputError("plant.h", plant.h, f"times substeps = {substeps} must equal the "
                             f"period t[1] - t[0] = {self.ts:.6g} s", "s")
        self.H = (np.eye(2 * self.N) if measurement is None
                  else np.atleast_2d(np.asarray(measurement, float)))
        identity = self.H.shape == (2 * self.N,) * 2 and np.array_equal(self.H,
                                                                        np.eye(2 * self.N))
        if estimator is None and not identity:
            raise InputError("measurement", self.H.tolist(), "must be the full state "
                             "(identity) without an estimator")
        self.sampled = sensing is not None and not sensing.trivial
        if self.sampled and not hasattr(estimator, "receive"):
            raise InputError("sensing", "period/delay", "a measurement schedule needs an "
                             "estimator with receive(k, y, taken): estimation.sensing")
        self.sensing = sensing
        if lanes not in ("auto", "float", "array", "compiled"):
            raise InputError("lanes", lanes, "must be 'auto', 'float', 'array' or 'compiled'")
        self.lanes = lanes
        self.plant, self.controller, self.estimator = plant, controller, estimator
        self.u_max, self.vf, self.substeps, self.on_update = u_max, vf, substeps, on_update
        cd = np.asarray(contact_distance, float)
        if cd.ndim == 1 and cd.size == self.R:  # one per run (a per-gap row is 2-D)
            cd = cd[:, None]
        self.contact = np.broadcast_to(cd, (self.R, self.N - 1))
        self.contact_floats = [(i, float(v)) for i, v in enumerate(self.contact[0])]

    def prepare_inputs(self, noise, accel) -> None:
        """Noise and accelerations, time-major; the lane kind; the plant's step function."""
        self.scalar = self.lanes == "float" or (self.lanes == "auto" and self.R == 1
                                                and self.estimator is None and accel is None)
        if self.scalar and (self.R != 1 or self.estimator is not None or accel is not None):
            raise InputError("lanes", self.lanes, "'float' runs one run without an estimator "
                             "or accelerations")
        self.nz = _time_major(noise, self.R, self.T, self.H.shape[0])
        self.acc = None if accel is None else _time_major(accel, self.R, self.T, self.N,
                                                          "accel")
        if (not self.scalar and self.lanes == "auto" and self.R <= FEW_RUNS
                and self.plant.plants in (1, self.R)):  # a few runs: each on float lanes
            self.advance = self.plant.advance_runs(self.substeps, self.R)
        else:
            self.advance = self.plant.advance_function(self.substeps, self.scalar)

    def run_compiled(self, noise, accel) -> LoopOutput | None:
        """The loop by :mod:`lti_microbots.engine.compiled`, or None where it does not apply.

        It applies to a controller that gives its ``schedule_arrays()`` (the
        gain schedule) fed the measured state, with ``lanes`` "auto" (when
        :func:`~lti_microbots.engine.compiled.choose` takes it) or "compiled".
        """
        form = getattr(self.controller, "schedule_arrays", None)
        arrays = None if form is None or self.estimator is not None else form()
        if arrays is not None and (arrays.u_ref.shape[0] < self.T
                                   or arrays.K.shape[1:] != (2 * self.N,)
                                   or arrays.x_ref.shape[1:] != (2 * self.N,)):
            arrays = None  # a schedule that does not fit the grid: the numpy path says so
        if self.lanes == "compiled" and arrays is None:
            raise InputError("lanes", "compiled", "runs a gain-schedule controller fed the "
                             "measured state (no estimator); this loop has "
                             + ("an estimator" if self.estimator is not None
                                else f"controller {type(self.controller).__name__}"))
        if arrays is None or self.lanes in ("float", "array") or not compiled.choose(
                self.R, self.T, self.lanes == "compiled"):
            return None
        R, T, N, plant = self.R, self.T, self.N, self.plant
        acc = (np.zeros((0, 0, 0)) if accel is None
               else _arg(_checked(accel, R, T, N, "accel")))
        xs, xh = np.empty((R, T, 2 * N)), np.empty((R, T, 2 * N))
        u_cmd, u_app, sat = np.empty((R, T)), np.empty((R, T)), np.zeros((R, T), bool)
        stop = np.empty(R, np.int64)
        mats = plant.scheme_entries()
        self.controller.start(R)
        compiled.compiled_loop()(
            _arg(self.x), _arg(_checked(noise, R, T, 2 * N)), _arg(arrays.u_ref),
            _arg(arrays.x_ref[:T]), _arg(arrays.K[:T]), _arg(arrays.K_int), _arg(arrays.int_row),
            bool(arrays.integral), float(arrays.sample_time),
            np.inf if self.u_max is None else float(self.u_max),
            _arg(np.broadcast_to(np.asarray(self.vf, float), (R,))), acc, _arg(mats),
            _arg(plant.a), _arg(plant.alpha), _arg(plant.e),
            _arg(np.array(plant.pairs, np.int64).reshape(-1, 2), np.int64), int(self.substeps),
            _arg(self.contact), xs, xh, u_cmd, u_app, sat, stop)
        self.reached = np.full(R, T, int)
        self.t_contact, self.g_contact = np.full(R, np.nan), np.full(R, np.nan)
        self.status, self.stops = ["completed"] * R, []
        for r in np.flatnonzero(stop >= 0):
            k = int(stop[r])
            self._stop(r, xs[r, k], float(u_app[r, k]), k, None if accel is None else acc[r, k])
            self.reached[r] = k + 1
        self._locate_stops()
        return _finished(LoopOutput(self.t, xs, xh, None, u_cmd, u_app, sat, self.reached,
                                    self.t_contact, self.g_contact, tuple(self.status)))

    def run(self) -> LoopOutput:
        """The loop of the module docstring."""
        R, T = self.R, self.T
        self.controller.start(R)
        if self.estimator is not None:
            self.estimator.start(R)
        applied = getattr(self.controller, "applied", None)
        n2 = 2 * self.N
        if self.scalar:
            lane = tuple(float(v) for v in self.x[0])
            self.nzl = self.nz[:, :, 0].tolist()
            rec = _ListRecorder(T, n2, self.estimator is not None)
        else:
            lane = tuple(np.ascontiguousarray(self.x[:, i]) for i in range(n2))
            rec = _ArrayRecorder(T, R, n2, self.H.shape[0] if self.estimator else None)
        self.alive = np.ones(R, bool)
        self.reached = np.full(R, T, int)
        self.t_contact, self.g_contact = np.full(R, np.nan), np.full(R, np.nan)
        self.status, self.stops = ["completed"] * R, []
        self.pending = {}
        with np.errstate(all="ignore"):
            for k in range(T):
                rec.state(k, lane)
                m = self._observe(k, lane, rec)
                u = self.controller.command(k, m)
                u_a, s = saturate(u, self.u_max)
                if not self.scalar and not self.alive.all():
                    u_a = np.where(self.alive, u_a, 0.0)
                rec.control(k, m, u, u_a, s)
                if k == T - 1 or not self.alive.any():
                    break
                if applied is not None:
                    applied(k, u_a, s)
                if self.estimator is not None:
                    self.estimator.predict(k, u_a)
                lane = self._advance(k, lane, u_a)
                if lane is None:
                    break
        self._locate_stops()
        return rec.output(self.t, self.reached, self.t_contact, self.g_contact,
                          tuple(self.status))

    def _observe(self, k, lane, rec):
        """What the controller gets at step ``k``: ``x + w``, or the estimator's estimate."""
        if self.estimator is None:
            return tuple(map(add, lane, self.nzl[k] if self.scalar else self.nz[k]))
        xmat = np.stack(lane, -1)
        if self.sampled:
            y = np.full((self.R, self.H.shape[0]), np.nan)
            if k % self.sensing.stride == 0:  # an image of step k, delivered at step k + lag
                h = self.sensing.observe(xmat)
                y = (xmat @ self.H.T if h is None else h) + self.nz[k].T
                self.pending[k + self.sensing.lag] = (k, y)
            got = self.pending.pop(k, None)
            est = np.asarray(self.estimator.receive(k, None, None) if got is None
                             else self.estimator.receive(k, got[1], got[0]), float)
        else:
            y = xmat @ self.H.T + self.nz[k].T
            est = np.asarray(self.estimator.update(k, y), float)
        N = self.N
        ok = np.all(np.isfinite(est), axis=1) & np.all(est[:, :N - 1] > est[:, 1:N], axis=1)
        bad = self.alive & ~ok
        for r in np.flatnonzero(bad):
            self.status[r] = f"estimator diverged at t = {self.t[k]:.6g} s"
            self.reached[r] = k
        self.alive &= ~bad
        if not self.alive.all():  # every step, as a stopped run's state is kept frozen:
            if hasattr(self.estimator, "reset"):  # its filter (whatever stopped it) stays
                self.estimator.reset(~self.alive)  # finite and cannot stop the others
            est = np.where(self.alive[:, None], est, 0.0)
        if self.on_update is not None:
            self.on_update(k, xmat, est)
        rec.measurement(k, y)
        return tuple(np.ascontiguousarray(est[:, i]) for i in range(2 * N))

    def _advance(self, k, lane, u_a):
        """The plant over period ``k``; stops runs that touch or leave the admissible set."""
        w = None if self.acc is None else self.acc[k]
        c = self.plant.forcing(u_a, self.vf, w, self.scalar)
        N = self.N
        if self.scalar:
            try:
                new = self.advance(lane, c)
                total = sum(new)
                good = total - total == 0.0  # every value finite (inf or nan would spread)
                for i, cd in self.contact_floats:
                    good = good and new[i] - new[i + 1] > cd
            except (ZeroDivisionError, OverflowError):
                good = False
            if not good:
                self._stop(0, lane, u_a, k, None)
                self.reached[0] = k + 1
                return None
            return new
        new = self.advance(lane, c)
        fin = np.all([np.isfinite(v) for v in new], axis=0)
        gaps = np.stack([new[i] - new[i + 1] for i in range(N - 1)], -1)
        bad = self.alive & ~(fin & np.all(gaps > self.contact, axis=1))
        if bad.any():
            for r in np.flatnonzero(bad):
                self._stop(r, [v[r] for v in lane], float(u_a[r]), k,
                           None if w is None else w[:, r])
                self.reached[r] = k + 1
            self.alive &= ~bad
            # dead runs keep their last state frozen (never used again)
            new = tuple(np.where(self.alive, a, b) for a, b in zip(new, lane, strict=True))
            if not self.alive.any():
                return None
        return new

    def _stop(self, r, x_start, u, k, w):
        """Run ``r`` stops in [t_k, t_k + Ts): kept until :meth:`_locate_stops`, which
        locates every stopped run's contact in one batch."""
        self.stops.append((r, np.asarray(x_start, float), float(u), k,
                           None if w is None else np.asarray(w, float)))

    def _locate_stops(self):
        """Record why each stopped run stopped: the exact contact, or a state that the step
        could not keep admissible (not finite, or a gap below contact without an exact
        contact in the period)."""
        stops, self.stops = self.stops, []
        # a non-finite input or acceleration has no contact to locate
        finite = [bool(np.all(np.isfinite(x)) and np.isfinite(u)
                       and (w is None or np.all(np.isfinite(w)))) for _, x, u, _, w in stops]
        located = [s for s, ok in zip(stops, finite, strict=True) if ok]
        times = pairs = ()
        if located:
            rows = np.array([s[0] for s in located])
            plant = rows if self.plant.plants > 1 else np.zeros_like(rows)
            vf = self.vf if np.ndim(self.vf) == 0 else np.asarray(self.vf, float)[rows]
            w = None if located[0][4] is None else np.array([s[4] for s in located])
            found = locate_contacts(
                {"a": self.plant.a[plant], "alpha": self.plant.alpha[plant],
                 "e_matrix": self.plant.e[plant]}, np.array([s[1] for s in located]),
                np.array([s[2] for s in located]), self.t[[s[3] for s in located]], self.ts,
                self.contact[rows], vf, w)
            times, pairs = found.time.tolist(), found.pair.tolist()
        results = iter(zip(times, pairs, strict=True))
        for (r, _, _, k, _), ok in zip(stops, finite, strict=True):
            tc, pair = next(results) if ok else (math.nan, -1)
            t_k = self.t[k]
            if not math.isnan(tc):
                self.t_contact[r], self.g_contact[r] = tc, self.contact[r, pair]
                self.status[r] = f"contact at t = {tc:.6g} s"
            else:
                self.status[r] = (f"the state left the admissible set (not finite, or a gap "
                                  f"at or below contact) between t = {t_k:.6g} and "
                                  f"{t_k + self.ts:.6g} s without an exact contact")


class _ListRecorder:
    """Samples of one run in plain floats (the fast path)."""

    def __init__(self, T, n2, measured: bool):
        self.T, self.n2 = T, n2
        self.xs, self.xh, self.ucmd, self.ua, self.sat = [], [], [], [], []
        self.ys = [] if measured else None

    def state(self, k, lane):
        self.xs.append(lane)

    def measurement(self, k, y):
        self.ys.append(y[0])

    def control(self, k, m, u, u_a, s):
        self.xh.append(m)
        self.ucmd.append(u)
        self.ua.append(u_a)
        self.sat.append(s)

    def output(self, t, reached, t_contact, g_contact, status):
        T, n2 = self.T, self.n2
        x = np.full((1, T, n2), np.nan)
        x[0, :len(self.xs)] = self.xs
        x_hat = np.full((1, T, n2), np.nan)
        x_hat[0, :len(self.xh)] = self.xh
        u_cmd, u = np.full((1, T), np.nan), np.full((1, T), np.nan)
        sat = np.zeros((1, T), bool)
        j = len(self.ua)
        u_cmd[0, :j], u[0, :j], sat[0, :j] = self.ucmd, self.ua, self.sat
        y = None
        if self.ys is not None:
            y = np.full((1, T, len(self.ys[0]) if self.ys else 0), np.nan)
            y[0, :len(self.ys)] = self.ys
        return _finished(LoopOutput(t, x, x_hat, y, u_cmd, u, sat, reached, t_contact,
                                    g_contact, status))


class _ArrayRecorder:
    """Samples of R runs, time-major (one contiguous (R,) row per sample and component)."""

    def __init__(self, T, R, n2, p):
        # np.empty: every sample up to a run's stop is written, the rest blanked after it
        self.x = np.empty((T, n2, R))
        self.xh = np.empty((T, n2, R))
        self.y = None if p is None else np.empty((T, R, p))
        self.ucmd = np.empty((T, R))
        self.ua = np.empty((T, R))
        self.sat = np.zeros((T, R), bool)

    def state(self, k, lane):
        self.x[k] = lane

    def measurement(self, k, y):
        self.y[k] = y

    def control(self, k, m, u, u_a, s):
        self.xh[k] = m
        self.ucmd[k], self.ua[k], self.sat[k] = u, u_a, s

    def output(self, t, reached, t_contact, g_contact, status):
        return _finished(LoopOutput(t, np.moveaxis(self.x, -1, 0), np.moveaxis(self.xh, -1, 0),
                                    None if self.y is None else np.moveaxis(self.y, 0, 1),
                                    self.ucmd.T, self.ua.T, self.sat.T, reached, t_contact,
                                    g_contact, status))


def _finished(out: LoopOutput) -> LoopOutput:
    """Blank every sample after a run's stop (NaN; not saturated), then freeze the arrays."""
    T = out.t.size
    arrays = (out.x, out.x_hat, out.u_cmd, out.u, out.y, out.saturated, out.alive_until,
              out.contact_time, out.contact_gap)
    for r in np.flatnonzero(out.alive_until < T):
        k = out.alive_until[r]
        for arr in arrays[:5]:
            if arr is not None:
                arr[r, k:] = np.nan
        out.saturated[r, k:] = False
    for arr in arrays:  # a result is immutable
        if arr is not None:
            arr.flags.writeable = False
    return out
