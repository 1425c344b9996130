"""Reports of one EKF run: estimation figures (RMSE, NEES, NIS), the CSV and the plot."""

from __future__ import annotations

import csv

import numpy as np

from ..estimation.ekf import TwoRobotEKF
from ..model.plant import STATE_NAMES
from .outputs import agg_figure, atomic_open, output_path, prepare_out, save_figure

__all__ = ["plot_estimates", "write_estimate_files"]


def plot_estimates(t, x, x_hat, sd, path, *, title: str = "", zoom: float | None = None) -> None:
    """Estimate vs truth with the 3-sigma band (left: first ``zoom`` s; right: the error).

    Parameters
    ----------
    t : array_like (M,)
        Sample times [s].
    x : array_like (M, 4)
        True states [m, m, m/s, m/s].
    x_hat : array_like (M, 4)
        Estimates [m, m, m/s, m/s].
    sd : array_like (M, 4)
        Their std [m, m, m/s, m/s].
    path : str or Path
        PNG file to write.
    title : str, optional
        Title of the left column.
    zoom : float, optional
        Length [s] of the left column's window (default the whole run).
    """
    labels = ("p1 [mm]", "p2 [mm]", "v1 [mm/s]", "v2 [mm/s]")
    fig = agg_figure((11, 9))
    axes = fig.subplots(4, 2, sharex="col")
    zoom = t[-1] if zoom is None else zoom
    z = t <= zoom + 1e-12
    for i in range(4):
        ax = axes[i, 0]
        ax.plot(t[z], x[z, i] * 1e3, "k-", lw=1.0, label="truth")
        ax.plot(t[z], x_hat[z, i] * 1e3, "r-", lw=0.8, label="estimate")
        ax.fill_between(t[z], (x_hat[z, i] - 3 * sd[z, i]) * 1e3,
                        (x_hat[z, i] + 3 * sd[z, i]) * 1e3, color="r", alpha=0.2,
                        label="estimate ± 3 sigma")
        ax.set_ylabel(labels[i])
        ax = axes[i, 1]
        e = (x_hat[:, i] - x[:, i]) * 1e3
        ax.plot(t, e, "k-", lw=0.5, label="estimate - truth")
        ax.fill_between(t, -3 * sd[:, i] * 1e3, 3 * sd[:, i] * 1e3, color="r", alpha=0.2,
                        label="± 3 sigma")
        lim = 3 * np.nanmedian(sd[t >= min(t[-1] * 0.5, 1.0), i]) * 1e3 * 3
        if np.isfinite(lim) and lim > 0:
            ax.set_ylim(-lim, lim)
    axes[0, 0].set_title(f"{title}: first {zoom:.3g} s")
    axes[0, 1].set_title("estimation error (3-sigma band)")
    axes[-1, 0].set_xlabel("t [s]")
    axes[-1, 1].set_xlabel("t [s]")
    for a in axes.ravel():
        a.grid(alpha=0.3)
    axes[0, 0].legend(fontsize=7)
    axes[0, 1].legend(fontsize=7)
    fig.tight_layout()
    save_figure(fig, path, dpi=100)


def write_estimate_files(scenario, result, ekf: TwoRobotEKF, out, *,
                         stem: str | None = None) -> list:
    """CSV of the estimates and their std, and the estimate-vs-truth plot, into ``out``.

    Parameters
    ----------
    scenario : Scenario
        Gives the file names.
    result : SimulationResult
        The run.
    ekf : TwoRobotEKF
        The filter that ran in it.
    out : str or Path
        Output directory (created).
    stem : str, optional
        File stem (default the scenario's name; ``simulate`` passes
        :func:`lti_microbots.reports.closed_loop.run_stem`).

    Returns
    -------
    list of Path
        The CSV (SI units in the column names) and the PNG.
    """
    out = prepare_out(out)
    stem = scenario.name if stem is None else stem
    h = ekf.history()
    m = min(result.t.size, h["x"].shape[0])
    n = ekf.design.n
    names = list(STATE_NAMES) + (["vf"] if n == 5 else [])
    path = output_path(out, stem, "estimates", "csv")
    with atomic_open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        units = ["m", "m", "m_s", "m_s", "m_s"][:n]  # SI, as the simulation CSV
        w.writerow(["t_s"] + [f"{s}_hat_{u}" for s, u in zip(names, units, strict=True)]
                   + [f"{s}_sd_{u}" for s, u in zip(names, units, strict=True)] + ["nis_1"])
        for k in range(m):
            w.writerow([f"{result.t[k]:.9g}", *(f"{v:.12g}" for v in h["x"][k]),
                        *(f"{v:.6g}" for v in h["sd"][k]), f"{h['nis'][k]:.6g}"])
    png = output_path(out, stem, "estimates", "png")
    plot_estimates(result.t[:m], result.x[:m], h["x"][:m, :4], h["sd"][:m, :4], png,
                   title=f"{scenario.name}: {result.extra.get('controller', '')} behind the EKF "
                         f"on '{ekf.design.measurement.name}' ({result.verdict})",
                   zoom=min(0.3, float(result.t[m - 1])))
    return [path, png]
