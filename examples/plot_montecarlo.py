"""
A Monte Carlo study
===================

Eight sim1 loops (tvlqr at Ts = 10 ms, 2.5 s, the reference planned from
where the robots start) on plants whose physical parameters are drawn with a
2 % spread: the success rate with its 95 % interval, the verdict of every
run, and the final position errors against the 1 mm rule.
"""

import matplotlib.pyplot as plt
import numpy as np

from lti_microbots import load_scenario, run_study

s = (load_scenario("sim1").with_reference(start="measured").with_controller(kind="tvlqr")
     .with_simulation(duration=2.5, sample_time=0.01, stats_window=(2.0, 2.5)))
study = run_study(s, 8, 0.02, seed=1)
lo, hi = study.success_interval
print(f"success rate {100 * study.success_rate:.0f} % (95 % interval {100 * lo:.0f} to "
      f"{100 * hi:.0f} %); verdicts: {study.verdicts}")
fe = np.max(np.abs(study.outputs["final_error"][:, :2]), axis=1)

fig, ax = plt.subplots(figsize=(6.5, 3.5))
ax.semilogy(np.arange(fe.size), fe * 1e3, "ko", label="run")
ax.axhline(1.0, color="r", ls="--", label="success bound 1 mm")
ax.set_xlabel("run index")
ax.set_ylabel("final max |p_i - p_ri| [mm]")
ax.set_title(f"Monte Carlo, spread 2 %: success {100 * study.success_rate:.0f} %")
ax.legend(fontsize=7)
fig.tight_layout()
