"""Fuzz campaign of the command line on mutated scenario files (issue 13).

Each case is sim1 or sim2 (full horizon or SHORT: duration 0.2 s, stats window
[0, 0.2]) or row3 (a 0.1 s maneuver of 2 intervals) with one to three mutations
drawn from the whole range (values scaled by 1e-12 to 1e12, set to 0, -1,
1e308, 1e-300, 5e-324, NaN, inf; replaced by a value of every TOML type:
strings, integers, floats, booleans, arrays, nested arrays, inline tables,
datetimes, dates, times; removed; keys sim1/sim2 lack -- every controller
kind's keys, [reference] start/join/coast, [sensing], [observer], [truth] --
with good and bad values; tables and arrays nested 5 to 100 000 levels deep;
hostile names; odd gap formulas; odd [observer] tables; unknown keys; padded
descriptions), run with one command (params, plan, controllability, simulate,
simulate --observer ekf, observability, montecarlo, compare) and, for some,
``--out``. The maneuver planner's work limit is lowered to 20 000 evaluations
in the worker (``FUZZ_MANEUVER_EVALUATIONS``) so that a row case ends in
seconds; the limit itself is tested in tests/test_maneuver.py.

Cases run one after another in a worker process that imports the package once
(``--serve``); its stdout and stderr file descriptors are redirected per case,
so what a user would see on the terminal (C libraries included) is what is
counted. A case that runs past ``--timeout`` seconds kills the worker (and its
process group), is counted "over", and a fresh worker takes the next case.

Printed counts: tried, refused (exit 2), failed (exit 1), accepted (exit 0),
accepted but not converged (exit 3: the run ended, its verdict is not converged or
diverged), other exit status, tracebacks, more than one stderr line on exit 1 or 2,
internal errors (the CLI's last-resort guard), ``--json`` output that is not
one line of strict JSON, files outside ``--out``, over the timeout (hangs),
crashed workers. ``--report FILE`` writes every case that is not clean
(with its mutations, so that it can be rebuilt) as JSON.

    nice -n 10 python analysis/fuzz_cli.py --cases 200 --seed 1 --report fuzz.json
"""

from __future__ import annotations

import argparse
import copy
import datetime as dt
import json
import math
import os
import random
import shutil
import signal
import subprocess
import sys
import tempfile
import time
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SCENARIOS = ROOT / "lti_microbots" / "scenarios"

EXTREME = [0, -1, 0.0, -0.0, 1e308, -1e308, 1e-300, 5e-324, 1e-15, 1e4, float("nan"),
           float("inf"), -float("inf"), 2**63 - 1, -(2**63)]
FACTORS = [-1.0, 0.0, 1e-12, 1e-6, 1e-3, 0.5, 2.0, 1e3, 1e6, 1e12, 1e300]
ODD = ["", "x", "1e-3", "../../ESCAPED", True, False, [], [1.0], [[1.0]], {"k": 1},
       [1.0, 2.0, 3.0, 4.0, 5.0]]
NAMES = ["../../ESCAPED", "/tmp/ESCAPED_ABS", "a/b", "nul\x00b", "with spaces", "x" * 300,
         ".", "..", "   ", "é/ü", "~/x", "C:\\x"]
GAPS = ["1e-3*(12 - exp(0.01*chi4/chi3*t))", "t/0", "__import__('os').system('true')",
        "1e-2 + 1e-9/(t-1.0001)**2", "1e-2 + 1e-3*sin(1e6*t)", "1e-2*(2+sin(1/(t+1e-9)))",
        "1e-2*(2+atan(1e10*(t-1)))", "1e-2*(2 + t)", "-1e-3", "sqrt(-t)", "1e-2*t**t",
        "(" * 200 + "t" + ")" * 200, "exp(exp(exp(t)))", "1e-2"]
OBSERVER_KEYS = ["accel_std", "initial_std", "noise_std", "model", "estimate_vf", "vf_std"]
OBSERVER_VALUES = [0.0, 1e-300, 1e300, -1.0, "full", "positions", "none", [0.1, 0.1], 1e3,
                   True, [1e300, 1e300, 1e300, 1e300]]
#: One value of every TOML type, for the "typed" mutation (issue 22: every key, every type).
TYPED = ["x", "", 3, 0, -1, 2**63 - 1, 0.5, float("inf"), -float("inf"), float("nan"), -0.0,
         1e308, True, False, [1.0, 2.0], [], ["a1", "b"], {"k": 1}, {},
         dt.datetime(1979, 5, 27, 7, 32, tzinfo=dt.UTC), dt.datetime(1979, 5, 27, 7, 32),
         dt.date(1979, 5, 27), dt.time(7, 32), [[1.0, [2.0]], [[]]]]
#: Keys the mutations add (they are not in sim1/sim2), with a value each.
EXTRA_KEYS = {
    "controller": {"kind": ["tvlqr", "lqg", "adaptive", "nope"], "adapt": [["a1", "vf"], True, 1],
                   "adapt_spread": [0.05, 1.0], "adapt_vf_std": [0.01, 1e30],
                   "adapt_schedule": [True, 3], "integral": [True, "yes"],
                   "integral_scale": [1e-4, -1.0], "input_scale": [0.1, 0.0],
                   "position_scale": [1e-3, 1e300], "velocity_scale": [1e-2]},
    "reference": {"start": ["measured", "other"], "join_time": [0.5, 1e308, 0.0],
                  "coast_time": [0.01, 1e308, -1.0]},
    "sensing": {"preset": ["camera", "mri", "x"], "period": [0.002, 1e9, 1e308, 0.0015],
                "delay": [1, 10**9, -1], "position_std": [[1e-4, 1e-4], 0.0],
                "artifact_size": [1e-3, 1e308]},
    "observer": {"vf_walk": [1e-3, 1e308, 0.0], "estimate_vf": [True, 1],
                 "initial_std": [[5e-3, 5e-3, 0.5, 0.5], 1.0]},
    "truth": {"a": [[255.3, 174.6]], "alpha": [[151.0, 163.0]], "e": [[3.01e-8, 1.65e-8]],
              "contact_distance": [7.6e-4, 1e308]},
}
COMMANDS = [
    ["params"], ["params", "--json"], ["plan", "--points", "21"], ["plan", "--json"],
    ["controllability", "--points", "21"], ["controllability", "--json", "--points", "21"],
    ["simulate"], ["simulate", "--json"], ["simulate", "--observer", "ekf", "--json"],
    ["observability", "--points", "21", "--json"], ["montecarlo", "--runs", "3", "--json"],
    ["compare", "--controller", "tvlqr", "--json"],
]


# ---------------------------------------------------------------------------
# cases


def toml_value(v) -> str:
    """TOML text of a scalar, list, inline table or date/time."""
    if isinstance(v, (dt.datetime, dt.date, dt.time)):
        return v.isoformat()
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v)  # JSON escapes are TOML basic-string escapes
    if isinstance(v, list):
        return "[" + ", ".join(toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{json.dumps(k)} = {toml_value(x)}" for k, x in v.items()) + "}"
    raise TypeError(type(v))


def to_toml(data: dict) -> str:
    """TOML text of a scenario dict (top-level keys, then one table per dict)."""
    top = [f"{json.dumps(k)} = {toml_value(v)}" for k, v in data.items()
           if not isinstance(v, dict)]
    tables = [f"\n[{json.dumps(k)}]\n" + "\n".join(f"{json.dumps(kk)} = {toml_value(vv)}"
                                                   for kk, vv in v.items())
              for k, v in data.items() if isinstance(v, dict)]
    return "\n".join(top) + "\n" + "\n".join(tables) + "\n"


ROW_COMMANDS = [["params", "--json"], ["plan", "--json", "--points", "5"], ["plan"]]


def base_scenarios() -> dict:
    """sim1, sim2 as shipped and at the SHORT horizon; row3 with a short maneuver."""
    row = tomllib.loads((ROOT / "analysis" / "scenarios" / "row3.toml").read_text())
    row["maneuver"].update(duration=0.1, intervals=2)
    row["simulation"]["duration"] = 0.1
    out = {"row3-short": row}
    for name in ("sim1", "sim2"):
        data = tomllib.loads((SCENARIOS / f"{name}.toml").read_text())
        out[name] = data
        s = copy.deepcopy(data)
        s["simulation"]["duration"] = 0.2
        s["simulation"]["stats_window"] = [0.0, 0.2]
        out[f"{name}-short"] = s
    return out


def leaves(data: dict):
    """(table, key, index) of every value of a scenario dict (index None for a whole value)."""
    out = []
    for k, v in data.items():
        if k == "__raw__":  # text the "deep" mutation appends (not a value to mutate)
            continue
        if isinstance(v, dict):
            for kk, vv in v.items():
                out.append((k, kk, None))
                if isinstance(vv, list):
                    out += [(k, kk, i) for i in range(len(vv))]
        else:
            out.append(("", k, None))
    return out


def mutate(rng: random.Random, data: dict) -> list:
    """Apply one to three random mutations to ``data`` in place; return their description."""
    done = []
    for _ in range(rng.randint(1, 3)):
        kind = rng.choice(["scale", "scale", "scale", "extreme", "extreme", "odd", "delete",
                           "name", "gap", "observer", "unknown", "pad", "typed", "typed",
                           "extra", "extra", "deep"])
        table, key, idx = rng.choice(leaves(data) or [("", "name", None)])
        holder = data[table] if table else data
        if not isinstance(holder, dict) or key not in holder:
            continue
        old = holder[key] if idx is None else holder[key][idx]
        if kind == "scale":
            if isinstance(old, bool) or not isinstance(old, int | float):
                continue
            f = rng.choice(FACTORS)
            new = old * f
            value = f"x{f:g}"
        elif kind in ("extreme", "odd", "typed"):
            new = rng.choice({"extreme": EXTREME, "odd": ODD, "typed": TYPED}[kind])
            value = repr(new)
        elif kind == "extra":  # a key sim1/sim2 do not have, or a whole [sensing] table
            t = rng.choice(sorted(EXTRA_KEYS))
            k = rng.choice(sorted(EXTRA_KEYS[t]))
            v = rng.choice(EXTRA_KEYS[t][k] + TYPED[:4])
            if t == "truth" and "truth" not in data:
                data["truth"] = {kk: vv[0] for kk, vv in EXTRA_KEYS["truth"].items()}
            table_ = data.setdefault(t, {})
            if isinstance(table_, dict):
                table_[k] = v
            done.append(["extra", t, k, None, repr(v)])
            continue
        elif kind == "deep":  # nesting: a dotted header or nested arrays (raw text)
            depth = rng.choice([5, 16, 17, 100, 1000, 100_000])
            raw = ("\n[" + ".".join(["a"] * depth) + "]\n" if rng.random() < 0.5
                   else "\ndeep_array = " + "[" * min(depth, 5000) + "]" * min(depth, 5000) + "\n")
            data["__raw__"] = data.get("__raw__", "") + raw
            done.append(["deep", "", "deep", None, f"{depth} levels"])
            continue
        elif kind == "delete":
            del holder[key]
            done.append(["delete", table, key, None, None])
            continue
        elif kind == "name":
            data["name"] = rng.choice(NAMES)
            done.append(["name", "", "name", None, repr(data["name"])])
            continue
        elif kind == "gap":
            data["gap"] = {"expr": rng.choice(GAPS)}
            done.append(["gap", "gap", "expr", None, data["gap"]["expr"]])
            continue
        elif kind == "observer":
            k = rng.choice(OBSERVER_KEYS)
            data["observer"] = {k: rng.choice(OBSERVER_VALUES)}
            done.append(["observer", "observer", k, None, repr(data["observer"][k])])
            continue
        elif kind == "unknown":
            data.setdefault("simulation", {})["surprise"] = 1
            done.append(["unknown", "simulation", "surprise", None, "1"])
            continue
        else:  # pad: a long description (the size caps)
            n = rng.choice([10_001, 2_000_000])
            data["description"] = "d" * n
            done.append(["pad", "", "description", None, f"{n} characters"])
            continue
        if idx is None:
            holder[key] = new
        else:
            holder[key][idx] = new
        done.append([kind, table, key, idx, value])
    return done


def make_cases(n: int, seed: int) -> list[dict]:
    """``n`` cases: base scenario, mutations, TOML text, command, whether to pass --out."""
    rng = random.Random(seed)
    bases = base_scenarios()
    cases = []
    for i in range(n):
        base = rng.choice(sorted(bases))
        data = copy.deepcopy(bases[base])
        done = mutate(rng, data)
        raw = data.pop("__raw__", "")
        cmd = rng.choice(ROW_COMMANDS if base.startswith("row") else COMMANDS)
        cases.append({"index": i, "base": base, "mutations": done, "text": to_toml(data) + raw,
                      "command": cmd, "out": rng.random() < 0.3})
    return cases


# ---------------------------------------------------------------------------
# the worker (one import of the package for many cases)


def serve(ready: str) -> int:
    """Import the package, touch ``ready``, then run one JSON request per line of stdin."""
    import resource

    limit = 4 * 1024**3  # 4 GB of address space: a huge allocation fails, the box lives
    try:
        resource.setrlimit(resource.RLIMIT_AS, (limit, limit))
    except (ValueError, OSError):
        pass
    import warnings

    import matplotlib

    matplotlib.use("Agg")
    from lti_microbots.base import limits
    from lti_microbots.cli.entry import main

    budget = os.environ.get("FUZZ_MANEUVER_EVALUATIONS")
    if budget:  # the planner's work limit, lowered so that a row case ends in seconds
        limits.MAX_MANEUVER_EVALUATIONS = int(budget)
    warnings.simplefilter("ignore")  # main() installs its own filters per run
    import lti_microbots

    Path(ready).write_text(lti_microbots.__file__)
    for line in sys.stdin:
        req = json.loads(line)
        os.chdir(req["cwd"])
        with open(req["stdout"], "wb") as fo, open(req["stderr"], "wb") as fe:
            sys.stdout.flush()
            sys.stderr.flush()
            saved = os.dup(1), os.dup(2)
            os.dup2(fo.fileno(), 1)
            os.dup2(fe.fileno(), 2)
            escaped = None
            start = time.perf_counter()
            try:
                code = main(req["argv"])
            except BaseException as exc:  # noqa: BLE001 - counted, never expected
                import traceback

                traceback.print_exc()
                code, escaped = None, f"{type(exc).__name__}: {exc}"
            seconds = time.perf_counter() - start
            sys.stdout.flush()
            sys.stderr.flush()
            os.dup2(saved[0], 1)
            os.dup2(saved[1], 2)
            os.close(saved[0])
            os.close(saved[1])
        import matplotlib.pyplot as plt

        plt.close("all")
        tmp = req["result"] + ".tmp"
        Path(tmp).write_text(json.dumps({"code": code, "seconds": seconds,
                                         "escaped": escaped}))
        os.replace(tmp, req["result"])
    return 0


class Worker:
    """The ``--serve`` process, restarted after a timeout or a crash."""

    def __init__(self, maneuver_evaluations: int = 20_000):
        self.proc = None
        self.package = None  # the lti_microbots/__init__.py the worker imported
        self.maneuver_evaluations = int(maneuver_evaluations)

    def start(self):
        """Start a worker and wait until it has imported the package (not timed)."""
        ready = Path(tempfile.mkdtemp(prefix="fuzz_ready_")) / "ready"
        env = dict(os.environ)  # this checkout's package, not an installed one
        env["PYTHONPATH"] = os.pathsep.join([str(ROOT)] + [p for p in env.get(
            "PYTHONPATH", "").split(os.pathsep) if p])
        env["FUZZ_MANEUVER_EVALUATIONS"] = str(self.maneuver_evaluations)
        self.proc = subprocess.Popen(
            [sys.executable, str(Path(__file__).resolve()), "--serve", str(ready)], cwd=ROOT,
            stdin=subprocess.PIPE, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
            text=True, start_new_session=True, env=env)
        deadline = time.monotonic() + 300
        while not ready.exists() and self.proc.poll() is None and time.monotonic() < deadline:
            time.sleep(0.05)
        if ready.exists():
            self.package = ready.read_text()
        shutil.rmtree(ready.parent, ignore_errors=True)

    def run(self, req: dict, timeout: float) -> dict | None:
        """The result of ``req``; None on a timeout; {"crashed": status} if the worker died."""
        if self.proc is None or self.proc.poll() is not None:
            self.start()
        self.proc.stdin.write(json.dumps(req) + "\n")
        self.proc.stdin.flush()
        result = Path(req["result"])
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if result.exists():
                return json.loads(result.read_text())
            if self.proc.poll() is not None:
                status = self.proc.returncode
                self.proc = None
                return {"crashed": status}
            time.sleep(0.02)
        self.stop()
        return None

    def stop(self):
        if self.proc is not None and self.proc.poll() is None:
            try:
                os.killpg(self.proc.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
            self.proc.wait()
        self.proc = None


# ---------------------------------------------------------------------------
# the campaign


def _strict_json(text: str) -> bool:
    """One line of JSON without NaN or Infinity."""
    def refuse(constant):
        raise ValueError(constant)

    try:
        json.loads(text, parse_constant=refuse)
    except ValueError:
        return False
    return text.count("\n") == 1 and text.endswith("\n")


def _files(root: Path) -> set[Path]:
    return {p for p in root.rglob("*") if p.is_file() or p.is_symlink()}


def run_campaign(cases: list[dict], *, timeout: float, workdir: Path,
                 progress=None) -> dict:
    """Run ``cases``; return the counts and the cases that are not clean."""
    counts = {k: 0 for k in ("tried", "refused", "failed", "accepted",
                             "accepted_not_converged", "other_status",
                             "tracebacks", "multiline_stderr", "internal_errors", "bad_json",
                             "outside_out", "over_timeout", "crashed")}
    problems, times = [], []
    worker = Worker()
    try:
        for case in cases:
            d = workdir / f"case{case['index']}"
            (d / "io").mkdir(parents=True)
            scen = d / "t.toml"
            scen.write_text(case["text"], encoding="utf-8", errors="surrogatepass")
            argv = [case["command"][0], str(scen), *case["command"][1:]]
            if case["out"]:
                argv += ["--out", str(d / "o1" / "o2")]
            req = {"argv": argv, "cwd": str(d), "stdout": str(d / "io" / "stdout"),
                   "stderr": str(d / "io" / "stderr"), "result": str(d / "io" / "result")}
            res = worker.run(req, timeout)
            counts["tried"] += 1
            issues = []
            if res is None:
                counts["over_timeout"] += 1
                issues.append(f"over {timeout:g} s")
            elif "crashed" in res:
                counts["crashed"] += 1
                issues.append(f"worker died (status {res['crashed']})")
            else:
                times.append(res["seconds"])
                err = Path(req["stderr"]).read_bytes().decode("utf-8", "replace")
                code = res["code"]
                key = {0: "accepted", 3: "accepted_not_converged", 1: "failed",
                       2: "refused"}.get(code, "other_status")
                counts[key] += 1
                if key == "other_status":
                    issues.append(f"exit {code}")
                if "Traceback" in err or res["escaped"]:
                    counts["tracebacks"] += 1
                    issues.append("traceback")
                if code in (1, 2) and err.count("\n") != 1:
                    counts["multiline_stderr"] += 1
                    issues.append(f"{err.count(chr(10))} stderr lines")
                if "internal error" in err:
                    counts["internal_errors"] += 1
                    issues.append("internal error")
                out_text = Path(req["stdout"]).read_bytes().decode("utf-8", "replace")
                if "--json" in argv and out_text and not _strict_json(out_text):
                    counts["bad_json"] += 1
                    issues.append("stdout is not one line of strict JSON")
                case["result"] = {"code": code, "seconds": round(res["seconds"], 3),
                                  "stderr": err[-2000:]}
            out = (d / "o1" / "o2").resolve()
            allowed = {scen.resolve()} | {p.resolve() for p in _files(d / "io")}
            # earlier cases are deleted, so anything else under workdir came from this one
            stray = [str(p) for p in _files(workdir)
                     if p.resolve() not in allowed and out not in p.resolve().parents]
            stray += [str(p) for p in Path(tempfile.gettempdir()).glob("ESCAPED_ABS*")]
            if stray:
                counts["outside_out"] += 1
                issues.append(f"files outside --out: {sorted(set(stray))[:5]}")
            if issues:
                problems.append({**case, "issues": issues})
            shutil.rmtree(d, ignore_errors=True)
            if progress is not None:
                progress(case, issues)
    finally:
        worker.stop()
    counts["package"] = worker.package
    counts["median_seconds"] = float(sorted(times)[len(times) // 2]) if times else None
    counts["max_seconds"] = max(times) if times else None
    return {"counts": counts, "problems": problems}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--cases", type=int, default=200, help="number of cases (default 200)")
    parser.add_argument("--seed", type=int, default=1, help="random seed (default 1)")
    parser.add_argument("--timeout", type=float, default=30.0,
                        help="per-run limit [s] (default 30)")
    parser.add_argument("--report", default=None, help="write the unclean cases there (JSON)")
    parser.add_argument("--quiet", action="store_true", help="no per-case line")
    parser.add_argument("--serve", metavar="READY", default=None, help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.serve:
        return serve(args.serve)
    if args.cases < 1 or not args.timeout > 0:
        parser.error("--cases must be >= 1 and --timeout > 0")
    cases = make_cases(args.cases, args.seed)

    def progress(case, issues):
        if not args.quiet:
            r = case.get("result", {})
            print(f"{case['index']:4d} {' '.join(case['command'])[:28]:28s} {case['base']:10s} "
                  f"exit {r.get('code', '-')!s:4s} {r.get('seconds', 0):7.2f} s "
                  + ("; ".join(issues) if issues else ""), flush=True)

    start = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="fuzz_cli_") as tmp:
        result = run_campaign(cases, timeout=args.timeout, workdir=Path(tmp), progress=progress)
    c = result["counts"]
    print(f"tried {c['tried']}, refused (2) {c['refused']}, failed (1) {c['failed']}, "
          f"accepted (0) {c['accepted']}, ran but not converged (3) "
          f"{c['accepted_not_converged']}, other exit {c['other_status']}, "
          f"tracebacks {c['tracebacks']}, >1 stderr line on 1/2 {c['multiline_stderr']}, "
          f"internal errors {c['internal_errors']}, bad JSON {c['bad_json']}, "
          f"files outside --out {c['outside_out']}, "
          f"over {args.timeout:g} s {c['over_timeout']}, crashed {c['crashed']}; "
          f"median {c['median_seconds'] or 0:.2f} s, max {c['max_seconds'] or 0:.1f} s; "
          f"{time.perf_counter() - start:.0f} s in all (seed {args.seed}; package "
          f"{c['package']})")
    if args.report:
        Path(args.report).write_text(json.dumps(result, indent=1, default=str) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
