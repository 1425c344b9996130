"""Output files (lti_microbots.reports.outputs, docs/outputs.md): inside --out, atomic, strict JSON;
the CLI's last-resort guard, warnings, interrupts and size caps (issue 13)."""

from __future__ import annotations

import ast
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from lti_microbots.base.errors import InputError, format_value
from lti_microbots.cli.entry import main
from lti_microbots.reports import outputs
from lti_microbots.reports.markdown import MAX_STEM, file_stem
from lti_microbots.scenario.load import MAX_SCENARIO_BYTES, load_scenario, scenario_from_text

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "lti_microbots"
SIM1 = (PACKAGE / "scenarios" / "sim1.toml").read_text()


def short(text: str = SIM1, name: str | None = None, extra: str = "") -> str:
    """sim1 at duration 0.2 s, stats window [0, 0.2] (the issue's SHORT), optionally renamed."""
    text = text.replace("duration = 5.0", "duration = 0.2").replace(
        "stats_window = [3.0, 5.0]", "stats_window = [0.0, 0.2]")
    if name is not None:
        text = text.replace('name = "sim1"', f"name = {json.dumps(name)}")
    return text + extra


def run(capsys, *argv):
    code = main([str(a) for a in argv])
    cap = capsys.readouterr()
    return code, cap.out, cap.err


def files_under(root: Path) -> set[Path]:
    return {p for p in root.rglob("*") if p.is_file()}


HOSTILE_NAMES = ["../../ESCAPED", "/abs/ESCAPED", "a/b", "nul\x00byte", "with spaces",
                 "x" * 190, "..", ".hidden", "a\\b", "C:\\x", "~/home", "ünï/cödé"]


@pytest.mark.parametrize("depth", [0, 12], ids=["short", "long path"])
def test_an_out_under_a_file_is_refused_by_its_whole_path(tmp_path, capsys, depth):
    # root writes anywhere, but not into a regular file: this runs on CI too
    folder = tmp_path.joinpath(*["a_folder_of_ten"] * depth)
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "file").write_text("")
    out_dir = folder / "file" / "sub"
    for cmd in (["simulate", "sim1"], ["params", "sim1"]):
        code, out, err = run(capsys, *cmd, "--out", out_dir)
        assert code == 2 and out == "" and err.count("\n") == 1
        assert f"--out = {str(out_dir)!r}: cannot write there" in err


def test_format_value_names_a_path_whole_and_cuts_other_text():
    long = "x" * 300
    assert format_value(long) == repr(long)[:77] + "..."
    path = Path("/", *["a_folder_of_ten"] * 20, "x.toml")
    assert format_value(path) == repr(str(path))
    assert format_value(Path("/" + "y" * 5000)).endswith("...")
    assert len(format_value(Path("/" + "y" * 5000))) == 4096


# ---------------------------------------------------------------------------
# names: never outside the directory


@pytest.mark.parametrize("name", HOSTILE_NAMES)
def test_file_stem_is_a_plain_bounded_name(name):
    stem = file_stem(name)
    assert stem and not stem.startswith(".") and len(stem) <= MAX_STEM
    assert set(stem) <= set("abcdefghijklmnopqrstuvwxyzABCDEFGHIJKLMNOPQRSTUVWXYZ0123456789_.-")


def test_long_names_stay_distinct():
    a, b = "y" * 300 + "1", "y" * 300 + "2"
    assert file_stem(a) != file_stem(b) and len(file_stem(a)) == MAX_STEM


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow,
                                                                  HealthCheck.function_scoped_fixture])
@given(name=st.text(min_size=0, max_size=300) | st.sampled_from(HOSTILE_NAMES),
       what=st.sampled_from(["simulation", "plan_input", "run17", "hist"]),
       ext=st.sampled_from(["json", "png", "csv", "md", "toml"]))
def test_output_path_never_leaves_the_directory(tmp_path, name, what, ext):
    out = outputs.prepare_out(tmp_path / "o1" / "o2")
    path = outputs.output_path(out, name, what, ext)
    assert path.parent == out.resolve()
    assert path.name.endswith(f"_{what}.{ext}") and not path.name.startswith(".")
    assert len(path.name.encode()) <= outputs.MAX_NAME_BYTES
    outputs.write_text(path, "x")
    assert path.read_text() == outputs.stamp_text(path, "x")
    assert all(p.parent == out for p in files_under(tmp_path))


@settings(max_examples=25, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(name=st.text(min_size=1, max_size=120).filter(lambda s: s.strip())
       | st.sampled_from(HOSTILE_NAMES))
def test_no_scenario_name_places_a_file_outside_out(tmp_path, capsys, name):
    """The CLI end to end (params: cheap) over hypothesis-generated names."""
    # a fresh folder per example: hypothesis may try one name twice (a hash-named folder
    # then exists already)
    case = Path(tempfile.mkdtemp(dir=tmp_path))
    path = case / "s.toml"
    path.write_text(short(name=name), encoding="utf-8", errors="surrogatepass")
    out = case / "o1" / "o2"
    code, _, err = run(capsys, "params", path, "--out", out)
    before = {path}
    if code == 2:  # e.g. a name the scenario rules refuse: one line, nothing written
        assert err.count("\n") == 1
    else:
        assert code == 0, err
        written = files_under(case) - before
        assert written and all(p.parent == out.resolve() for p in written), written


def test_simulate_with_an_escaping_name_and_the_ekf_writes_inside_out(tmp_path, capsys):
    """Issue 13 item 1: name = "../../ESCAPED", simulate --out o1/o2 (and the estimate files)."""
    path = tmp_path / "t.toml"
    path.write_text(short(name="../../ESCAPED"))
    out = tmp_path / "o1" / "o2"
    code, _, err = run(capsys, "simulate", path, "--observer", "ekf", "--out", out)
    assert code in (0, 1, 3), err
    written = files_under(tmp_path) - {path}
    names = sorted(p.name for p in written)
    assert all(p.parent == out for p in written), written
    assert [n.rsplit("_", 1)[-1] for n in names] == [
        "estimates.csv", "estimates.png", "simulation.csv", "simulation.json", "simulation.md",
        "simulation.png"]
    md = next(p for p in written if p.name.endswith("simulation.md")).read_text()
    png = next(p.name for p in written if p.name.endswith("simulation.png"))
    assert png.startswith("ESCAPED_backstepping_ekf-")  # the name escapes nothing (its "../")
    assert f"]({png})" in md  # the Markdown image resolves


@pytest.mark.parametrize("name", ["a/b", "nul\x00byte"])
def test_plan_with_a_slash_or_nul_name_writes_inside_out(tmp_path, capsys, name):
    path = tmp_path / "t.toml"
    path.write_text(short(name=name))
    out = tmp_path / "o"
    code, _, err = run(capsys, "plan", path, "--points", "3", "--out", out)
    assert code == 0, err
    written = files_under(tmp_path) - {path}
    assert len(written) == 4 and all(p.parent == out for p in written), written
    assert {p.name for p in written} == {f"{file_stem(name)}_plan.json",
                                         f"{file_stem(name)}_plan.md",
                                         f"{file_stem(name)}_plan_reference.png",
                                         f"{file_stem(name)}_plan_input.png"}


# every writer goes through lti_microbots.reports.outputs

_WRITE_ATTRS = {"write_text", "write_bytes", "savefig", "mkdir", "dump", "touch"}
_ALLOWED = {("montecarlo.py", "_toml_string")}  # json.dumps of one string: a TOML escape


def _direct_writes(path: Path):
    tree = ast.parse(path.read_text())
    where = {}  # call -> name of its innermost function
    for fn in (n for n in ast.walk(tree) if isinstance(n, ast.FunctionDef)):
        for node in ast.walk(fn):
            where[node] = fn.name
    for node in ast.walk(tree):
        if not isinstance(node, ast.Call):
            continue
        f = node.func
        if isinstance(f, ast.Attribute):  # path.write_text(...), fig.savefig(...), json.dumps
            name = f.attr
            bad = name in _WRITE_ATTRS or name == "dumps"
        else:
            name = getattr(f, "id", "")
            bad = name == "ProcessPoolExecutor"
        if name == "open":  # open(..., "w") or Path.open("w")
            modes = [a.value for a in node.args + [k.value for k in node.keywords]
                     if isinstance(a, ast.Constant) and isinstance(a.value, str)]
            bad = any(set(m) & set("wax") for m in modes)
        if bad and (path.name, where.get(node, "")) not in _ALLOWED:
            yield f"{path.name}:{node.lineno} {name}"


def test_every_write_of_the_package_goes_through_outputs():
    owners = {"outputs.py", "interrupts.py"}
    found = {w for p in sorted(PACKAGE.glob("*.py")) if p.name not in owners
             for w in _direct_writes(p)}
    assert found == set(), sorted(found)


# ---------------------------------------------------------------------------
# a bad --out: exit 2, one line naming --out, before any computation


BAD_OUT = {"file": lambda tmp: tmp / "blocker", "under a file": lambda tmp: tmp / "blocker" / "x",
           "NUL": lambda tmp: str(tmp / "a\x00b"), "empty": lambda tmp: " "}


@pytest.mark.parametrize("argv", [
    ["params", "sim1"], ["plan", "sim1"], ["controllability", "sim1"], ["simulate", "sim1"],
    ["observability", "sim1"], ["montecarlo", "sim1", "--runs", "2"], ["compare", "sim1"],
    ["reproduce"]], ids=lambda a: a[0])
@pytest.mark.parametrize("kind", list(BAD_OUT))
def test_a_bad_out_is_refused_up_front(tmp_path, capsys, argv, kind):
    (tmp_path / "blocker").write_text("x")
    bad = BAD_OUT[kind](tmp_path)
    start = time.perf_counter()
    code, out, err = run(capsys, *argv, "--json", "--out", bad)
    assert code == 2 and out == "", err
    assert err.count("\n") == 1 and err.startswith("lti-microbots: error: --out = ")
    assert "Traceback" not in err
    assert time.perf_counter() - start < 5.0 or argv[0] == "reproduce"  # nothing computed
    assert files_under(tmp_path) == {tmp_path / "blocker"}


def test_an_unwritable_out_is_refused(tmp_path, capsys):
    if os.geteuid() == 0:
        pytest.skip("root writes anywhere")
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o500)
    try:
        code, out, err = run(capsys, "simulate", "sim1", "--out", ro / "sub")
        assert code == 2 and out == "" and err.count("\n") == 1 and "--out" in err
        code, out, err = run(capsys, "params", "sim1", "--out", ro)
        assert code == 2 and "cannot write there" in err
    finally:
        ro.chmod(0o700)


# ---------------------------------------------------------------------------
# atomic writes


class Boom(Exception):
    pass


@pytest.mark.parametrize("exc", [Boom, KeyboardInterrupt])
def test_an_interrupted_write_leaves_the_old_file(tmp_path, exc):
    target = tmp_path / "r_report.md"
    outputs.write_text(target, "old report\n")
    old = target.read_text()
    with pytest.raises(exc), outputs.atomic_open(target) as fh:
        fh.write("new and half")
        raise exc()
    assert target.read_text() == old and old.startswith("old report\n")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["r_report.md"]  # no temp left


def test_an_interrupted_savefig_leaves_the_old_png(tmp_path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots()
    ax.plot([0, 1], [0, 1], label="line")
    ax.set_xlabel("t [s]")
    ax.set_ylabel("y [m]")
    target = outputs.save_figure(fig, tmp_path / "r_plot.png", dpi=50)
    old = target.read_bytes()
    assert old[:4] == b"\x89PNG"

    def interrupt(*args, **kwargs):
        raise KeyboardInterrupt

    ax.plot([0, 1], [1, 0], label="second")
    fig.canvas.print_png = interrupt
    with pytest.raises(KeyboardInterrupt):
        outputs.save_figure(fig, target, dpi=50)
    plt.close(fig)
    assert target.read_bytes() == old
    assert [p.name for p in tmp_path.iterdir()] == ["r_plot.png"]


def test_atomic_write_replaces_and_reports_what_it_wrote(tmp_path):
    outputs.forget_written()
    p = outputs.write_json(tmp_path / "a_b.json", {"x": 1})
    outputs.write_json(p, {"x": 2})
    written = json.loads(p.read_text())
    assert written.pop("generated_by")["command"] == outputs.current_command()
    assert written == {"x": 2}
    assert outputs.written_files() == [p, p]
    mode = p.stat().st_mode & 0o777
    umask = os.umask(0)
    os.umask(umask)
    assert mode == 0o666 & ~umask  # like open(), not mkstemp's 0600


# ---------------------------------------------------------------------------
# strict JSON


def test_json_writes_non_finite_numbers_as_null(tmp_path):
    obj = {"a": float("nan"), "b": [np.inf, -np.inf, np.float64(2.5)], "c": np.array([1.0, np.nan]),
           "d": (np.int64(3), np.bool_(True))}
    text = outputs.dumps_json(obj)
    assert json.loads(text) == {"a": None, "b": [None, None, 2.5], "c": [1.0, None],
                                "d": [3, True]}
    assert "NaN" not in text and "Infinity" not in text
    p = outputs.write_json(tmp_path / "x_y.json", obj)
    assert json.loads(p.read_text(), parse_constant=lambda c: pytest.fail(c))["a"] is None


def strict(text: str):
    return json.loads(text, parse_constant=lambda c: pytest.fail(f"non-JSON constant {c}"))


def test_observer_with_zero_accel_std_gives_strict_json(tmp_path, capsys):
    """Issue 13 item 3: [observer] accel_std = 0.0 reached json.dumps with NaN."""
    path = tmp_path / "t.toml"
    path.write_text(short(extra="\n[observer]\naccel_std = 0.0\n"))
    code, out, err = run(capsys, "simulate", path, "--json")
    if code == 0:
        d = strict(out)
        assert out.count("\n") == 1 and "nees_mean" in d
    else:
        assert code in (1, 2) and out == "" and err.count("\n") == 1


# ---------------------------------------------------------------------------
# size caps


def test_a_huge_file_is_refused_before_it_is_read(tmp_path, capsys):
    path = tmp_path / "huge.toml"
    with path.open("wb") as fh:  # sparse: 4 GB on paper, nothing on disk
        fh.truncate(4 * 10**9)
    start = time.perf_counter()
    code, out, err = run(capsys, "params", path)
    assert code == 2 and out == "" and err.count("\n") == 1
    assert f"must be at most {MAX_SCENARIO_BYTES} bytes" in err
    assert time.perf_counter() - start < 2.0  # reading 4 GB would take far longer


def test_comments_count_toward_the_file_size():
    text = SIM1 + "#" + "c" * MAX_SCENARIO_BYTES + "\n"
    with pytest.raises(InputError, match="limit of 1000000 bytes"):
        scenario_from_text(text)
    assert load_scenario("sim1").name == "sim1"  # the built-ins are far below


@pytest.mark.parametrize("key, limit", [("description", 10000), ("name", 200),
                                        ("observer.model", 10000)])
def test_long_strings_are_refused_with_their_key(key, limit):
    n = limit + 1
    long = json.dumps("d" * n)
    if key == "observer.model":
        text = SIM1 + f"\n[observer]\nmodel = {long}\n"
    else:
        lines = [f"{key} = {long}" if ln.startswith(f"{key} = ") else ln
                 for ln in SIM1.splitlines()]
        text = "\n".join(lines) + "\n"
        assert long in text
    with pytest.raises(InputError) as info:
        scenario_from_text(text)
    msg = str(info.value)
    assert msg.startswith(f"{key} = ") and f"must be at most {limit}" in msg and str(n) in msg
    assert len(msg) < 200  # the value is not echoed in full


# ---------------------------------------------------------------------------
# the CLI's last-resort guard, warnings and interrupts (in process)


def _patched(monkeypatch, body):
    from lti_microbots.cli import commands

    monkeypatch.setattr(commands, "plan", body)


@pytest.mark.parametrize("how", ["cause", "context", "recorded"])
def test_a_signal_turned_into_an_import_error_is_still_an_interrupt(monkeypatch, capsys, how):
    # CI: SIGINT 1.2 s into `reproduce` landed in an extension's module initialisation,
    # which raised "ImportError: initialization failed" (pybind11 style) instead of
    # KeyboardInterrupt, and the CLI said "internal error", exit 1
    from lti_microbots.base import interrupts

    def body(args):
        if how == "recorded":  # no chain: the handler's record says what happened
            interrupts._RECEIVED.append(signal.SIGINT)
            raise ImportError("initialization failed")
        try:
            raise KeyboardInterrupt
        except KeyboardInterrupt as exc:
            if how == "cause":
                raise ImportError("initialization failed") from exc
            raise ImportError("initialization failed")  # noqa: B904 - the context route

    _patched(monkeypatch, body)
    code, out, err = run(capsys, "plan", "sim1")
    assert code == 130 and err.count("\n") == 1
    assert err.startswith("lti-microbots: interrupted by SIGINT; ")


def test_an_unexpected_exception_is_one_line(monkeypatch, capsys):
    def body(args):
        raise ZeroDivisionError("float division\nby zero")

    _patched(monkeypatch, body)
    monkeypatch.delenv("LTI_MICROBOTS_DEBUG", raising=False)
    code, out, err = run(capsys, "plan", "sim1")
    assert code == 1 and out == ""
    assert err == ("lti-microbots: internal error: ZeroDivisionError: float division by zero "
                   "(set LTI_MICROBOTS_DEBUG=1 for the traceback)\n")
    monkeypatch.setenv("LTI_MICROBOTS_DEBUG", "1")
    code, _, err = run(capsys, "plan", "sim1")
    assert code == 1 and "Traceback" in err and err.endswith("for the traceback)\n")


def test_numeric_warnings_stay_off_stderr_and_ours_are_one_line(monkeypatch, capsys):
    import warnings

    def body(args):
        np.array([1.0]) / np.array([0.0])  # RuntimeWarning: divide by zero
        np.exp(np.array([1e6]))  # overflow
        warnings.warn("the reference leaves the\nworkspace", UserWarning, stacklevel=1)
        return 0

    _patched(monkeypatch, body)
    monkeypatch.delenv("LTI_MICROBOTS_DEBUG", raising=False)
    code, _, err = run(capsys, "plan", "sim1")
    assert code == 0
    assert err == "lti-microbots: warning: UserWarning: the reference leaves the workspace\n"

    def failing(args):
        np.log(np.array([0.0]))
        warnings.warn("ours", UserWarning, stacklevel=1)
        raise InputError("x", 1, "must be 2")

    _patched(monkeypatch, failing)
    code, _, err = run(capsys, "plan", "sim1")
    assert code == 2 and err == "lti-microbots: error: x = 1: must be 2\n"


@pytest.mark.parametrize("exc, code, signame", [
    (KeyboardInterrupt, 130, "SIGINT"), ("terminated", 143, "SIGTERM")])
def test_an_interrupt_is_one_line_saying_what_was_written(monkeypatch, capsys, tmp_path, exc,
                                                          code, signame):
    from lti_microbots.base.interrupts import Terminated

    def body(args):
        outputs.write_text(outputs.output_path(args.out, "sim1", "plan", "md"), "done\n")
        if exc == "terminated":
            os.kill(os.getpid(), signal.SIGTERM)  # the CLI's handler raises Terminated
            time.sleep(5)
            raise AssertionError("SIGTERM was not turned into Terminated")
        raise exc()

    _patched(monkeypatch, body)
    before = signal.getsignal(signal.SIGTERM)
    got, out, err = run(capsys, "plan", "sim1", "--out", tmp_path)
    assert got == code and err.count("\n") == 1
    assert err.startswith(f"lti-microbots: interrupted by {signame}; wrote 1 file(s)")
    assert str(tmp_path / "sim1_plan.md") in err
    assert signal.getsignal(signal.SIGTERM) is before  # handler restored
    assert Terminated.__mro__[1] is BaseException  # not swallowed by `except Exception`


# ---------------------------------------------------------------------------
# a real subprocess: SIGTERM / SIGKILL on a Monte Carlo study with 2 workers


def _children(pid: int) -> set[int]:
    try:
        import psutil

        return {c.pid for c in psutil.Process(pid).children(recursive=True)}
    except ImportError:
        pass
    kids = set()
    for d in os.listdir("/proc"):
        if d.isdigit():
            try:
                stat = Path(f"/proc/{d}/stat").read_text()
            except OSError:
                continue
            if int(stat.rsplit(")", 1)[1].split()[1]) == pid:
                kids.add(int(d))
    return kids


def _alive(pid: int) -> bool:
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return stat.rsplit(")", 1)[1].split()[0] != "Z"


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="needs /proc")
@pytest.mark.parametrize("sig, status", [(signal.SIGTERM, 143), (signal.SIGKILL, -9)],
                         ids=["SIGTERM", "SIGKILL"])
@pytest.mark.slow
def test_no_worker_survives_a_killed_study(tmp_path, sig, status):
    path = tmp_path / "t.toml"
    path.write_text(short())
    proc = subprocess.Popen(
        [sys.executable, "-m", "lti_microbots", "montecarlo", str(path), "--runs", "10000",
         "--workers", "2", "--out", str(tmp_path / "o")], cwd=ROOT,
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 60
        while len(_children(proc.pid)) < 2 and time.monotonic() < deadline:
            assert proc.poll() is None, proc.communicate()
            time.sleep(0.05)
        workers = _children(proc.pid)
        assert len(workers) >= 2
        proc.send_signal(sig)
        out, err = proc.communicate(timeout=20)  # workers holding the pipes would hang here
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == status, err
    if sig == signal.SIGTERM:
        assert err.count("\n") == 1 and "interrupted by SIGTERM" in err and "Traceback" not in err
    deadline = time.monotonic() + 5
    while any(_alive(p) for p in workers) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not any(_alive(p) for p in workers)
    assert not list((tmp_path / "o").glob("*.tmp"))  # no temporary file left behind


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="needs /proc")
def test_the_child_helpers_see_a_real_child():
    """The helpers the worker test relies on find a child and see it die."""
    child = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(30)"])
    try:
        assert child.pid in _children(os.getpid())
        assert _alive(child.pid)
    finally:
        child.kill()
        child.wait()
    assert not _alive(child.pid)


def test_a_signal_dropped_inside_a_finalizer_is_still_honoured(monkeypatch, capsys):
    """Python drops an exception raised in __del__; the CLI still stops with 143, one line."""
    import gc

    class Finalized:
        def __del__(self):
            os.kill(os.getpid(), signal.SIGTERM)
            for _ in range(1000):  # the handler runs between bytecodes, inside __del__
                time.sleep(0.001)

    def body(args):
        Finalized()  # dropped at once: __del__ runs here
        gc.collect()
        return 0

    _patched(monkeypatch, body)
    code, _, err = run(capsys, "plan", "sim1")
    assert code == 143
    assert err == "lti-microbots: interrupted by SIGTERM; no file was written\n"
