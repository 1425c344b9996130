"""
A controllability report along your own trajectory
==================================================

Proposition 1 along a gap of our choosing: f(t) closes from 12 mm to 9 mm
and back. Along the planned reference: det Gamma(t) (Silverman-Meadows
recursion and the closed form (13)), conditions C1-C3 and the finite-horizon
controllability Gramian with its resolved eigenvalues.
"""

import matplotlib.pyplot as plt
import numpy as np

from lti_microbots import analyze_controllability, load_scenario, plan_reference

c = load_scenario("sim1").coefficients
ref = plan_reference(c, "1e-3*(10.5 + 1.5*cos(pi*t))", x1_0=5e-3, v1_0=0.0, duration=2.0,
                     u_max=0.2)
print("planner warnings:", ref.warnings or "none")
res = analyze_controllability(ref, 201)
for key in ("C1", "C2", "C3"):
    print(key, "holds" if res.conditions.satisfied[key] else "FAILS", "-",
          res.conditions.reasons[key])
g = res.gramian
print("Gramian eigenvalues:", ", ".join(g.eigenvalue_texts()))
print("condition number:", g.condition_text())

fig, (ax0, ax1) = plt.subplots(2, 1, sharex=True, figsize=(6.5, 5))
ax0.plot(res.t, (ref.state(res.t)[:, 0] - ref.state(res.t)[:, 1]) * 1e3, "k-",
         label="reference gap f(t)")
for gc in res.critical_gaps if isinstance(res.critical_gaps, list) else []:
    ax0.axhline(gc * 1e3, color="r", ls=":", label="critical gap (9)")
ax0.set_ylabel("gap [mm]")
ax0.legend(fontsize=7)
ax1.semilogy(res.t, np.abs(res.det), "k-", label="|det Gamma| Silverman-Meadows")
ax1.semilogy(res.t, np.abs(res.det_closed_form), "y:", lw=3, label="|det Gamma| (13)")
ax1.set_ylabel("|det Gamma(t)| [SI]")
ax1.set_xlabel("time t [s]")
ax1.legend(fontsize=7)
ax0.set_title("Proposition 1 along our own gap: C1-C3 "
              + ("hold" if all(res.conditions.satisfied.values()) else "fail"))
fig.tight_layout()
