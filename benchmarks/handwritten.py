"""A careful hand-written python-control loop of sim1's continuous closed loop (the yardstick).

What a python-control user would write for plant (6) + the backstepping law (23) +
the clip of Section VI, without this package's blocks: the reference x_r, u_r and
the gain row K precomputed once on a grid and linearly interpolated (``np.interp``)
inside one :class:`control.NonlinearIOSystem` whose update function is the whole
loop in plain floats. ``benchmarks/test_speed.py`` times it against
``control.input_output_response(closed_loop_system(s, ref), ...)``.
"""

from __future__ import annotations

import numpy as np


def handwritten_loop(scenario, reference, *, grid_step: float = 1e-4):
    """The continuous sim1 loop as one python-control block, gains interpolated on a grid.

    Parameters
    ----------
    scenario : lti_microbots.scenario.load.Scenario
        Coefficients, gains, u_max.
    reference : lti_microbots.planning.trajectory.Reference
        The planned reference.
    grid_step : float, optional
        Spacing of the precomputed grid [s] (default 0.1 ms).

    Returns
    -------
    control.NonlinearIOSystem
        Input ``vf`` [m/s], states and outputs ``p1 p2 v1 v2`` [m, m, m/s, m/s].
    """
    import control

    from lti_microbots.controllers.backstepping import gain_schedule

    c = scenario.coefficients
    tg = np.arange(int(round(reference.duration / grid_step)) + 1) * grid_step
    sched = gain_schedule(reference, scenario.controller.gains, tg)
    table = np.column_stack([sched.u_ref, sched.x_ref, sched.K])  # (N, 9)
    a1, a2 = c.a
    al1, al2 = c.alpha
    e1, e2 = c.e
    u_max = scenario.controller.u_max
    h, last = grid_step, tg.size - 2

    def updfcn(t, x, u, params):
        j = min(max(int(t / h), 0), last)  # np.interp by hand: one index, one weight
        w = t / h - j
        r = table[j] + w * (table[j + 1] - table[j])
        p1, p2, v1, v2 = x
        uc = r[0] + (r[5] * (p1 - r[1]) + r[6] * (p2 - r[2]) + r[7] * (v1 - r[3])
                     + r[8] * (v2 - r[4]))
        ua = uc / max(1.0, abs(uc) / u_max)
        g = (p1 - p2) ** -4
        vf = u[0]
        return [v1, v2, -a1 * (v1 - vf) - e1 * g + al1 * ua, -a2 * (v2 - vf) + e2 * g + al2 * ua]

    return control.NonlinearIOSystem(updfcn, None, inputs=["vf"], states=4,
                                     outputs=["p1", "p2", "v1", "v2"], name="handwritten")
