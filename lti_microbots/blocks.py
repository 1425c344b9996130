"""Discrete-time python-control blocks of the kernel's controllers and estimators.

Thin wrappers: each block runs the same objects as the kernel
(:class:`~lti_microbots.controllers.GainScheduleController`,
:class:`~lti_microbots.controllers.KalmanEstimator`), so an ``interconnect`` of
them gives the kernel's numbers (tested). Signals: estimates ``hat_p1 hat_p2
hat_v1 hat_v2``, measurements ``y[i]``, applied input ``u``; ``dt`` is the
controller period. They compose with :func:`lti_microbots.observer.sampled_plant_system`.

* :func:`controller_block`: the controller of any plan (backstepping, tvlqr,
  lqg's law), saturation included, with the integral state when the plan has
  integral action;
* :func:`kalman_block`: the lqg filter of a plan;
* :func:`lqg_loop_system`: sampled plant -> Kalman filter -> controller -> plant.
"""

from __future__ import annotations

import numpy as np

from .kernel import saturate
from .observer import measurement_model, sampled_plant_system
from .plant import STATE_NAMES
from .simulation import LoopPlan, loop_controller, loop_estimator

__all__ = ["controller_block", "kalman_block", "kalman_x0", "lqg_loop_system"]

HAT = [f"hat_{s}" for s in STATE_NAMES]


def _sample(plan: LoopPlan, t) -> int:
    return min(int(round(float(t) / plan.sample_time)), plan.t.size - 1)


def controller_block(plan: LoopPlan, *, name: str = "controller", inputs=None):
    """The plan's control law with the limit, as a ``dt = Ts`` python-control block.

    Inputs the estimate (``hat_p1 ... hat_v2`` by default); output the applied
    input ``u`` [T/m]. State: the integral ``xi`` [m s] when the plan has integral
    action (frozen while saturated, as in the kernel), else none.
    """
    import control

    law = loop_controller(plan)
    law.start(1)
    inputs = list(HAT if inputs is None else inputs)

    def command(t, x, u):
        k = _sample(plan, t)
        if law.integral:
            law.xi = float(x[0])
        v = law.command(k, [float(z) for z in np.asarray(u, float)])
        return k, saturate(float(v), plan.u_max)

    def outfcn(t, x, u, params):
        return np.array([command(t, x, u)[1][0]])

    if not law.integral:
        return control.NonlinearIOSystem(None, outfcn, inputs=inputs, outputs=["u"],
                                         dt=plan.sample_time, name=name)

    def updfcn(t, x, u, params):
        k, (_, sat) = command(t, x, u)
        law.applied(k, 0.0, sat)
        return np.array([law.xi])

    return control.NonlinearIOSystem(updfcn, outfcn, inputs=inputs, outputs=["u"],
                                     states=["xi"], dt=plan.sample_time, name=name)


def kalman_block(plan: LoopPlan, *, name: str = "kalman", substeps: int = 4):
    """The lqg Kalman filter of ``plan`` as a ``dt = Ts`` block.

    Inputs the measurements ``y[0..p-1]`` and the applied input ``u``; outputs
    the posterior estimate ``hat_p1 ... hat_v2`` at the current sample (direct
    feedthrough from ``y``, none from ``u``). States: the prior deviation from
    the reference ``e[0..3]`` (initial state :func:`numpy.zeros` plus
    ``x_prior - x_r(0)``: use ``kalman_x0(plan)``).
    """
    import control

    if plan.estimator is None:
        raise ValueError("the plan has no Kalman filter (plan.kind must be 'lqg')")
    est = loop_estimator(plan, substeps=substeps)
    p = plan.estimator["H"].shape[0]

    def posterior(t, x, u):
        est.e = np.asarray(x, float)[None].copy()
        k = _sample(plan, t)
        return k, est.update(k, np.asarray(u[:p], float)[None])

    def outfcn(t, x, u, params):
        return posterior(t, x, u)[1][0]

    def updfcn(t, x, u, params):
        k, _ = posterior(t, x, u)
        if k < plan.t.size - 1:
            est.predict(k, np.array([float(u[p])]))
        return est.e[0].copy()

    return control.NonlinearIOSystem(
        updfcn, outfcn, inputs=[f"y[{i}]" for i in range(p)] + ["u"], outputs=HAT,
        states=[f"e[{i}]" for i in range(4)], dt=plan.sample_time, name=name)


def kalman_x0(plan: LoopPlan) -> np.ndarray:
    """Initial state of :func:`kalman_block`: the prior mean minus x_r(0)."""
    return np.asarray(plan.estimator["x_prior"], float) - plan.x_ref[0]


def lqg_loop_system(plan: LoopPlan, coefficients, *, substeps: int = 4,
                    name: str = "lqg_loop"):
    """Sampled plant -> Kalman filter -> controller -> plant, by ``control.interconnect``.

    External inputs the measurement noise ``w[i]``; outputs the true state
    ``p1 p2 v1 v2``, the estimate ``hat_*`` and ``u``. Returns ``(system,
    X0_of(x0))`` with ``X0_of`` building the initial state from the true x0.
    """
    import control

    e = plan.estimator
    if e is None:
        raise ValueError("the plan has no Kalman filter (plan.kind must be 'lqg')")
    model = measurement_model(e["measure"], list(e["std"]))
    plant = sampled_plant_system(coefficients, model, plan.sample_time, substeps=substeps)
    kf = kalman_block(plan, substeps=substeps)
    ctrl = controller_block(plan)
    p = model.p
    loop = control.interconnect(
        [plant, kf, ctrl], inputs=[f"w[{i}]" for i in range(p)],
        outputs=list(STATE_NAMES) + HAT + ["u"], name=name)
    n_ctrl = 1 if plan.K_int is not None else 0

    def x0_of(x0):
        return np.concatenate([np.asarray(x0, float), kalman_x0(plan), np.zeros(n_ctrl)])

    return loop, x0_of

