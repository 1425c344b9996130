"""The sampled-data closed loop, written once (the engine's kernel).

Every closed loop of the toolbox (``simulate``, ``simulate_batch``, the Monte
Carlo study, the observer loops, the python-control sampled blocks) runs
through :func:`run_loop`::

    for k in samples:
        y_k     = H x_k + w_k                        # measurement (noise given)
        xhat_k  = estimator.update(k, y_k)           # y_k itself without an estimator
        u_cmd_k = controller.command(k, xhat_k)      # backstepping, tvlqr, lqg ...
        u_k     = saturate(u_cmd_k, u_max)           # the time scaling of Section VI
        controller.applied(k, u_k, saturated_k)      # integral action, anti-windup
        estimator.predict(k, u_k)
        x_{k+1} = plant.advance(x_k, u_k, vf)        # ETDRK4 substeps of (6), input held
        stop a run whose robots touch (contact located exactly) or whose estimate diverged

Protocols (all batched over R runs)
-----------------------------------
controller
    ``start(runs)`` resets its state; ``command(k, x)`` takes the four state
    lanes ``x = (p1, p2, v1, v2)`` (each a float for the single-run fast path,
    or an array (R,)) and returns ``u_cmd`` [T/m] of the same kind;
    ``applied(k, u, saturated)`` is told the applied input (optional).
estimator
    ``start(runs)``; ``update(k, y)`` with ``y`` (R, p) returns the estimate
    (R, n >= 4) whose first four columns the controller gets;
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

The state is kept as four contiguous lanes (structure of arrays): every
ETDRK4 operation is elementwise on contiguous (R,) arrays, or on plain
Python floats when one run is simulated (``lanes="float"``, the fast
single-run path). The same code runs on both; tests check that they agree.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..base.errors import InputError
from ..model.stepping import ETDStepper, expm_batch, locate_contact, saturate  # noqa: F401

# ETDStepper, saturate, locate_contact and expm_batch (lti_microbots.model.stepping) stay
# importable from here.
__all__ = ["LoopOutput", "run_loop"]


@dataclass(frozen=True, eq=False)
class LoopOutput:
    """What :func:`run_loop` recorded for R runs on a grid of N samples (NaN after a stop).

    Attributes
    ----------
    t : ndarray (N,)
        Sample times [s].
    x : ndarray (R, N, 4)
        True states [m, m, m/s, m/s].
    x_hat : ndarray (R, N, 4)
        What the controller used (the measured state, or the estimate).
    y : ndarray (R, N, p) or None
        Measurements (with an estimator).
    u_cmd, u : ndarray (R, N)
        Commanded and applied input [T/m].
    saturated : ndarray of bool (R, N)
        Whether the limit was active at each sample of each run.
    alive_until : ndarray of int (R,)
        Samples each run reached.
    contact_time, contact_gap : ndarray (R,)
        When [s] and at which gap [m] a run's robots touched (NaN otherwise).
    status : list of str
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
    status: list = field(default_factory=list)

    @property
    def completed(self) -> np.ndarray:
        """Runs that reached the last sample."""
        return self.alive_until == self.t.size

    def as_dict(self) -> dict:
        """The arrays as the mapping ``simulate_batch`` returns."""
        out = {"x": self.x, "x_meas": self.x_hat, "u_cmd": self.u_cmd, "u": self.u,
               "saturated": self.saturated, "alive_until": self.alive_until,
               "contact_time": self.contact_time, "contact_gap": self.contact_gap,
               "status": self.status}
        if self.y is not None:
            out["y"] = self.y
        return out


def _time_major(noise, R, n, p):
    noise = np.asarray(noise, float)
    if noise.shape != (R, n, p):
        raise InputError("noise", f"array of shape {noise.shape}",
                         f"must have shape (runs, samples, outputs) = {(R, n, p)}")
    return np.ascontiguousarray(np.moveaxis(noise, 0, -1))  # (n, p, R)


def run_loop(t, plant: ETDStepper, controller, x0, noise, *, estimator=None, measurement=None,
             u_max=None, vf=0.0, substeps: int = 4, contact_distance=0.0, accel=None,
             lanes: str = "auto", on_update=None, sensing=None) -> LoopOutput:
    """Run R sampled-data closed loops on the grid ``t`` (the loop of the module docstring).

    Parameters
    ----------
    t : array_like (N,)
        Sample times t_k [s], uniform with period ``t[1] - t[0]``.
    plant : ETDStepper
        The true plants (one, shared, or one per run), built with step
        ``Ts / substeps``.
    controller : object
        The controller protocol (module docstring).
    x0 : array_like (R, 4)
        Initial true states [m, m, m/s, m/s].
    noise : array_like (R, N, p)
        Measurement noise added at each sample (already scaled).
    estimator : object, optional
        The estimator protocol; None: the controller gets ``x + noise``.
    measurement : array_like (p, 4), optional
        H of ``y = H x + w``; default the identity. Without an estimator it
        must be the identity.
    u_max : float, optional
        Actuator limit [T/m].
    vf : float
        Blood velocity [m/s] acting on the true plants.
    substeps : int
        ETDRK4 steps per period.
    contact_distance : float or array (R,)
        Gap [m] at or below which a run stops (located exactly).
    accel : array_like (R, N, 2), optional
        Unmodelled accelerations [m/s^2] on the true plants, held over each
        period.
    lanes : "auto", "float" or "array"
        "float" runs one run in plain Python floats (far less overhead);
        "auto" takes it for one run without an estimator.
    on_update : callable, optional
        ``on_update(k, x, x_hat)`` after each estimator update, with the true
        states (R, 4) and the full estimate (R, n): for diagnostics (NEES).
    sensing : Schedule, optional
        Measurement period (``stride`` steps) and latency (``lag`` steps), and
        an optional nonlinear measurement ``sensing.observe(x)``; needs an
        estimator with ``receive`` (:mod:`lti_microbots.estimation.sensing`). ``y`` then
        records the measurements at the instants taken (NaN between).

    Returns
    -------
    LoopOutput
        The R runs on the grid (NaN after a run stopped).

    Raises
    ------
    InputError
        Inconsistent plant, grid, measurement, schedule or lanes.
    """
    t = np.asarray(t, float)
    n = t.size
    ts = float(t[1] - t[0]) if n > 1 else plant.h * substeps
    x = np.array(np.atleast_2d(x0), float)
    R = x.shape[0]
    if plant.plants not in (1, R):
        raise InputError("plant", f"{plant.plants} plants",
                         f"must be 1 or one per run ({R} runs)")
    if n > 1 and not np.isclose(plant.h * substeps, ts, rtol=1e-9, atol=0.0):
        raise InputError("plant.h", plant.h, f"times substeps = {substeps} must equal the "
                         f"period t[1] - t[0] = {ts:.6g} s", "s")
    H = np.eye(4) if measurement is None else np.atleast_2d(np.asarray(measurement, float))
    identity = H.shape == (4, 4) and np.array_equal(H, np.eye(4))
    if estimator is None and not identity:
        raise InputError("measurement", H.tolist(), "must be the full state (identity) "
                         "without an estimator")
    sampled = sensing is not None and not sensing.trivial
    if sampled and not hasattr(estimator, "receive"):
        raise InputError("sensing", "period/delay", "a measurement schedule needs an "
                         "estimator with receive(k, y, taken): lti_microbots.estimation.sensing")
    stride, lag, pending = (sensing.stride, sensing.lag, {}) if sampled else (1, 0, None)
    if lanes not in ("auto", "float", "array"):
        raise InputError("lanes", lanes, "must be 'auto', 'float' or 'array'")
    scalar = lanes == "float" or (lanes == "auto" and R == 1 and estimator is None
                                  and accel is None)
    if scalar and (R != 1 or estimator is not None or accel is not None):
        raise InputError("lanes", lanes, "'float' runs one run without an estimator or "
                         "accelerations")
    nz = _time_major(noise, R, n, H.shape[0])
    acc = None if accel is None else _time_major(accel, R, n, 2)
    contact = np.broadcast_to(np.asarray(contact_distance, float), (R,))
    advance = plant.advance_function(substeps, scalar)
    controller.start(R)
    if estimator is not None:
        estimator.start(R)
    applied = getattr(controller, "applied", None)

    if scalar:
        lane = [float(v) for v in x[0]]
        nzl = nz[:, :, 0].tolist()
        rec = _ListRecorder(estimator is not None)
    else:
        lane = [np.ascontiguousarray(x[:, i]) for i in range(4)]
        rec = _ArrayRecorder(n, R, H.shape[0] if estimator is not None else None)
    alive = np.ones(R, bool)
    reached = np.full(R, n, int)
    t_contact = np.full(R, np.nan)
    g_contact = np.full(R, np.nan)
    status = ["completed"] * R
    c_scalar = float(contact[0])
    with np.errstate(all="ignore"):
        for k in range(n):
            p1, p2, v1, v2 = lane
            rec.state(k, lane)
            if estimator is None:
                if scalar:
                    w = nzl[k]
                    m = (p1 + w[0], p2 + w[1], v1 + w[2], v2 + w[3])
                else:
                    w = nz[k]
                    m = (p1 + w[0], p2 + w[1], v1 + w[2], v2 + w[3])
            else:
                xmat = np.stack(lane, -1)
                if sampled:
                    y = np.full((R, H.shape[0]), np.nan)
                    if k % stride == 0:  # an image of step k, delivered at step k + lag
                        h = sensing.observe(xmat)
                        y = (xmat @ H.T if h is None else h) + nz[k].T
                        pending[k + lag] = (k, y)
                    got = pending.pop(k, None)
                    est = np.asarray(estimator.receive(k, None, None) if got is None
                                     else estimator.receive(k, got[1], got[0]), float)
                else:
                    y = xmat @ H.T + nz[k].T
                    est = np.asarray(estimator.update(k, y), float)
                ok = np.all(np.isfinite(est), axis=1) & (est[:, 0] > est[:, 1])
                bad = alive & ~ok
                for r in np.flatnonzero(bad):
                    status[r] = f"estimator diverged at t = {t[k]:.6g} s"
                    reached[r] = k
                alive &= ~bad
                if not alive.all():  # every step, as a stopped run's state is kept frozen:
                    if hasattr(estimator, "reset"):  # its filter (whatever stopped it) stays
                        estimator.reset(~alive)      # finite and cannot stop the others
                    est = np.where(alive[:, None], est, 0.0)
                if on_update is not None:
                    on_update(k, xmat, est)
                rec.measurement(k, y)
                m = tuple(np.ascontiguousarray(est[:, i]) for i in range(4))
            u = controller.command(k, m)
            u_a, s = saturate(u, u_max)
            if not scalar and not alive.all():
                u_a = np.where(alive, u_a, 0.0)
            rec.control(k, m, u, u_a, s)
            if k == n - 1 or not alive.any():
                break
            if applied is not None:
                applied(k, u_a, s)
            if estimator is not None:
                estimator.predict(k, u_a)
            c1, c2 = plant.forcing(u_a, vf, None if acc is None else acc[k].T, scalar)
            if scalar:
                try:
                    new = advance(p1, p2, v1, v2, c1, c2)
                    good = (new[0] - new[1] > c_scalar) and all(
                        v - v == 0.0 for v in new)  # finite
                except (ZeroDivisionError, OverflowError):
                    good = False
                if not good:
                    _stop(0, plant, (p1, p2, v1, v2), u_a, t[k], ts, c_scalar, vf, None,
                          t_contact, g_contact, status)
                    reached[0] = k + 1
                    break
                lane = list(new)
            else:
                new = advance(p1, p2, v1, v2, c1, c2)
                gap = new[0] - new[1]
                fin = (np.isfinite(new[0]) & np.isfinite(new[1]) & np.isfinite(new[2])
                       & np.isfinite(new[3]))
                bad = alive & ~(fin & (gap > contact))
                if bad.any():
                    for r in np.flatnonzero(bad):
                        _stop(r, plant, [p1[r], p2[r], v1[r], v2[r]], float(u_a[r]), t[k], ts,
                              float(contact[r]), vf, None if acc is None else acc[k][:, r],
                              t_contact, g_contact, status)
                        reached[r] = k + 1
                    alive &= ~bad
                    # dead runs keep their last state frozen (never used again)
                    new = tuple(np.where(alive, a, b) for a, b in zip(new, (p1, p2, v1, v2),
                                                                       strict=True))
                    if not alive.any():
                        break
                lane = list(new)
    return rec.output(t, R, reached, t_contact, g_contact, status)


def _stop(r, plant, x_start, u, t_k, ts, contact, vf, w, t_contact, g_contact, status):
    """Record why run ``r`` stops in [t_k, t_k + Ts): the exact contact, or a state that the
    step could not keep admissible (not finite, or a gap below contact without an exact
    contact in the period)."""
    finite = np.all(np.isfinite(x_start)) and np.isfinite(u) and (w is None
                                                                   or np.all(np.isfinite(w)))
    # a non-finite input or acceleration has no contact to locate (and would hang solve_ivp)
    tc = locate_contact(plant.row_params(r), x_start, u, t_k, ts, contact, vf, w) if finite \
        else None
    if tc is not None:
        t_contact[r], g_contact[r] = tc, contact
        status[r] = f"contact at t = {tc:.6g} s"
    else:
        status[r] = (f"the state left the admissible set (not finite, or gap <= {contact:.4g} m) "
                     f"between t = {t_k:.6g} and {t_k + ts:.6g} s without an exact contact")


class _ListRecorder:
    """Samples of one run in plain floats (the fast path)."""

    def __init__(self, measured: bool):
        self.xs, self.xh, self.ucmd, self.ua, self.sat = [], [], [], [], []
        self.ys = [] if measured else None

    def state(self, k, lane):
        self.xs.append(tuple(lane))

    def measurement(self, k, y):
        self.ys.append(y[0])

    def control(self, k, m, u, u_a, s):
        self.xh.append(m)
        self.ucmd.append(u)
        self.ua.append(u_a)
        self.sat.append(s)

    def output(self, t, R, reached, t_contact, g_contact, status):
        n, m = t.size, len(self.xs)
        x = np.full((1, n, 4), np.nan)
        x[0, :m] = self.xs
        x_hat = np.full((1, n, 4), np.nan)
        x_hat[0, :len(self.xh)] = self.xh
        u_cmd, u = np.full((1, n), np.nan), np.full((1, n), np.nan)
        sat = np.zeros((1, n), bool)
        j = len(self.ua)
        u_cmd[0, :j], u[0, :j], sat[0, :j] = self.ucmd, self.ua, self.sat
        y = None
        if self.ys is not None:
            y = np.full((1, n, len(self.ys[0]) if self.ys else 0), np.nan)
            y[0, :len(self.ys)] = self.ys
        out = LoopOutput(t, x, x_hat, y, u_cmd, u, sat, reached, t_contact, g_contact, status)
        _blank_after_stop(out)
        return out


class _ArrayRecorder:
    """Samples of R runs, time-major (one contiguous (R,) row per sample and component)."""

    def __init__(self, n, R, p):
        # np.empty: every sample up to a run's stop is written, the rest blanked after it
        self.x = np.empty((n, 4, R))
        self.xh = np.empty((n, 4, R))
        self.y = None if p is None else np.empty((n, R, p))
        self.ucmd = np.empty((n, R))
        self.ua = np.empty((n, R))
        self.sat = np.zeros((n, R), bool)

    def state(self, k, lane):
        row = self.x[k]
        row[0], row[1], row[2], row[3] = lane

    def measurement(self, k, y):
        self.y[k] = y

    def control(self, k, m, u, u_a, s):
        row = self.xh[k]
        row[0], row[1], row[2], row[3] = m
        self.ucmd[k], self.ua[k], self.sat[k] = u, u_a, s

    def output(self, t, R, reached, t_contact, g_contact, status):
        out = LoopOutput(t, np.moveaxis(self.x, -1, 0), np.moveaxis(self.xh, -1, 0),
                         None if self.y is None else np.moveaxis(self.y, 0, 1),
                         self.ucmd.T, self.ua.T, self.sat.T, reached, t_contact, g_contact,
                         status)
        _blank_after_stop(out)
        return out


def _blank_after_stop(out: LoopOutput) -> None:
    n = out.t.size
    for r in np.flatnonzero(out.alive_until < n):
        k = out.alive_until[r]
        for arr in (out.x, out.x_hat, out.u_cmd, out.u, out.y):
            if arr is not None:
                arr[r, k:] = np.nan
        out.saturated[r, k:] = False
