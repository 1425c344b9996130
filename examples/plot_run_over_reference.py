"""
Plotting a run over its reference
=================================

One EKF-fed run of sim1, three views: :func:`lti_microbots.reports.closed_loop.plot_run`
(gap, positions, velocities, input, real over reference), a tracking view from
python-control (:func:`lti_microbots.engine.responses.tracking_response`:
``.plot(overlay_traces=True)`` puts p1 over p1_ref), and the estimate against
the truth.
"""

import tempfile
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.image import imread

from lti_microbots import load_scenario
from lti_microbots.engine.responses import tracking_response
from lti_microbots.reports.closed_loop import plot_run
from lti_microbots.studies.closed_loop import run_closed_loop

s = (load_scenario("sim1").with_controller(kind="tvlqr")
     .with_simulation(duration=1.0, sample_time=0.01, stats_window=(0.5, 1.0)))
run = run_closed_loop(s, observer="ekf", measure="positions")
r = run.result
print(r.verdict, "-", r.summary()["final_position_error"] * 1e3, "mm")

# 1. the report's figure (a PNG file), shown here
png = plot_run(s, r, Path(tempfile.mkdtemp()) / "run.png")
fig, ax = plt.subplots(figsize=(5, 7))
ax.imshow(imread(png))
ax.set_axis_off()

# 2. the tracking view of python-control: real and reference as two traces
cplt = tracking_response(r, title="tracking view (python-control)").plot(overlay_traces=True)
for axis, unit in zip(cplt.axes[:, 0], ("m", "m", "m/s", "m/s", "T/m"), strict=False):
    axis.set_ylabel(f"{axis.get_ylabel()} [{unit}]")
cplt.axes[-1, 0].set_xlabel("time t [s]")

# 3. the estimate against the truth
h = run.ekf.history()
m = min(r.t.size, h["x"].shape[0])
fig, axes = plt.subplots(2, 1, sharex=True, figsize=(6.5, 5))
for i, (ax, name) in enumerate(zip(axes, ("p1", "p2"), strict=True)):
    ax.plot(r.t[:m], r.x[:m, i] * 1e3, "k-", label=f"{name} true")
    ax.plot(r.t[:m], h["x"][:m, i] * 1e3, "b--", label=f"{name} EKF estimate")
    ax.fill_between(r.t[:m], (h["x"][:m, i] - 2 * h["sd"][:m, i]) * 1e3,
                    (h["x"][:m, i] + 2 * h["sd"][:m, i]) * 1e3, color="b", alpha=0.2,
                    label="estimate +- 2 sd")
    ax.plot(r.t[:m], r.x_ref[:m, i] * 1e3, "r:", label=f"{name} reference")
    ax.set_ylabel(f"{name} [mm]")
    ax.legend(fontsize=7)
axes[-1].set_xlabel("time t [s]")
axes[0].set_title("estimate vs truth (EKF on positions)")
fig.tight_layout()
print("estimation RMSE of p1:", f"{np.sqrt(np.mean((h['x'][:m, 0] - r.x[:m, 0])**2)) * 1e3:.3g} mm")
