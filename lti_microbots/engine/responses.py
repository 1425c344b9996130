"""Closed-loop results as python-control's :class:`control.TimeResponseData`.

A :class:`~lti_microbots.engine.simulation.SimulationResult` (one run) or the
mapping of :func:`~lti_microbots.engine.simulation.simulate_batch` (R runs) become a
``TimeResponseData`` with python-control's conventions: signals by time
(``outputs[i, k]`` is signal ``i`` at ``time[k]``), named signals, one trace
per run for a batch, and so ``.plot()`` and ``.to_pandas()`` work.

Signals (SI units):

* states and outputs ``p1 .. pN v1 .. vN`` [m, m/s], the true plant state
  at the samples; with ``reference=True`` the outputs also carry the
  reference ``p1_ref .. vN_ref`` so a plot shows real against reference;
* input ``u`` [T/m], the applied (limited) input held over each period.

A run that stopped early (robots touching) keeps its samples up to the stop
and NaN after it, as the batch arrays do.
"""

from __future__ import annotations

import control
import numpy as np

from ..model.row import state_names

__all__ = ["result_response", "batch_response", "tracking_response"]


def _labels(width: int, reference: bool) -> tuple[list, list]:
    """State names ``p1..pN v1..vN`` and, with ``reference``, ``p1_ref ...`` after them."""
    names = state_names(width // 2)
    return names, names + ([f"{n}_ref" for n in names] if reference else [])


def result_response(result, *, reference: bool = True, title: str | None = None
                    ) -> control.TimeResponseData:
    """One closed-loop run as a :class:`control.TimeResponseData`.

    Parameters
    ----------
    result : SimulationResult
        The run (:func:`lti_microbots.engine.simulation.simulate`).
    reference : bool, optional
        Also output the reference state (``p1_ref`` ... ``v2_ref``). Default True.
    title : str, optional
        Title of the response (shown by ``.plot()``).

    Returns
    -------
    control.TimeResponseData
        ``time`` [s] the sample times reached; ``states`` (4, M); ``outputs``
        (4, M) or (8, M) with the reference; ``inputs`` (1, M) the applied
        ``u`` [T/m]. ``success`` is ``result.completed`` and ``message`` its
        message.

    Examples
    --------
    >>> from lti_microbots import load_scenario
    >>> from lti_microbots.engine.simulation import simulate
    >>> resp = simulate(load_scenario("sim1"), seed=0).to_time_response()
    >>> resp.output_labels[:4], resp.input_labels
    (['p1', 'p2', 'v1', 'v2'], ['u'])
    """
    x = np.asarray(result.x, float).T
    outputs = np.vstack([x, np.asarray(result.x_ref, float).T]) if reference else x
    names, labels = _labels(x.shape[0], reference)
    return control.TimeResponseData(
        np.asarray(result.t, float), outputs, states=x,
        inputs=np.asarray(result.u, float)[np.newaxis, :],
        output_labels=labels, state_labels=names, input_labels=["u"],
        title=title, sysname="closed_loop", issiso=False,
        success=bool(result.completed), message=result.message)


def tracking_response(result, *, title: str | None = None) -> control.TimeResponseData:
    """One run and its reference as two traces of the same signals, for ``.plot()``.

    ``tracking_response(r).plot(overlay_traces=True)`` draws p1 over p1_ref (and
    p2, v1, v2 over theirs) on the same axes, real against reference;
    :func:`result_response` puts ``p1`` and ``p1_ref`` on separate axes
    (they are different signals there).

    Parameters
    ----------
    result : SimulationResult
        The run.
    title : str, optional
        Title of the response.

    Returns
    -------
    control.TimeResponseData
        ``outputs`` (2N, 2, M) [m, m/s]: trace 0 ``real``, trace 1
        ``reference``; ``inputs`` (1, 2, M) the applied ``u`` and the reference
        ``u_r`` [T/m] (``u`` twice when the run has no ``u_ref``).
    """
    x = np.asarray(result.x, float).T
    xr = np.asarray(result.x_ref, float).T
    u = np.asarray(result.u, float)
    ur = u if getattr(result, "u_ref", None) is None else np.asarray(result.u_ref, float)
    return control.TimeResponseData(
        np.asarray(result.t, float), np.stack([x, xr], axis=1),
        inputs=np.stack([u, ur])[np.newaxis], output_labels=_labels(x.shape[0], False)[0],
        input_labels=["u"], trace_labels=["real", "reference"], trace_types=["run"] * 2,
        title=title,
        sysname="closed_loop", issiso=False, success=bool(result.completed),
        message=result.message)


def batch_response(plan, batch: dict, *, reference: bool = True,
                   trace_labels=None, title: str | None = None) -> control.TimeResponseData:
    """R closed-loop runs as one multi-trace :class:`control.TimeResponseData`.

    Parameters
    ----------
    plan : LoopPlan
        The plan the runs shared (its sample grid ``plan.t`` [s] and reference
        ``plan.x_ref``).
    batch : dict
        What :func:`lti_microbots.engine.simulation.simulate_batch` returned: ``x``
        (R, N, 4), ``u`` (R, N), ``alive_until`` (R,), ``status``.
    reference : bool, optional
        Also output the reference state on every trace. Default True.
    trace_labels : list of str, optional
        One label per run; default ``run 0``, ``run 1``, ...
    title : str, optional
        Title of the response.

    Returns
    -------
    control.TimeResponseData
        ``outputs`` (4 or 8, R, N), ``states`` (4, R, N), ``inputs`` (1, R, N);
        NaN after a run stopped. ``success`` is True when every run completed;
        ``message`` lists the runs that did not.
    """
    t = np.asarray(plan.t, float)
    x = np.asarray(batch["x"], float)                 # (R, T, 2N)
    R = x.shape[0]
    states = np.moveaxis(x, 2, 0)                     # (2N, R, T)
    outputs = states
    if reference:
        ref = np.broadcast_to(np.asarray(plan.x_ref, float).T[:, np.newaxis, :], states.shape)
        outputs = np.concatenate([states, ref], axis=0)
    alive = np.asarray(batch["alive_until"])
    status = list(batch.get("status", []))
    failed = [f"run {r}: {status[r] if r < len(status) else 'stopped'}"
              for r in range(R) if alive[r] < t.size]
    names, labels = _labels(states.shape[0], reference)
    return control.TimeResponseData(
        t, outputs, states=states, inputs=np.asarray(batch["u"], float)[np.newaxis, :, :],
        output_labels=labels, state_labels=names, input_labels=["u"],
        multi_trace=True, trace_labels=list(trace_labels) if trace_labels is not None
        else [f"run {r}" for r in range(R)], title=title, sysname="closed_loop",
        issiso=False, success=not failed, message="; ".join(failed) or "all runs completed")
