"""Tracking a maneuver of N robots: the sampled-data TV-LQR loop on the nonlinear row.

Tracking is a sampled-data finite-horizon LQR
(:func:`lti_microbots.ltv.lqr.discretize_ltv`,
:func:`lti_microbots.ltv.lqr.finite_horizon_lqr`) along a planned maneuver
(:mod:`lti_microbots.planning.maneuver`) on the nonlinear plant, integrated
between samples by ``solve_ivp`` with the input held (the N-robot loop is
written here: the engine's kernel is unrolled for two robots).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.integrate import solve_ivp

from ..base.errors import InputError
from ..model import row as rowmod
from ..planning.maneuver import ManeuverPlan, _single
from ..planning.maneuver_linearization import state_scales

__all__ = ["TrackingResult", "track_maneuver"]


@dataclass(frozen=True, eq=False)
class TrackingResult:
    """A sampled-data TV-LQR run along a maneuver on the nonlinear row.

    Attributes
    ----------
    t : ndarray (K,)
        Sample times [s] reached.
    x, x_ref : ndarray (K, 2N)
        True and reference states [m, m/s].
    u : ndarray (K,)
        Applied (limited) input [T/m].
    saturated : ndarray of bool (K,)
        Whether the limit was active at each sample.
    completed : bool
        The run reached T without contact.
    message : str
        Why the run stopped, or "completed".
    """

    t: np.ndarray
    x: np.ndarray
    x_ref: np.ndarray
    u: np.ndarray
    saturated: np.ndarray
    completed: bool
    message: str

    @property
    def position_error(self) -> np.ndarray:
        """``max_i |p_i - p_ri|`` per sample [m]."""
        n = self.x.shape[1] // 2
        return np.max(np.abs(self.x[:, :n] - self.x_ref[:, :n]), axis=1)

    @property
    def final_error(self) -> float:
        """``max_i |p_i - p_ri|`` at the last sample [m]."""
        return float(self.position_error[-1])


def track_maneuver(plan: ManeuverPlan, x0, *, sample_time: float = 1e-3,
                   position_scale: float = 1e-3, velocity_scale: float = 1e-2,
                   input_scale: float | None = None, noise_std=0.0, seed: int = 0,
                   vf: float = 0.0, terminal="Q") -> TrackingResult:
    """Track ``plan`` from the true initial state ``x0`` with a sampled-data TV-LQR.

    ``u_k = u_r,k - K_k (x_k + w_k - x_r(t_k))``, limited to ``u_max``, held
    over ``[t_k, t_{k+1})``; ``K_k`` from the exact ZOH discretization of the
    linearization along the maneuver (A evaluated along each period) and the
    finite-horizon LQR with ``Q = diag(1/position_scale^2 (N), 1/velocity_scale^2
    (N))``, ``R = 1/input_scale^2`` (default ``u_max``, else 0.2 T/m), terminal
    weight the last period's DARE solution. The plant is the nonlinear row,
    integrated by DOP853 (rtol 1e-10) between samples; a contact stops the
    run (located by an event).

    Parameters
    ----------
    plan : ManeuverPlan
        The planned maneuver to track.
    x0 : array_like (2N,)
        True initial state [m, m/s].
    sample_time : float
        Ts [s]; every interval of the plan must be a whole number of periods.
    position_scale, velocity_scale, input_scale : float
        Weight scales [m], [m/s], [T/m].
    noise_std : float or array_like (2N,)
        Measurement noise std [m, m/s] (0: noise free).
    seed : int
        Noise seed.
    vf : float
        Blood velocity [m/s] on the true plant (unknown to the controller).
    terminal : "dare", "Q" or array
        Terminal weight of the LQR (:func:`lti_microbots.ltv.lqr.finite_horizon_lqr`).
        Default ``"Q"``: the last period's DARE solution of a row whose gap
        directions are barely controllable is huge and its gains blow the
        error up in the last periods (measured: 60-80 um final error against
        5-17 um with ``"Q"`` on the three-robot example).

    Returns
    -------
    TrackingResult
        Sampled states, inputs and errors of the tracking run (SI), and how it ended.
    """
    from ..ltv.lqr import discretize_ltv, finite_horizon_lqr

    c = plan.coefficients
    n = c.n_robots
    x0 = np.asarray(x0, float).reshape(-1)
    if x0.size != 2 * n:
        raise InputError("x0", x0.tolist(), f"must have {2 * n} values")
    ts = float(sample_time)
    h = float(np.diff(plan.t_nodes)[0])
    per = h / ts
    if not (ts > 0 and abs(per - round(per)) <= 1e-9 * per and round(per) >= 1):
        raise InputError("simulation.sample_time", ts,
                         f"must divide the maneuver's interval T / M = {h:.6g} s", "s")
    K_count = int(round(plan.duration / ts))
    t = np.arange(K_count + 1) * ts
    x_ref = plan.state(t)
    u_ref = plan.input(t[:-1] + 0.5 * ts)  # mid-period: k Ts may round below a node

    def A(tt):
        return rowmod.jacobian_state(plan.state(np.atleast_1d(tt)), c)

    sampled = discretize_ltv(A, rowmod.input_matrix(c)[:, :1], t)
    s = state_scales(n, position=position_scale, velocity=velocity_scale)
    u_scale = input_scale if input_scale is not None else (plan.u_max or 0.2)
    sched = finite_horizon_lqr(sampled.Phi, sampled.Gamma, np.diag(s**-2),
                               np.array([[u_scale**-2]]), terminal=terminal, t=t)
    K = sched.K[:, 0, :]
    rng = np.random.default_rng(seed)
    std = np.broadcast_to(np.asarray(noise_std, float), (2 * n,))
    f, _ = _single(c)
    contact = np.asarray(c.contact_distances)
    xs = np.empty((K_count + 1, 2 * n))
    us = np.zeros(K_count + 1)
    sat = np.zeros(K_count + 1, bool)
    xs[0] = x0
    x = x0.copy()
    atol = np.concatenate([np.full(n, 1e-13), np.full(n, 1e-12)])

    def event(tt, y):
        return float(np.min(y[: n - 1] - y[1:n] - contact))

    event.terminal = True
    for k in range(K_count):
        meas = x + std * rng.standard_normal(2 * n) if np.any(std > 0) else x
        u = float(u_ref[k] - K[k] @ (meas - x_ref[k]))
        if plan.u_max is not None and abs(u) > plan.u_max:
            u, sat[k] = float(np.sign(u) * plan.u_max), True
        us[k] = u
        sol = solve_ivp(lambda tt, y, u=u: f(y, u, vf),
                        (t[k], t[k + 1]), x, method="DOP853", rtol=1e-10, atol=atol,
                        events=event)
        if sol.status != 0 or not np.all(np.isfinite(sol.y[:, -1])):
            tc = float(sol.t_events[0][0]) if sol.t_events[0].size else float(sol.t[-1])
            return TrackingResult(t[: k + 1], xs[: k + 1], x_ref[: k + 1], us[: k + 1],
                                  sat[: k + 1], False,
                                  f"contact at t = {tc:.6g} s (neighbour gap at the contact "
                                  "distance)")
        x = sol.y[:, -1]
        xs[k + 1] = x
    us[-1] = us[-2] if K_count else 0.0
    return TrackingResult(t, xs, x_ref, us, sat, True, "completed")
