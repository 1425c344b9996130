"""The kernel's objects of a loop plan: its controller and its estimator.

A :class:`~lti_microbots.controllers.plan.LoopPlan` (made by its kind's plan
builder, :mod:`lti_microbots.controllers.registry`) holds what depends only on
time; :func:`loop_objects` turns it into the kernel's controller and
estimator protocol objects (:mod:`lti_microbots.engine.kernel`): the kind's
``runner`` when it has one (the adaptive loop couples them), otherwise the
plan's gain schedule (:func:`loop_controller`) and the estimator its estimator
plan builds (:func:`loop_estimator`). The python-control blocks of
:mod:`lti_microbots.blocks` and the engine both use these.
"""

from __future__ import annotations

from ..controllers.plan import LoopPlan
from ..controllers.registry import get_kind
from ..controllers.schedule import GainScheduleController

__all__ = ["LoopPlan", "loop_controller", "plan_controller", "loop_estimator", "loop_objects"]


def loop_controller(plan: LoopPlan) -> GainScheduleController:
    """The gain-schedule controller of ``plan`` (its feedforward, rows and integral action).

    Parameters
    ----------
    plan : LoopPlan
        The plan; its feedforward, reference, gains ``K`` and integral row are
        read, nothing else.

    Returns
    -------
    GainScheduleController
        The kernel's controller (output ``u_cmd`` [T/m]).
    """
    return GainScheduleController(plan.feedforward, plan.x_ref, plan.K, K_int=plan.K_int,
                                  int_row=plan.int_row, sample_time=plan.sample_time)


def plan_controller(plan: LoopPlan, *, substeps: int = 4):
    """The kernel's controller of ``plan`` alone (for an estimator the caller supplies).

    A kind whose ``runner`` makes its own controller and has no estimator plan
    (``nmpc``) runs that controller; otherwise the plan's gain schedule
    (:func:`loop_controller`; the adaptive kind's schedule without its filter).

    Parameters
    ----------
    plan : LoopPlan
        The plan.
    substeps : int, optional
        Passed to the kind's runner.

    Returns
    -------
    object
        The kernel's controller.
    """
    kind = get_kind(plan.kind)
    if kind.runner is not None and plan.estimator is None:
        return kind.call("runner", plan, substeps)[0]
    return loop_controller(plan)


def loop_estimator(plan: LoopPlan, *, substeps: int = 4):
    """The estimator of ``plan`` (its estimator plan's), or None for full-state feedback.

    Parameters
    ----------
    plan : LoopPlan
        The plan (``plan.estimator`` builds the filter).
    substeps : int, optional
        ETDRK4 steps per period of the filter's prediction.

    Returns
    -------
    object or None
        The kernel's estimator, or None.
    """
    return None if plan.estimator is None else plan.estimator.build(plan, substeps=substeps)


def loop_objects(plan: LoopPlan, *, substeps: int = 4):
    """The kernel's controller and estimator of ``plan``, as its kind builds them.

    Parameters
    ----------
    plan : LoopPlan
        The plan.
    substeps : int, optional
        ETDRK4 steps per period of the filter's prediction.

    Returns
    -------
    controller : object
        The kernel's controller.
    estimator : object or None
        The kernel's estimator (None: full-state feedback).
    """
    kind = get_kind(plan.kind)
    if kind.runner is not None:
        return kind.call("runner", plan, substeps)
    return loop_controller(plan), loop_estimator(plan, substeps=substeps)
