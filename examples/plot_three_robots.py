"""
Three robots under one input
============================

A row of three robots (radius and magnetic ratio growing towards the back)
opens every gap by 1 mm in 1 s under one shared gradient (at most 0.5 T/m): the maneuver is
planned as a piecewise-constant input (:func:`lti_microbots.plan_maneuver`),
then tracked from an initial state off the plan by the sampled TV-LQR.
"""

import matplotlib.pyplot as plt
import numpy as np

from lti_microbots import scenario_from_text
from lti_microbots.engine.simulation import track_maneuver
from lti_microbots.planning.maneuver import plan_maneuver

s = scenario_from_text("""
name = "row3-small"
[design]
radius = [0.30e-3, 0.36e-3, 0.42e-3]
magnetic_ratio = [0.6, 0.8, 0.97]
magnetization = 1.23e6
wall_ratio = [0.5, 0.5, 0.5]
viscosity = 0.0211
[maneuver]
positions = [0.0, -15e-3, -30e-3]
gap_change = 1e-3
duration = 1.0
intervals = 10
margin = 1e-4
""")
plan = plan_maneuver(s.row, s.maneuver, u_max=0.5, warm_start="constant",
                     raise_on_failure=False)
print("maneuver:", "met" if plan.success else "NOT met", "-", plan.message)
x0 = np.array([0.0, -15e-3, -30e-3, 0.02, 0.02, 0.02])  # velocities off the plan [m/s]
tr = track_maneuver(plan, x0, sample_time=1e-2, position_scale=1e-4)
print(f"TV-LQR tracking: final max |p_i - p_ri| = {tr.final_position_error * 1e6:.3g} um")

fig, ax = plt.subplots(figsize=(6.5, 3.8))
for i, col in enumerate("kbg"):
    ax.plot(tr.t, (tr.x[:, i] - tr.x[0, i]) * 1e3, col + "-", label=f"robot {i + 1} real")
    ax.plot(tr.t, (tr.x_ref[:, i] - tr.x_ref[0, i]) * 1e3, col + "--", lw=1,
            label=f"robot {i + 1} plan")
ax.set_xlabel("time t [s]")
ax.set_ylabel("displacement p_i(t) - p_i(0) [mm]")
ax.set_title("three robots, one input: tracked (solid) vs planned (dashed)")
ax.legend(fontsize=7, ncol=2)
fig.tight_layout()
