"""
A block diagram with ``control.interconnect``
=============================================

The sampled-data loop of sim1 built from python-control blocks joined by
signal name: the sampled plant (inputs ``u vf w[i]``, outputs ``y[i]`` and
``p1 p2 v1 v2``), the tvlqr controller (``y[i]`` to ``u_cmd``) and the
saturation (``u_cmd`` to ``u``). :func:`control.interconnect` closes the
loop; :func:`control.input_output_response` simulates it, and the engine's
own run of the same loop lies on top of it.
"""

import control
import matplotlib.pyplot as plt
import numpy as np

from lti_microbots import load_scenario
from lti_microbots.blocks.sampled import (
    controller_block,
    sampled_plant_system,
    sampled_saturation_system,
)
from lti_microbots.engine.simulation import prepare_loop, simulate
from lti_microbots.estimation.measurement import measurement_model

s = (load_scenario("sim1").with_controller(kind="tvlqr")
     .with_simulation(duration=0.5, sample_time=0.01, noise_std=0.0, stats_window=(0.0, 0.5)))
plan = prepare_loop(s)
Ts = plan.sample_time
plant = sampled_plant_system(s.coefficients, measurement_model("full", 1.0), Ts)
ctrl = controller_block(plan, inputs=[f"y[{i}]" for i in range(4)])
sat = sampled_saturation_system(plan.u_max, Ts)
loop = control.interconnect([plant, ctrl, sat], inputs=[f"w[{i}]" for i in range(4)] + ["vf"],
                            outputs=["p1", "p2", "v1", "v2", "u"], name="loop")
print(loop.ninputs, "inputs:", loop.input_labels)
print(loop.noutputs, "outputs:", loop.output_labels)

resp = control.input_output_response(loop, plan.t, 0.0, np.asarray(s.simulation.x0))
engine = simulate(s, plan=plan)
print("engine run:", engine.verdict)
print(f"max |p1 (interconnect) - p1 (engine)| = "
      f"{np.max(np.abs(resp.outputs[0] - engine.x[:, 0])) * 1e3:.3g} mm")

fig, ax = plt.subplots(figsize=(6.5, 3.8))
ax.plot(plan.t, resp.outputs[0] * 1e3, "k-", label="p1, interconnect")
ax.plot(plan.t, engine.x[:, 0] * 1e3, "y:", lw=3, label="p1, engine")
ax.plot(plan.t, plan.x_ref[:, 0] * 1e3, "r--", label="p1 reference")
ax.plot(plan.t, resp.outputs[1] * 1e3, "b-", label="p2, interconnect")
ax.plot(plan.t, plan.x_ref[:, 1] * 1e3, "c--", label="p2 reference")
ax.set_xlabel("time t [s]")
ax.set_ylabel("position [mm]")
ax.set_title("sim1, tvlqr at Ts = 10 ms: block diagram vs engine (real vs reference)")
ax.legend(fontsize=7)
fig.tight_layout()
