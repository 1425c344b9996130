"""Benchmarks of issue 21 ("speed where users wait"), run by ``python benchmarks/run.py``.

pytest-benchmark, not asv: these rows time one checkout (or, with
``--source``, another tree of the package, the "before" of a change) in this
environment, three rounds each, median reported; asv would build a virtual
environment per commit, which costs more than the suite itself on the
project's shared 2-core machine. Not part of the test suite (``testpaths`` is
``tests``): timings are measured here, never asserted.

Rows: each command of the issue's table as a subprocess (start-up
included), ``control.input_output_response`` of ``closed_loop_system``
against the hand-written loop of :mod:`benchmarks.handwritten`, the batched
Monte Carlo study of 1000 noisy sim1 runs, one kernel step per run
(scalar and vector lanes), and a calibration row (a fixed pure-Python loop,
no package code) that shows the machine's own speed and noise at the time.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
ROUNDS = int(os.environ.get("LTI_BENCH_ROUNDS", "3"))
CLI = {
    "help": ["--help"],
    "params": ["params", "sim1"],
    "simulate": ["simulate", "sim1"],
    "controllability": ["controllability", "sim1"],
    "compare": ["compare", "sim1"],
    "reproduce": ["reproduce", "--out", "{tmp}"],
    "plan_row3": ["plan", str(ROOT / "analysis" / "scenarios" / "row3.toml")],
}


def _load() -> float:
    return os.getloadavg()[0]


def _pedantic(benchmark, fn, rounds=ROUNDS):
    loads = []

    def setup():
        loads.append(_load())

    out = benchmark.pedantic(fn, setup=setup, rounds=rounds, iterations=1, warmup_rounds=0)
    benchmark.extra_info["load_before_rounds"] = loads
    return out


def _calibration_loop(n: int = 5_000_000) -> int:
    total = 0
    for i in range(n):
        total += i
    return total


def test_calibration(benchmark):
    """5e6 integer additions in a Python loop: the interpreter's speed on this machine now.

    The CLI rows are interpreter-bound; on a shared VM this loop alone has been
    seen to take from 1x to 2x its best time within minutes, so a row is read
    against the calibration measured in the same run, and its spread (min-max).
    """
    _pedantic(benchmark, _calibration_loop, rounds=max(ROUNDS, 5))


@pytest.mark.parametrize("row", list(CLI))
def test_cli(benchmark, row, tmp_path):
    """One ``python -m lti_microbots ...`` (interpreter start and imports included)."""
    argv = [a.replace("{tmp}", str(tmp_path)) for a in CLI[row]]
    env = dict(os.environ, MPLBACKEND="Agg")

    def run():
        proc = subprocess.run([sys.executable, "-m", "lti_microbots", *argv], env=env,
                              stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        if proc.returncode not in (0, 1, 3):  # 1: a failed computation; 3: ran, not converged
            raise RuntimeError(proc.stderr)

    benchmark.extra_info["command"] = "lti-microbots " + " ".join(CLI[row])
    _pedantic(benchmark, run)


@pytest.fixture(scope="module")
def sim1():
    from lti_microbots.engine.simulation import scenario_reference
    from lti_microbots.scenario.load import load_scenario

    s = load_scenario("sim1")
    return s, scenario_reference(s)


IVP = {"method": "LSODA", "rtol": 1e-8, "atol": 1e-12}
HORIZONS = [0.5, pytest.param(5.0, marks=pytest.mark.long)]


def _response(system, scenario, horizon):
    import control

    T = np.arange(int(round(horizon / 1e-3)) + 1) * 1e-3  # the sample grid, 1 ms
    return control.input_output_response(system, T, np.zeros_like(T),
                                         X0=np.asarray(scenario.simulation.x0),
                                         solve_ivp_kwargs=IVP)


@pytest.mark.parametrize("horizon", HORIZONS)
def test_closed_loop_system_response(benchmark, sim1, horizon):
    """``input_output_response(closed_loop_system(s, ref), T)``, building the loop included."""
    from lti_microbots.engine.simulation import closed_loop_system

    s, ref = sim1
    benchmark.extra_info.update({"horizon_s": horizon, "solver": IVP})
    _pedantic(benchmark, lambda: _response(closed_loop_system(s, ref), s, horizon))


@pytest.mark.parametrize("horizon", HORIZONS)
def test_handwritten_loop_response(benchmark, sim1, horizon):
    """The hand-written loop (gains on a 0.1 ms grid, interpolated), building it included."""
    sys.path.insert(0, str(ROOT))
    from benchmarks.handwritten import handwritten_loop

    s, ref = sim1
    benchmark.extra_info.update({"horizon_s": horizon, "solver": IVP})
    _pedantic(benchmark, lambda: _response(handwritten_loop(s, ref), s, horizon))


def test_batched_study_1000_noisy_runs(benchmark):
    """``run_study(sim1, 1000 runs, 5 % spread)`` in one process (planning included)."""
    from lti_microbots.scenario.load import load_scenario
    from lti_microbots.studies.montecarlo.study import run_study

    s = load_scenario("sim1")
    result = _pedantic(benchmark, lambda: run_study(s, 1000, 0.05, seed=0, workers=1))
    benchmark.extra_info["success_rate"] = float(result.success_rate)


@pytest.mark.parametrize("runs", [1, 1000])
def test_kernel_step(benchmark, runs):
    """``simulate_batch`` of sim1 (5001 samples); ``extra_info`` holds the time per step and run."""
    from lti_microbots.engine.simulation import prepare_loop, simulate_batch
    from lti_microbots.scenario.load import load_scenario

    s = load_scenario("sim1")
    plan = prepare_loop(s)
    rng = np.random.default_rng(0)
    x0 = np.repeat(np.asarray(s.simulation.x0)[None], runs, axis=0)
    noise = rng.standard_normal((runs, plan.t.size, 4)) * 1e-4
    engine = "scalar" if runs == 1 else "vector"
    _pedantic(benchmark, lambda: simulate_batch(plan, s.coefficients, x0, noise, engine=engine))
    benchmark.extra_info.update({"runs": runs, "samples": int(plan.t.size), "lanes": engine})


@pytest.mark.parametrize("runs", [1, 1000])
def test_kernel_step_compiled(benchmark, runs):
    """The same batch as :func:`test_kernel_step` by the compiled loop (numba; skipped without it).

    Its first call (numba's start: import, cache load) is made before the clock starts.
    """
    pytest.importorskip("numba")
    from lti_microbots.engine.simulation import prepare_loop, simulate_batch
    from lti_microbots.scenario.load import load_scenario

    s = load_scenario("sim1")
    plan = prepare_loop(s)
    rng = np.random.default_rng(0)
    x0 = np.repeat(np.asarray(s.simulation.x0)[None], runs, axis=0)
    noise = rng.standard_normal((runs, plan.t.size, 4)) * 1e-4
    simulate_batch(plan, s.coefficients, x0[:1], noise[:1], engine="compiled")
    _pedantic(benchmark, lambda: simulate_batch(plan, s.coefficients, x0, noise,
                                                engine="compiled"))
    benchmark.extra_info.update({"runs": runs, "samples": int(plan.t.size), "lanes": "compiled"})

