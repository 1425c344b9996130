"""The README's Python examples run, and print what they claim: converged verdicts, or a
run that clearly did not converge (issue 20)."""

import contextlib
import io
import re
import warnings
from pathlib import Path

import pytest

from lti_microbots import ConvergenceWarning

README = Path(__file__).resolve().parents[1] / "README.md"


def python_blocks() -> list[str]:
    return re.findall(r"```python\n(.*?)```", README.read_text(), flags=re.S)


def run_block(code: str) -> tuple[list[str], list]:
    out = io.StringIO()
    with warnings.catch_warnings(record=True) as caught, contextlib.redirect_stdout(out):
        warnings.simplefilter("always", ConvergenceWarning)
        exec(compile(code, str(README), "exec"), {"__name__": "readme"})  # noqa: S102
    return out.getvalue().splitlines(), [w for w in caught
                                         if issubclass(w.category, ConvergenceWarning)]


def test_readme_has_the_two_examples():
    blocks = python_blocks()
    assert len(blocks) == 2
    assert "summary()" in blocks[0] and "TwoRobotEKF" in blocks[1]


@pytest.mark.slow
def test_readme_example_1_prints_converged_verdicts():
    lines, caught = run_block(python_blocks()[0])
    assert [ln.split()[0] for ln in lines] == ["converged", "converged"]
    assert caught == []


@pytest.mark.slow
def test_readme_example_2_says_clearly_that_it_did_not_converge():
    """Backstepping behind the EKF on positions: it ends ~0.8 m off; the verdict says so."""
    lines, caught = run_block(python_blocks()[1])
    verdict, error = lines[0].split()
    assert verdict == "diverged" and float(error) > 0.1  # [m]
    assert len(caught) == 1 and "diverged" in str(caught[0].message)
