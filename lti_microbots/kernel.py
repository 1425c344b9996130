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
sensing (optional, :class:`lti_microbots.sensing.Schedule`)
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
from scipy.integrate import solve_ivp

from .plant import coefficient_arrays, scalar_dynamics

__all__ = [
    "ETDStepper",
    "LoopOutput",
    "run_loop",
    "saturate",
    "locate_contact",
    "expm_batch",
]


# ---------------------------------------------------------------------------
# matrix functions


def expm_batch(m: np.ndarray, order: int = 14) -> np.ndarray:
    """Matrix exponentials of a large batch of small matrices (..., n, n).

    Scaling and squaring with a Taylor polynomial, vectorised across the batch
    (scipy's expm loops over the batch in Python, which is slow for 10^4+
    matrices). With the scaled norm <= 1/2, order 14 truncates below 1e-16.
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

    ``x' = L x + N(x, u)`` splits :func:`lti_microbots.plant.dynamics` into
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
    """The actuator limit: ``(u / max(1, |u| / u_max), saturated)`` (floats or arrays)."""
    if u_max is None:
        return u, (False if isinstance(u, float) else np.zeros(np.shape(u), bool))
    if isinstance(u, float):
        scale = max(1.0, abs(u) / u_max)
        return u / scale, scale > 1.0
    scale = np.maximum(1.0, np.abs(u) / u_max)
    return u / scale, scale > 1.0


def locate_contact(params, x_start, u, t_start, h, contact, vf=0.0, w=None) -> float | None:
    """Exact time in [t_start, t_start + h] at which p1 - p2 reaches ``contact`` [m] (None: no
    contact in the period).

    An event of ``solve_ivp`` (DOP853, rtol 1e-10) on (6) with the held
    input ``u``, blood velocity ``vf`` and extra acceleration ``w`` (2,).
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
        from .errors import InputError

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
        estimator with ``receive`` (:mod:`lti_microbots.sensing`). ``y`` then
        records the measurements at the instants taken (NaN between).
    """
    t = np.asarray(t, float)
    n = t.size
    ts = float(t[1] - t[0]) if n > 1 else plant.h * substeps
    x = np.array(np.atleast_2d(x0), float)
    R = x.shape[0]
    if plant.plants not in (1, R):
        raise ValueError(f"{plant.plants} plants for {R} runs")
    if n > 1 and not np.isclose(plant.h * substeps, ts, rtol=1e-9, atol=0.0):
        raise ValueError(f"the plant stepper's step h = {plant.h:.6g} s times substeps = "
                         f"{substeps} must equal the period t[1] - t[0] = {ts:.6g} s")
    H = np.eye(4) if measurement is None else np.atleast_2d(np.asarray(measurement, float))
    identity = H.shape == (4, 4) and np.array_equal(H, np.eye(4))
    if estimator is None and not identity:
        raise ValueError("without an estimator the measurement must be the full state")
    sampled = sensing is not None and not sensing.trivial
    if sampled and not hasattr(estimator, "receive"):
        raise ValueError("a measurement schedule (period, delay) needs an estimator with "
                         "receive(k, y, taken): lti_microbots.sensing")
    stride, lag, pending = (sensing.stride, sensing.lag, {}) if sampled else (1, 0, None)
    if lanes not in ("auto", "float", "array"):
        raise ValueError(f"lanes = {lanes!r}: must be 'auto', 'float' or 'array'")
    scalar = lanes == "float" or (lanes == "auto" and R == 1 and estimator is None
                                  and accel is None)
    if scalar and (R != 1 or estimator is not None or accel is not None):
        raise ValueError("lanes = 'float' runs one run without an estimator")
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
                if bad.any():
                    alive &= ~bad
                    if hasattr(estimator, "reset"):
                        estimator.reset(~alive)  # keep the stopped runs' filters finite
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
    tc = locate_contact(plant.row_params(r), x_start, u, t_k, ts, contact, vf, w)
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
