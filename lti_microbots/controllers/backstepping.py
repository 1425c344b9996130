"""The backstepping controller of two robots (Proposition 2) along a reference.

The law (23), ``u = u_r(t) + K(t) (x - x_r(t))`` with ``K = delta^T T_z``:
:func:`gain_schedule` computes it on a time grid (:class:`GainSchedule`) from
the generic triangular form (Lemma 2) and backstepping gains (Proposition 2)
of :mod:`lti_microbots.controllers.strict_feedback`; :func:`plan_backstepping`
is the ``backstepping`` kind's loop plan; :class:`GainTable`,
:func:`controller_system` and :func:`saturation_system` are the law and the
actuator limit as python-control blocks.

The generic names
(:func:`~lti_microbots.controllers.strict_feedback.triangular_form`,
:func:`~lti_microbots.controllers.strict_feedback.strict_feedback_gains`, ...)
and the paper's closed forms (14), (19) and (22) as independent checks
(:func:`~lti_microbots.controllers.backstepping_paper.paper_q`,
:func:`~lti_microbots.controllers.backstepping_paper.paper_tz_inverse`,
:func:`~lti_microbots.controllers.backstepping_paper.paper_delta`, defined in
:mod:`lti_microbots.controllers.backstepping_paper`) import from here too.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..base.docstrings import Fragments
from . import strict_feedback
from .backstepping_paper import paper_delta, paper_q, paper_tz_inverse
from .strict_feedback import (  # noqa: F401 - all five re-exported (__all__)
    TriangularForm,
    charpoly_jet,
    lyapunov_rate,
    strict_feedback_gains,
    triangular_form,
)

__all__ = [
    *strict_feedback.__all__,
    "GainSchedule",
    "gain_schedule",
    "plan_backstepping",
    "paper_q",
    "paper_tz_inverse",
    "paper_delta",
    "GainTable",
    "controller_system",
    "saturation_system",
]

# the names of strict_feedback.__all__ are defined in lti_microbots.controllers.strict_feedback,
# paper_q, paper_tz_inverse and paper_delta in lti_microbots.controllers.backstepping_paper;
# they import from here as before.


#: Docstring fragment of the static blocks.
_DOCS = Fragments(static_block="""
    Returns
    -------
    control.NonlinearIOSystem
        A static block (no states).""")


# ---------------------------------------------------------------------------
# two robots


@dataclass(frozen=True)
class GainSchedule:
    """Backstepping feedback along a reference, on a time grid.

    ``u(t) = u_r(t) + K(t) (x - x_r(t))`` with ``K = delta^T T_z`` (eq. 23).

    Attributes
    ----------
    t : ndarray (N,)
        Times [s].
    x_ref : ndarray (N, 4)
        Reference state [m, m, m/s, m/s].
    u_ref : ndarray (N,)
        Reference input u_r [T/m].
    delta : ndarray (N, 4)
        delta_i(t) of (22).
    T_z : ndarray (N, 4, 4)
        Transformation (19) inverted.
    K : ndarray (N, 4)
        Feedback row in x coordinates [T/m per m, T/m per m/s].
    q : ndarray (N, 4)
        q_11..q_41 of (14).
    """

    t: np.ndarray
    x_ref: np.ndarray
    u_ref: np.ndarray
    delta: np.ndarray
    T_z: np.ndarray
    K: np.ndarray
    q: np.ndarray


def gain_schedule(reference, gains, t) -> GainSchedule:
    """Compute the backstepping feedback of Proposition 2 along ``reference`` at times ``t``.

    The law (23): ``u = u_r(t) + K(t) (x - x_r(t))`` with ``K = delta^T T_z``,
    delta from :func:`~lti_microbots.controllers.strict_feedback.strict_feedback_gains`
    on the form (21) of :func:`~lti_microbots.controllers.strict_feedback.triangular_form`.

    Parameters
    ----------
    reference : Reference
        A planned reference (its gap needs exact derivatives up to order 6).
    gains : sequence of 4 floats
        k_1..k_4 > 0 [1/s].
    t : array_like, shape (N,)
        Times [s].

    Returns
    -------
    GainSchedule
        u_r, x_r, delta, T_z, K and q along ``t``.

    Raises
    ------
    ComputationError
        If T_z is singular at some time (det Gamma = 0 there: C3 fails).
    """
    from ..ltv.linearization import input_matrix_jet, state_matrix_jet

    t = np.atleast_1d(np.asarray(t, float))
    c = reference.coefficients
    a_jet = state_matrix_jet(c, reference.gap.jet(t, 6))
    b_jet = input_matrix_jet(c, 7, t.size)
    form = triangular_form(a_jet, b_jet)
    delta, _ = strict_feedback_gains(form.az_jet, gains)
    K = np.einsum("ni,nij->nj", delta, form.T)
    return GainSchedule(t, reference.state(t), reference.input(t), delta, form.T, K, form.q)


def plan_backstepping(request):
    """The ``backstepping`` kind's loop plan: the gain schedule (23) along the reference.

    Parameters
    ----------
    request : lti_microbots.controllers.registry.PlanRequest
        Scenario (its ``[controller] gains``), the Lemma 1 reference, grid and
        sample time.

    Returns
    -------
    lti_microbots.controllers.plan.LoopPlan
        u_r, x_r and ``K = delta^T T_z`` on the grid.
    """
    from ..estimation.sensing import resolve_schedule
    from .plan import LoopPlan

    ctl = request.scenario.controller
    sched = gain_schedule(request.reference, ctl.gains, request.t)
    return LoopPlan(request.reference, request.t, sched.x_ref, sched.u_ref, sched.K,
                    request.sample_time, ctl.u_max, tuple(ctl.gains), "backstepping",
                    sensing=resolve_schedule(request.scenario, sample_time=request.sample_time,
                                             measure="full"))


# --- python-control blocks -------------------------------------------------


class GainTable:
    """u_r, x_r and the feedback row K of (23) along a reference, for evaluation one time at a time.

    ``gain_schedule`` is exact but costs about a millisecond per call at a
    single time (jets, a 4 x 4 inverse, the reference's dense output); an
    ODE solver calls a continuous controller block tens of thousands of
    times. This table samples ``gain_schedule`` once on ``[0, duration]``,
    at the Chebyshev-Lobatto points of each piece of a partition, and
    evaluates the Chebyshev interpolant of the piece (a dot product of
    ``degree + 1`` coefficients, a few microseconds). A piece whose
    interpolant disagrees with ``gain_schedule`` at the midpoints between
    its nodes by more than ``rtol`` of a quantity's largest magnitude on
    the horizon is halved (fast transients get short pieces); outside the
    horizon, or where halving does not converge, the exact route is used.

    Parameters
    ----------
    reference : Reference
        The planned reference (its ``duration`` [s] is the table's span).
    gains : sequence of 4 floats
        k_1..k_4 > 0 [1/s].
    degree : int, optional
        Polynomial degree per piece (default 12).
    rtol : float, optional
        Accepted interpolation error, relative to each quantity's largest
        magnitude on the horizon (default 1e-11: the exact route itself
        carries rounding noise of about 2e-12 of that scale in K).

    Attributes
    ----------
    edges : numpy.ndarray
        The partition [s] (pieces without a polynomial are evaluated exactly).
    error : float
        The largest relative error found at the check points of the accepted pieces.
    """

    def __init__(self, reference, gains, *, degree: int = 12, rtol: float = 1e-11):
        import bisect

        self._bisect = bisect.bisect_right
        self.reference, self.gains = reference, tuple(float(k) for k in gains)
        self.duration = float(reference.duration)
        self.degree = int(degree)
        self._nodes = np.cos(np.pi * np.arange(degree + 1) / degree)[::-1]  # Lobatto, [-1, 1]
        self._to_coef = np.linalg.inv(np.polynomial.chebyshev.chebvander(self._nodes, degree))
        self._checks = np.cos(np.pi * (np.arange(degree) + 0.5) / degree)[::-1]
        self._at_checks = np.polynomial.chebyshev.chebvander(self._checks, degree)
        pieces = max(1, int(np.ceil(self.duration / 0.05)))
        pending = [(k * self.duration / pieces, (k + 1) * self.duration / pieces)
                   for k in range(pieces)]
        scale, done, self.error = None, {}, 0.0
        for _ in range(16):  # 16 halvings: pieces down to 0.05 s / 65536
            if not pending:
                break
            coef, err, scale = self._fit(pending, scale)
            ok = err <= rtol
            self.error = max([self.error] + err[ok].tolist())
            done.update((p, c) for p, c, good in zip(pending, coef, ok, strict=True) if good)
            pending = [half for (a, b), good in zip(pending, ok, strict=True) if not good
                       for half in ((a, 0.5 * (a + b)), (0.5 * (a + b), b))]
        for piece in pending:  # not resolved: exact there
            done[piece] = None
        order = sorted(done)
        self.edges = np.array([a for a, _ in order] + [order[-1][1]])
        self._left = [a for a, _ in order]
        self._width = [b - a for a, b in order]
        self._coef = [done[p] for p in order]

    def _exact(self, t) -> np.ndarray:
        sched = gain_schedule(self.reference, self.gains, np.asarray(t, float))
        return np.column_stack([sched.u_ref, sched.x_ref, sched.K])  # (N, 9)

    def _fit(self, pieces, scale):
        """Coefficients (P, degree + 1, 9) of the pieces, their errors (P,) and the scale (9,)."""
        a = np.array([p[0] for p in pieces])[:, None]
        w = np.array([p[1] - p[0] for p in pieces])[:, None]
        t_nodes = a + (self._nodes[None, :] + 1.0) * (w / 2)
        t_nodes[:, 0], t_nodes[:, -1] = a[:, 0], a[:, 0] + w[:, 0]
        n, m = self._nodes.size, self._checks.size
        both = self._exact(np.concatenate([t_nodes.ravel(),
                                           (a + (self._checks[None, :] + 1.0) * (w / 2)).ravel()]))
        values = both[: len(pieces) * n].reshape(len(pieces), n, 9)
        want = both[len(pieces) * n:].reshape(len(pieces), m, 9)
        if scale is None:
            scale = np.max(np.abs(values), axis=(0, 1))
            scale = np.where(scale > 0, scale, 1.0)
        coef = self._to_coef @ values
        err = np.max(np.abs(self._at_checks @ coef - want) / scale, axis=(1, 2))
        return coef, np.where(np.isfinite(err), err, np.inf), scale

    def __call__(self, t: float) -> np.ndarray:
        """``[u_r, x_r (4), K (4)]`` at time ``t`` [s] (T/m, m, m, m/s, m/s, T/m per unit)."""
        t = float(t)
        if not 0.0 <= t <= self.duration:
            return self._exact(np.array([t]))[0]
        j = min(self._bisect(self._left, t) - 1, len(self._left) - 1)
        coef = self._coef[j]
        if coef is None:
            return self._exact(np.array([t]))[0]
        x = 2.0 * (t - self._left[j]) / self._width[j] - 1.0
        x2, b0, b1 = 2.0 * x, 1.0, x
        cheb = [b0, b1]
        for _ in range(self.degree - 1):
            b0, b1 = b1, x2 * b1 - b0
            cheb.append(b1)
        return np.array(cheb) @ coef


@_DOCS
def controller_system(reference, gains, *, name: str = "controller",
                      inputs=("p1", "p2", "v1", "v2"), output: str = "u_cmd"):
    """The control law (23), ``u = u_r(t) + sum_i delta_i(t) (z_i - z_ri)``, as a block.

    A static python-control block: inputs the measured state (named
    ``p1 p2 v1 v2`` by default), output the commanded gradient ``u_cmd``
    [T/m]. u_r, x_r and the gain row are sampled once on the reference's
    horizon and interpolated (:class:`GainTable`, checked against the exact
    route to 1e-12 of each quantity's scale), so a call costs a few
    microseconds; outside the horizon the gains are evaluated exactly.

    Parameters
    ----------
    reference : Reference
        The planned reference the controller tracks.
    gains : sequence of 4 floats
        k_1..k_4 > 0 [1/s].
    name : str, optional
        Block name.
    inputs : sequence of 4 str, optional
        Names of the measured-state inputs [m, m, m/s, m/s].
    output : str, optional
        Name of the output, the commanded gradient [T/m].

    %(static_block)s
    """
    import control

    table = GainTable(reference, gains)

    def outfcn(t, x, u, params):
        u0, x1, x2, x3, x4, k1, k2, k3, k4 = table(t).tolist()  # plain floats from here
        p1, p2, v1, v2 = u.tolist() if isinstance(u, np.ndarray) else (float(v) for v in u)
        return np.array([u0 + (k1 * (p1 - x1) + k2 * (p2 - x2) + k3 * (v1 - x3)
                               + k4 * (v2 - x4))])

    return control.NonlinearIOSystem(None, outfcn, inputs=list(inputs), outputs=[output],
                                     name=name)


@_DOCS
def saturation_system(u_max: float | None, *, name: str = "saturation",
                      input: str = "u_cmd", output: str = "u"):
    """The actuator limit of Section VI as a static block.

    For a scalar input the time scaling ``u_a = u / max(1, |u| / u_max)`` is
    the clip to ``[-u_max, u_max]``; ``u_max = None`` gives a pass-through.

    Parameters
    ----------
    u_max : float or None
        Actuator limit [T/m], > 0; None for no limit.
    name : str, optional
        Block name.
    input : str, optional
        Name of the input, the commanded gradient [T/m].
    output : str, optional
        Name of the output, the applied gradient [T/m].

    %(static_block)s
    """
    import control

    def outfcn(t, x, u, params):
        u = float(u[0])  # one input: plain floats (called per solver step)
        if u_max is None:
            return np.array([u])
        return np.array([u / max(1.0, abs(u) / u_max)])

    return control.NonlinearIOSystem(None, outfcn, inputs=[input], outputs=[output], name=name)
