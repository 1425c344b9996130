"""What the command line imports before it computes anything (issue 21: speed where users wait).

``--help`` and ``params`` are answered in a fraction of a second only while they
leave python-control (which pulls in scipy.signal, about 3 s), matplotlib and,
for ``--help``, sympy and scipy unimported. Each case runs in a fresh
interpreter (a subprocess) and reports ``sys.modules`` after the command.
"""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

PROBE = """
import json, sys
from lti_microbots.cli.entry import main
try:
    code = main(sys.argv[1:])
except SystemExit as exc:  # --help exits through argparse
    code = exc.code
heavy = ("control", "scipy", "scipy.signal", "scipy.integrate", "scipy.linalg", "sympy",
         "matplotlib", "filterpy", "numpy.f2py", "numpy.testing")
print(json.dumps({"code": code, "loaded": [m for m in heavy if m in sys.modules]}),
      file=sys.stderr)
"""


def _loaded(*argv: str) -> dict:
    proc = subprocess.run([sys.executable, "-c", PROBE, *argv], capture_output=True, text=True,
                          timeout=120, env={"MPLBACKEND": "Agg", "PATH": "/usr/bin:/bin"})
    return json.loads(proc.stderr.strip().splitlines()[-1])


@pytest.mark.parametrize("argv", [("--help",), ("simulate", "--help"), ("compare", "--help")])
def test_help_imports_no_heavy_module(argv):
    got = _loaded(*argv)
    assert got["code"] == 0
    assert got["loaded"] == []


@pytest.mark.parametrize("argv", [("--help",), ("simulate", "--help")])
def test_help_imports_neither_numpy_nor_a_process_pool(argv):
    """numpy is a third of ``--help``'s start (0.1 s of 0.28 s on a 2.45 GHz Zen 3), a
    process pool's modules another 0.03 s; the help text needs neither."""
    code = ("import sys\nfrom lti_microbots.cli.entry import main\ntry:\n    main(sys.argv[1:])\n"
            "except SystemExit:\n    pass\nprint(sorted(m for m in ('numpy', "
            "'concurrent.futures.process', 'multiprocessing') if m in sys.modules), "
            "file=sys.stderr)")
    proc = subprocess.run([sys.executable, "-c", code, *argv], capture_output=True, text=True,
                          timeout=120, env={"PATH": "/usr/bin:/bin"})
    assert proc.stderr.strip().splitlines()[-1] == "[]"


def test_params_imports_neither_control_nor_matplotlib():
    """``params`` parses and checks the scenario (its gap formula with sympy, the one
    heavy module it needs) and prints the coefficients: no python-control, scipy or
    matplotlib, and not numpy.f2py or numpy.testing (which sympy's lambdify of
    modules="numpy" star-imports; numerics.expressions passes the numpy module)."""
    got = _loaded("params", "sim1")
    assert got["code"] == 0
    assert got["loaded"] == ["sympy"]


def test_import_package_is_light():
    code = ("import sys, lti_microbots; print(sorted(m for m in ('control', 'scipy', 'sympy', "
            "'matplotlib') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=120, check=True).stdout.strip()
    assert out == "[]"


def test_written_out_mu0_is_scipys():
    """model.parameters writes mu_0 out (no scipy import for ``params``): CODATA 2022, the
    value of the installed scipy to 1e-9 relative (CODATA 2018, scipy < 1.15, differs by
    7e-10)."""
    from scipy.constants import mu_0

    from lti_microbots.model.parameters import MU0

    assert MU0 == pytest.approx(mu_0, rel=1e-9, abs=0)


def test_simulate_without_out_imports_neither_control_nor_matplotlib():
    """The closed loop runs on the kernel: python-control (its blocks, Gramians) and
    matplotlib (figures: ``--out``) stay unimported, about 1 s of start-up."""
    got = _loaded("simulate", "sim1", "--json")
    assert got["code"] == 0
    assert not {"control", "scipy.signal", "matplotlib", "filterpy"} & set(got["loaded"])


def test_controllability_imports_no_python_control():
    """``controllability`` (without ``--out``) reads the Gramians' matrices from
    ReferenceMatrices, not from a python-control block: python-control, scipy.signal
    and matplotlib (its figures are for ``--out``) stay unimported."""
    got = _loaded("controllability", "sim1", "--json")
    assert got["code"] == 0
    assert "control" not in got["loaded"]
    assert "scipy.signal" not in got["loaded"] and "matplotlib" not in got["loaded"]


@pytest.mark.slow
def test_plan_of_a_row_imports_no_python_control():
    """``plan`` of a row (IPOPT, the reachability test, the Gramian along the maneuver)
    reads the linearization from LTVMatrices, not from a python-control block: python-control
    (about 2 s of its start) stays unimported."""
    from pathlib import Path

    row3 = Path(__file__).resolve().parents[1] / "analysis" / "scenarios" / "row3.toml"
    got = _loaded("plan", str(row3), "--json", "--points", "11")
    assert got["code"] == 0
    assert "control" not in got["loaded"] and "scipy.signal" not in got["loaded"]


def test_reference_matrices_are_the_blocks_bit_for_bit():
    """The Gramian of ReferenceMatrices equals the Gramian of the LTVSystem block of
    linearize_reference, bit for bit (the same A(t), B, C)."""
    import numpy as np

    from lti_microbots.ltv.gramians import controllability_gramian, sliding_gramian
    from lti_microbots.ltv.linearization import ReferenceMatrices, linearize_reference
    from lti_microbots.scenario.load import load_scenario
    from lti_microbots.studies.controllability import plan_scenario

    ref = plan_scenario(load_scenario("sim2").with_simulation(duration=1.0,
                                                              stats_window=(0.0, 1.0)))
    light, block = ReferenceMatrices(ref), linearize_reference(ref)
    t = np.linspace(0.0, 1.0, 7)
    assert np.array_equal(light.A(t), block.A(t)) and np.array_equal(light.B(t), block.B(t))
    assert np.array_equal(light.A(0.3), block.A(0.3))
    for sys_ in (light, block):
        g = controllability_gramian(sys_, 0.0, 1.0, rtol=1e-10, ivp_method="LSODA")
        s = sliding_gramian(sys_, [0.0, 0.5], window=0.5, rtol=1e-8, ivp_method="LSODA")
        if sys_ is light:
            want = (g.eigenvalues, s.eigenvalues)
    assert np.array_equal(g.eigenvalues, want[0]) and np.array_equal(s.eigenvalues, want[1])
