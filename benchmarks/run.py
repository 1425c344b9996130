"""Run the speed benchmarks and write the table into reports/performance.md.

Usage (from the repository root, in the project's environment with the
``bench`` extra: ``pip install -e '.[test,bench]'``)::

    python benchmarks/run.py                      # this checkout -> speed_after.json
    python benchmarks/run.py --source OLD_TREE --label before --skip-long

``--source`` times another tree of the package (a ``git worktree`` or
``git archive`` of an older commit: its ``lti_microbots`` goes first on
``PYTHONPATH``); ``--label`` names the result,
``reports/performance/speed_<label>.json``; ``--skip-long`` leaves out the
5 s python-control responses (the old blocks need minutes for them). Then
``python analysis/bench_report.py`` renders every result into
``reports/performance.md`` (this script runs it at the end).
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def main(argv=None) -> int:
    """Run the suite; return pytest's exit status (0 when the report was written)."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--source", default=None, help="tree holding the lti_microbots to time")
    ap.add_argument("--label", default="after", help="result name (speed_<label>.json)")
    ap.add_argument("--skip-long", action="store_true", help="leave out the 5 s responses")
    ap.add_argument("-k", default=None, help="pytest -k expression (a subset of the rows)")
    args = ap.parse_args(argv)
    env = dict(os.environ, MPLBACKEND="Agg")
    if args.source:
        env["PYTHONPATH"] = os.pathsep.join([str(Path(args.source).resolve()),
                                             env.get("PYTHONPATH", "")]).rstrip(os.pathsep)
    out = ROOT / "reports" / "performance" / f"speed_{args.label}.json"
    cmd = [sys.executable, "-m", "pytest", str(ROOT / "benchmarks" / "test_speed.py"), "-q",
           "-p", "no:cacheprovider", "--benchmark-only", f"--benchmark-json={out}",
           "-o", "addopts=", "-W", "ignore::DeprecationWarning"]
    if args.skip_long:
        cmd += ["-m", "not long"]
    if args.k:
        cmd += ["-k", args.k]
    code = subprocess.call(cmd, env=env, cwd=ROOT / "benchmarks")
    if code == 0:
        code = subprocess.call([sys.executable, str(ROOT / "analysis" / "bench_report.py")],
                               cwd=ROOT)
    return code


if __name__ == "__main__":
    sys.exit(main())
