"""The analysis scripts run at reduced size (they use only the public API)."""

import importlib.util
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _load(name):
    spec = importlib.util.spec_from_file_location(name, ROOT / "analysis" / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_block_diagram_script(tmp_path):
    out = _load("block_diagram").main(["--duration", "0.05", "--points", "11",
                                       "--out", str(tmp_path)])
    assert (tmp_path / "block_diagram_sim1.png").exists()
    # the finer period is closer to the continuous loop (first-order convergence)
    assert out[1e-4] < out[1e-3]


@pytest.mark.slow
def test_controllers_report_script(tmp_path):
    results = _load("controllers_report").main(["--quick", "--runs", "2", "--workers", "1",
                                                "--out", str(tmp_path)])
    rows = results["sim1"]
    assert {r["label"] for r in rows} >= {"backstepping", "tvlqr", "lqg"}
    assert all("error" not in r for r in rows)
    text = (tmp_path / "README.md").read_text()
    assert "| tvlqr |" in text and (tmp_path / "errors_sim1.png").exists()
    assert (tmp_path / "results.json").exists()
