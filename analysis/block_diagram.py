"""Block-diagram example: plant, backstepping controller and actuator limit with interconnect.

Builds the closed loop of paper Section V from named python-control blocks
(plant (6), controller (23) with u_r of (16), saturation of Section VI),
simulates it with ``control.input_output_response``, and compares it with
the toolbox's sampled-data engine at two controller periods. Writes a PNG
and prints the largest position differences.

Run: ``python analysis/block_diagram.py [--scenario sim1] [--duration 0.5] [--out reports]``
"""

from __future__ import annotations

import argparse
from pathlib import Path

import control
import matplotlib
import numpy as np

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from lti_microbots import load_scenario, plant_system  # noqa: E402
from lti_microbots.controllers.backstepping import controller_system, saturation_system  # noqa: E402
from lti_microbots.engine.simulation import prepare_loop, simulate  # noqa: E402
from lti_microbots.planning.trajectory import plan_reference  # noqa: E402
from lti_microbots.reports.outputs import command_recorded, save_figure, script_command  # noqa: E402


def build_loop(scenario, reference):
    """plant + controller + saturation, connected by signal names."""
    plant = plant_system(scenario.coefficients, name="plant")
    ctrl = controller_system(reference, scenario.controller.gains, name="controller")
    sat = saturation_system(scenario.controller.u_max, name="saturation")
    return control.interconnect([plant, ctrl, sat], inputs=["vf"],
                                outputs=["p1", "p2", "v1", "v2", "u"], name="closed_loop")


def main(argv=None) -> dict:
    """Run the script with ``argv`` (default ``sys.argv[1:]``); the files it writes name it.

    Every Markdown, JSON and PNG file is written through :mod:`lti_microbots.reports.outputs`
    (atomically, with the provenance line of :mod:`lti_microbots.base.provenance` naming
    ``python analysis/block_diagram.py ARGS``).
    """
    with command_recorded(script_command("analysis/block_diagram.py", argv)):
        return _main(argv)


def _main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="sim1")
    parser.add_argument("--duration", type=float, default=0.5)
    parser.add_argument("--points", type=int, default=101)
    parser.add_argument("--out", default="reports")
    args = parser.parse_args(argv)

    s = load_scenario(args.scenario)
    T = args.duration
    ref = plan_reference(s.coefficients, s.gap, x1_0=s.reference.x1, v1_0=s.reference.v1,
                         duration=T)
    # start near the reference (0.3 mm, 10 mm/s off): the loop is contracting there
    x0 = ref.state(np.array([0.0]))[0] + np.array([0.3e-3, -0.2e-3, 10e-3, -10e-3])
    s = s.with_simulation(duration=T, stats_window=(0.0, T), x0=tuple(x0))
    loop = build_loop(s, ref)
    print(loop)
    t = np.linspace(0.0, T, args.points)
    resp = control.input_output_response(loop, t, 0.0, X0=list(x0), solve_ivp_method="LSODA",
                                         solve_ivp_kwargs={"rtol": 1e-10, "atol": 1e-13})
    out = {}
    fig, axes = plt.subplots(2, 1, figsize=(7, 6), sharex=True)
    axes[0].plot(t, resp.outputs[0] * 1e3, "k-", label="robot 1, continuous (interconnect)")
    axes[0].plot(t, resp.outputs[1] * 1e3, "b-", label="robot 2, continuous (interconnect)")
    axes[0].plot(t, ref.state(t)[:, 0] * 1e3, "r--", label="robot 1 reference")
    axes[0].plot(t, ref.state(t)[:, 1] * 1e3, "c--", label="robot 2 reference")
    for ts, style in ((1e-3, ":"), (1e-4, "-.")):
        r = simulate(s, plan=prepare_loop(s, sample_time=ts, reference=ref), noise_std=0.0)
        idx = np.round(t / ts).astype(int)
        diff = np.max(np.abs(r.x[idx, :2] - resp.outputs[:2].T), axis=1)
        out[ts] = float(diff.max())
        print(f"sampled engine at Ts = {ts:g} s: max position difference "
              f"{diff.max() * 1e6:.3g} um over {T:g} s")
        axes[1].semilogy(t, np.maximum(diff, 1e-12) * 1e6, style,
                         label=f"sampled (Ts = {ts * 1e3:g} ms) vs continuous")
    axes[0].set_ylabel("position [mm]")
    axes[0].legend(fontsize=7)
    axes[1].set_ylabel("|difference| [um]")
    axes[1].set_xlabel("time t [s]")
    axes[1].legend(fontsize=7)
    for a in axes:
        a.grid(alpha=0.3)
    fig.suptitle(f"{s.name}: block diagram (plant + controller + saturation)")
    fig.tight_layout()
    path = Path(args.out)
    path.mkdir(parents=True, exist_ok=True)
    save_figure(fig, path / f"block_diagram_{s.name}.png", dpi=100)
    plt.close(fig)
    return out


if __name__ == "__main__":
    main()
