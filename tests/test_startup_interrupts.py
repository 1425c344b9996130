"""Ctrl-C and SIGTERM at any moment of a command, start-up included (issue 22 item 2).

The outside fuzz pass sent SIGINT 0.26 s after ``lti-microbots reproduce``
started and got a Python traceback of 29-79 lines: the signal landed in the
imports (numpy, scipy, python-control, sympy), before ``main`` had installed
its handlers. The entry module now imports only the standard library, installs
a handler (one line, status 130 or 143) at once, and does the heavy imports
inside ``main``.

What Python does before the entry module runs (the interpreter's own start-up:
``site`` and the ``.pth`` files of the installed packages, about 0.1 s here) is
not the package's: the tests below count their delays from the moment the
handler is in place, which they read in ``/proc/PID/status`` (SIGTERM, left to
its default by Python, is caught from then on).
"""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

pytestmark = pytest.mark.skipif(not Path("/proc/self/status").exists(),
                                reason="reads /proc/PID/status (Linux)")

EXE = shutil.which("lti-microbots") or str(Path(sys.executable).parent / "lti-microbots")
#: Delays [s] after the handler is in place: start-up imports, planning, the work itself.
DELAYS = (0.0, 0.02, 0.05, 0.1, 0.2, 0.35, 0.5, 0.8, 1.2, 1.8, 2.5, 3.5)


def _caught(pid: int, signum: int) -> bool:
    try:
        text = Path(f"/proc/{pid}/status").read_text()
    except OSError:
        return False
    for line in text.splitlines():
        if line.startswith("SigCgt:"):
            return bool(int(line.split()[1], 16) >> (signum - 1) & 1)
    return False


def _sigint(disposition):
    """A ``preexec_fn`` giving the child SIGINT's ``disposition``: the tests do not inherit
    the runner's (a suite started under ``nohup`` or with ``&`` ignores SIGINT)."""
    return lambda: signal.signal(signal.SIGINT, disposition)


def _interrupt(argv: list[str], delay: float, signum: int, tmp: Path, *,
               sigint=signal.SIG_DFL) -> tuple[int, str, float]:
    """Start ``argv``, wait until its handler is in, then ``delay`` s; send ``signum``."""
    env = {**os.environ, "MPLBACKEND": "Agg"}
    env.pop("LTI_MICROBOTS_DEBUG", None)
    start = time.monotonic()
    proc = subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                            cwd=tmp, env=env, preexec_fn=_sigint(sigint))
    try:
        while not _caught(proc.pid, signal.SIGTERM):
            if proc.poll() is not None or time.monotonic() - start > 60:
                pytest.fail(f"{argv}: the start-up handler never came ({proc.returncode})")
            time.sleep(0.002)
        ready = time.monotonic() - start
        time.sleep(delay)
        proc.send_signal(signum)
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    return proc.returncode, err, ready


def _check(code: int, err: str, signum: int, what: str, out: Path | None = None) -> None:
    expected = 130 if signum == signal.SIGINT else 143
    name = "SIGINT" if signum == signal.SIGINT else "SIGTERM"
    assert "Traceback" not in err and "KeyboardInterrupt" not in err, f"{what}: {err}"
    assert code == expected, f"{what}: exit {code}, stderr {err!r}"
    assert err.count("\n") == 1 and err.startswith(f"lti-microbots: interrupted by {name}; "), \
        f"{what}: {err!r}"
    if out is not None and out.exists():  # complete files only, no temporary one left
        assert not [p for p in out.iterdir() if p.name.endswith(".tmp")], what


@pytest.mark.slow
@pytest.mark.parametrize("delay", DELAYS)
def test_sigint_during_reproduce_is_one_line_and_130(tmp_path, delay):
    out = tmp_path / "out"
    code, err, ready = _interrupt([EXE, "reproduce", "--out", str(out)], delay, signal.SIGINT,
                                  tmp_path)
    _check(code, err, signal.SIGINT, f"reproduce, {delay} s after the handler ({ready:.2f} s)",
           out)


@pytest.mark.slow
@pytest.mark.parametrize("delay", DELAYS[::2])
def test_sigint_during_montecarlo_is_one_line_and_130(tmp_path, delay):
    # 2000 runs: still running at the last delay (20 runs end within 2.5 s since issue 21)
    argv = [EXE, "montecarlo", "sim1", "--runs", "2000", "--spread", "0.05", "--json"]
    code, err, ready = _interrupt(argv, delay, signal.SIGINT, tmp_path)
    _check(code, err, signal.SIGINT, f"montecarlo, {delay} s after the handler ({ready:.2f} s)")


@pytest.mark.parametrize("delay", (0.0, 0.1, 0.4, 1.5))
def test_sigterm_at_start_up_is_one_line_and_143(tmp_path, delay):
    code, err, _ = _interrupt([EXE, "plan", "sim2", "--out", str(tmp_path / "o")], delay,
                              signal.SIGTERM, tmp_path)
    _check(code, err, signal.SIGTERM, f"plan, SIGTERM {delay} s after the handler")


@pytest.mark.parametrize("delay", (0.0, 0.3))
def test_python_dash_m_is_guarded_too(tmp_path, delay):
    code, err, _ = _interrupt([sys.executable, "-m", "lti_microbots", "controllability", "sim2"],
                              delay, signal.SIGINT, tmp_path)
    _check(code, err, signal.SIGINT, f"python -m, {delay} s after the handler")


@pytest.mark.parametrize("delay", (0.0, 1.5))
def test_an_inherited_ignored_sigint_stays_ignored(tmp_path, delay):
    """Started with SIGINT ignored (``nohup``, ``&`` in a script), the command ignores it in
    its start-up and in its work alike (it used to catch it once ``main`` ran), and ends
    as usual; SIGTERM still ends it with one line and 143."""
    argv = [EXE, "plan", "sim2", "--out", str(tmp_path / "o")]
    code, err, ready = _interrupt(argv, delay, signal.SIGINT, tmp_path, sigint=signal.SIG_IGN)
    assert code == 0 and "interrupted" not in err, (delay, ready, code, err)
    code, err, _ = _interrupt(argv, delay, signal.SIGTERM, tmp_path, sigint=signal.SIG_IGN)
    _check(code, err, signal.SIGTERM, f"plan, SIGINT ignored, SIGTERM {delay} s after")


def test_the_entry_module_imports_only_the_standard_library():
    """What runs before the handler is in place: no numpy, scipy, control, sympy."""
    code = ("import sys; import lti_microbots.cli.entry; "
            "print(','.join(m for m in ('numpy', 'scipy', 'control', 'sympy', 'matplotlib') "
            "if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True).stdout
    assert out.strip() == ""


def test_a_finished_command_restores_the_handlers(monkeypatch):
    """In-process (a library user, pytest): main() leaves the SIGINT handler it found."""
    from lti_microbots.cli.entry import main

    before = signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM)
    assert main(["params", "sim1", "--json"]) == 0
    assert (signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM)) == before
