"""
Full-state feedback vs EKF feedback
===================================

The same tvlqr law at Ts = 10 ms fed back either the noisy full state or
the estimate of an extended Kalman filter that sees the positions only.
Each run states its verdict; the figure shows both against the reference.
"""

import matplotlib.pyplot as plt

from lti_microbots import load_scenario
from lti_microbots.reports.closed_loop import run_label
from lti_microbots.studies.closed_loop import run_closed_loop

s = (load_scenario("sim1").with_controller(kind="tvlqr")
     .with_simulation(duration=1.5, sample_time=0.01, stats_window=(1.0, 1.5)))
runs = {"full state": run_closed_loop(s, observer="none"),
        "EKF on positions": run_closed_loop(s, observer="ekf", measure="positions")}
for run in runs.values():
    r = run.result
    print(f"{run_label(s, r)}: {r.verdict}, final max |p_i - p_ri| = "
          f"{r.summary()['final_position_error'] * 1e3:.3g} mm, loop exponent "
          f"{run.exponent:.3g} 1/s ({run.exponent_of})")

fig, ax = plt.subplots(figsize=(6.5, 3.8))
ref = runs["full state"].result
ax.plot(ref.t, ref.x_ref[:, 0] * 1e3, "r--", lw=1.5, label="p1 reference")
for (name, run), style in zip(runs.items(), ("k-", "b-"), strict=True):
    ax.plot(run.result.t, run.result.x[:, 0] * 1e3, style, lw=1, label=f"p1, {name}")
ax.set_xlabel("time t [s]")
ax.set_ylabel("position p1 [mm]")
ax.set_title("tvlqr at Ts = 10 ms: full-state vs EKF feedback (real vs reference)")
ax.legend(fontsize=7)
fig.tight_layout()
