"""The ``lti-microbots`` command line (docs/contract.md section 3).

Exit status: 0 success (a run that converged, or a study that ran), 3 a run
that ran but did not converge (``not converged``, ``diverged``), 2 bad input
(one line on stderr, no traceback), 1 a failed computation (robots touching,
a diverged estimator) or an internal error (one line;
``LTI_MICROBOTS_DEBUG=1`` adds the traceback), 130 interrupted by SIGINT,
143 terminated by SIGTERM (one line saying which files were written). Files
go through :mod:`lti_microbots.reports.outputs` (docs/outputs.md).
"""

from __future__ import annotations

import os
import signal
import sys


def _exit_at_once(signum, frame):  # noqa: ARG001 - signal handler signature
    """Start-up handler: one line, exit 130 (SIGINT) or 143 (SIGTERM), no traceback.

    In force from the import of this module (when it is the program) until the
    command's own handlers take over, and again between their end and the end
    of :func:`main`: no file is being written then.
    """
    name = "SIGINT" if signum == signal.SIGINT else "SIGTERM"
    outputs = sys.modules.get("lti_microbots.reports.outputs")
    files = list(outputs.written_files()) if hasattr(outputs, "written_files") else []
    os.write(2, _stop_line(name, files).encode(errors="replace"))
    os._exit(128 + signum)


def _stop_line(signal_name: str, files) -> str:
    """The one line of an interruption by ``signal_name``: which files were written."""
    what = (f"wrote {len(files)} file(s) before stopping: " + ", ".join(str(p) for p in files)
            if files else "no file was written")
    return f"lti-microbots: interrupted by {signal_name}; {what}\n"


def _is_program() -> bool:
    """True when this process is the ``lti-microbots`` console script (not a library user)."""
    arg0 = sys.argv[0] if sys.argv else ""
    return (os.path.basename(arg0).startswith("lti-microbots")
            or arg0.endswith(os.path.join("lti_microbots", "__main__.py")))


def guard_startup() -> None:
    """Install :func:`_exit_at_once` for SIGINT and SIGTERM (main thread only).

    Called first thing by the console script (on import of this module) and by
    ``python -m lti_microbots``, before the heavy imports (numpy, scipy,
    python-control, sympy: seconds on a loaded machine), so that Ctrl-C at any
    moment of the start-up gives one line and status 130, not a traceback.
    """
    import threading

    if threading.current_thread() is threading.main_thread():
        for s in (signal.SIGINT, signal.SIGTERM):
            if signal.getsignal(s) is not signal.SIG_IGN:  # as Python: an ignored signal
                signal.signal(s, _exit_at_once)            # stays ignored


if _is_program():
    guard_startup()

import argparse  # noqa: E402 - after the start-up guard
import shlex  # noqa: E402
import warnings  # noqa: E402
from typing import TYPE_CHECKING  # noqa: E402

if TYPE_CHECKING:
    from ..base.errors import InputError

__all__ = ["main", "build_parser"]


def __getattr__(name):  # PEP 562: CONTROLLERS without importing the scenario layer
    if name == "CONTROLLERS":
        from ..scenario.specs import CONTROLLER_KINDS

        return CONTROLLER_KINDS
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


class _Parser(argparse.ArgumentParser):
    """argparse with one-line errors raised as InputError (exit 2)."""

    def error(self, message):  # noqa: D401 - argparse API
        from ..base.errors import InputError

        raise InputError("command line", " ".join(sys.argv[1:]), message)


def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--points = {text!r}: must be an integer") from None
    if value < 2:
        raise argparse.ArgumentTypeError(f"--points = {value}: must be >= 2")
    from ..base.limits import MAX_POINTS  # work limit (docs/limits.md)

    if value > MAX_POINTS:
        raise argparse.ArgumentTypeError(f"--points = {value}: must be <= {MAX_POINTS} "
                                         "(work limit)")
    return value


def _number_parser(flag: str, kind, rule: str, ok):
    def parse(text: str):
        try:
            value = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{flag} = {text!r}: must be {rule}") from None
        if not ok(value):
            raise argparse.ArgumentTypeError(f"{flag} = {text!r}: must be {rule}")
        return value

    return parse


def _positive_float(flag):
    import math

    return _number_parser(flag, float, "a number > 0", lambda v: math.isfinite(v) and v > 0)


def _nonnegative_float(flag):
    import math

    return _number_parser(flag, float, "a number >= 0", lambda v: math.isfinite(v) and v >= 0)


def _nonnegative_int(flag):
    return _number_parser(flag, int, "an integer >= 0", lambda v: v >= 0)


def _positive_int_flag(flag):
    return _number_parser(flag, int, "an integer >= 1", lambda v: v >= 1)


def _emit_json(obj) -> None:
    from ..reports.outputs import emit_json

    emit_json(obj)


# ---------------------------------------------------------------------------
# subcommands


def _cmd_params(args) -> int:
    from ..reports.markdown import params_dict, params_text
    from ..reports.outputs import output_path, prepare_out, write_json, write_text
    from ..scenario.load import load_scenario

    scenario = load_scenario(args.scenario)
    if args.out:  # files first: a bad --out then leaves stdout empty
        out = prepare_out(args.out)
        write_json(output_path(out, scenario.name, "params", "json"), params_dict(scenario))
        write_text(output_path(out, scenario.name, "params", "md"),
                   params_text(scenario, markdown=True))
    if args.json:
        _emit_json(params_dict(scenario))
    else:
        sys.stdout.write(params_text(scenario))
    return 0


def _dispatch(name):
    """Late import of a subcommand implementation (keeps ``params`` light)."""

    def run(args):
        from . import commands

        return getattr(commands, name)(args)

    return run


MEASURES = ("full", "positions", "single", "centroid")


def _finite_float(flag):
    import math

    return _number_parser(flag, float, "a finite number", math.isfinite)


def controller_flags(p) -> None:
    """``--controller KIND`` (overrides ``[controller] kind``)."""
    from ..controllers.registry import kind_names

    p.add_argument("--controller", choices=kind_names(), default=None,
                   help=f"{', '.join(kind_names())} (default: the scenario's [controller] "
                        "kind, else backstepping)")


def start_flags(p) -> None:
    """``--start {reference,measured,optimal}`` and ``--join-time T`` (override ``[reference]``)."""
    p.add_argument("--start", choices=["reference", "measured", "optimal"], default=None,
                   help="where the reference starts: the scenario's x_r(0), a coast and "
                        "join from x0 (measured), or an optimal plan of (6) from x0 onto the "
                        "reference (default: [reference] start, else the controller's: "
                        "optimal for tvlqr, lqg and nmpc when x0 is off the reference)")
    p.add_argument("--join-time", type=_positive_float("--join-time"), default=None,
                   metavar="T", help="time [s] at which a measured or optimal start joins "
                                     "(default: [reference] join_time, else 1 s measured, "
                                     "2 s optimal)")


def sensing_flags(p) -> None:
    """``--measure-period TP`` and ``--delay D`` (override ``[sensing]``; docs/sensing.md)."""
    p.add_argument("--measure-period", type=_positive_float("--measure-period"), default=None,
                   metavar="TP", help="seconds between measurements, a multiple of the "
                                      "control period (default: [sensing] period, else "
                                      "the control period)")
    p.add_argument("--delay", type=_nonnegative_int("--delay"), default=None, metavar="D",
                   help="whole measurement periods from the instant measured to the "
                        "controller (default: [sensing] delay, else 0)")


def quiet_flag(p) -> None:
    """``--quiet``: no progress bar on stderr (bars show only on a terminal anyway)."""
    p.add_argument("--quiet", "-q", action="store_true",
                   help="no progress bar on stderr (shown only on a terminal, never with --json)")


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``lti-microbots``.

    Returns
    -------
    argparse.ArgumentParser
        The parser; its errors raise :class:`~lti_microbots.base.errors.InputError`
        (exit 2, one line), and each subcommand sets ``func``.
    """
    parser = _Parser(prog="lti-microbots",
                     description="Two magnetic microrobots driven by one shared input: "
                                 "parameters, planning, controllability, closed loop.")
    from .. import __version__

    parser.add_argument("--version", action="version", version=f"lti-microbots {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    for name, what, add_flags, func in _SUBCOMMANDS:
        p = sub.add_parser(name, help=what)
        add_flags(p)
        p.set_defaults(func=func)
    return parser


def _common_flags(p) -> None:
    """``SCENARIO``, ``--json``, ``--out DIR`` and ``--quiet``: every subcommand on a scenario."""
    p.add_argument("scenario", metavar="SCENARIO",
                   help="built-in name (sim1, sim2) or path to a .toml file")
    p.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    p.add_argument("--out", metavar="DIR", help="write files (report, plots, data) there")
    quiet_flag(p)


def _points_flag(p) -> None:
    """``--points N``: samples on the horizon."""
    p.add_argument("--points", type=_positive_int, default=501, metavar="N",
                   help="number of samples on [0, duration] (default 501)")


def _plan_flags(p) -> None:
    """Flags of ``plan``: the reference of Lemma 1 (or a row's maneuver)."""
    _common_flags(p)
    _points_flag(p)
    p.add_argument("--minimum-time", action="store_true",
                   help="a row's [maneuver]: also bisect for the shortest horizon of its "
                        "reachability check (about a dozen IPOPT solves)")


def _controllability_flags(p) -> None:
    """Flags of ``controllability``: Proposition 1 along the reference."""
    _common_flags(p)
    _points_flag(p)
    p.add_argument("--window", type=float, default=None, metavar="S",
                   help="sliding Gramian window [s] (default duration/10)")


def _simulate_flags(p) -> None:
    """Flags of ``simulate``: the closed loop, with its noise, observer and plant overrides."""
    _common_flags(p)
    p.add_argument("--sample-time", type=_positive_float("--sample-time"), default=None,
                   metavar="TS", help="controller period [s] (default: the scenario's)")
    p.add_argument("--noise-std", type=_nonnegative_float("--noise-std"), default=None,
                   metavar="S", help="measurement noise std on all states, SI (default: "
                                     "the scenario's)")
    p.add_argument("--seed", type=_nonnegative_int("--seed"), default=None, metavar="K",
                   help="noise seed (default: the scenario's)")
    p.add_argument("--observer", choices=["none", "ekf"], default=None,
                   help="feed back the state (none) or an EKF estimate (default: the "
                        "scenario's [observer] table, else none)")
    p.add_argument("--measure", choices=MEASURES,
                   default=None, help="measurement model of the observer (EKF) or of the "
                                      "lqg filter (default: the scenario's, else full)")
    p.add_argument("--measure-std", type=_positive_float("--measure-std"), default=None,
                   metavar="S", help="measurement noise std of the observer's outputs, SI: "
                                     "[m] for positions, [m/s] for the velocities of 'full'")
    controller_flags(p)
    start_flags(p)
    p.add_argument("--integral", action="store_true",
                   help="integral action on the mean position error (tvlqr, lqg; sets "
                        "[controller] integral = true)")
    p.add_argument("--vf", type=_finite_float("--vf"), default=None, metavar="V",
                   help="constant blood velocity [m/s] on the true plant, unknown to the "
                        "controller (default 0)")
    sensing_flags(p)


def _observability_flags(p) -> None:
    """Flags of ``observability``: observability along the reference per measurement model."""
    _common_flags(p)
    p.add_argument("--measure", choices=["full", "positions", "single", "centroid"],
                   default=None, help="one measurement model (default: all four)")
    p.add_argument("--measure-std", type=_positive_float("--measure-std"), default=None,
                   metavar="S", help="measurement noise std [m]")
    _points_flag(p)
    p.add_argument("--window", type=_positive_float("--window"), default=None, metavar="S",
                   help="sliding Gramian window [s]")


def _workers_flag(p) -> None:
    """``--workers N``: worker processes of a study."""
    p.add_argument("--workers", type=_positive_int_flag("--workers"), default=1, metavar="N",
                   help="worker processes (default 1: in this process)")


def _montecarlo_flags(p) -> None:
    """Flags of ``montecarlo``: robustness over parameter uncertainty."""
    _common_flags(p)
    p.add_argument("--runs", type=_positive_int_flag("--runs"), default=100, metavar="N",
                   help="number of closed-loop runs (default 100)")
    p.add_argument("--spread", type=_nonnegative_float("--spread"), default=0.05, metavar="S",
                   help="relative spread of the plant parameters, 0 <= S < 1 (default 0.05; "
                        "0: noise and initial-state draws only)")
    p.add_argument("--x0-spread", type=_nonnegative_float("--x0-spread"), default=0.0,
                   metavar="S", help="relative spread of the initial state (default 0)")
    p.add_argument("--seed", type=_nonnegative_int("--seed"), default=0, metavar="K",
                   help="study seed; run i uses a seed derived from (K, i)")
    _workers_flag(p)
    controller_flags(p)
    start_flags(p)
    p.add_argument("--measure", choices=MEASURES, default=None,
                   help="what the lqg filter sees (default: [observer] model, else full)")
    sensing_flags(p)


def _compare_flags(p) -> None:
    """Flags of ``compare``: controllers, periods and measurement models side by side."""
    _common_flags(p)
    p.add_argument("--sample-time", type=_positive_float("--sample-time"), action="append",
                   default=None, metavar="TS",
                   help="controller period [s]; repeat for several (default: the "
                        "scenario's and 10 ms)")
    from ..controllers.registry import kind_names

    p.add_argument("--controller", choices=kind_names(), action="append", default=None,
                   help="controllers to compare; repeat for several (default: the registered "
                        "kinds marked for compare: backstepping, tvlqr, lqg; adaptive only when "
                        "named)")
    p.add_argument("--measure", choices=MEASURES, action="append", default=None,
                   help="measurement models of lqg; repeat for several (default: full, "
                        "positions)")
    start_flags(p)


def _atlas_flags(p) -> None:
    """Flags of ``atlas``: controllability and its cost over a grid of designs."""
    _common_flags(p)
    p.add_argument("--vary", action="append", default=None, metavar="KEY=LO:HI[:N]",
                   help="a scenario key and its range, e.g. design.radius[1]=0.3e-3:0.5e-3:20 "
                        "(N values, default 10); repeat for more axes (heatmaps: 1 or 2)")
    _workers_flag(p)


def _reproduce_flags(p) -> None:
    """Flags of ``reproduce``: the paper's figures and tables (no scenario; ``--out`` defaults)."""
    p.add_argument("--json", action="store_true", help="print one JSON summary on stdout")
    p.add_argument("--out", metavar="DIR", default="reports",
                   help="output directory (default reports/)")
    quiet_flag(p)


#: The subcommands in the order of ``lti-microbots --help``: name, help, flags, function.
_SUBCOMMANDS = (
    ("params", "derived coefficients a, alpha, e, chi", _common_flags, _cmd_params),
    ("plan", "the admissible reference of Lemma 1", _plan_flags, _dispatch("plan")),
    ("controllability", "Proposition 1 along the reference", _controllability_flags,
     _dispatch("controllability")),
    ("simulate", "the sampled-data closed loop", _simulate_flags, _dispatch("simulate")),
    ("observability", "observability along the reference per measurement model",
     _observability_flags, _dispatch("observability")),
    ("montecarlo", "robustness over parameter uncertainty", _montecarlo_flags,
     _dispatch("montecarlo")),
    ("compare", "every controller side by side on the scenario", _compare_flags,
     _dispatch("compare")),
    ("atlas", "controllability and its cost over a grid of designs", _atlas_flags,
     _dispatch("atlas")),
    ("reproduce", "the paper's Figure 2 and Table II", _reproduce_flags, _dispatch("reproduce")),
)


DEBUG_ENV = "LTI_MICROBOTS_DEBUG"


def _one_line(text: str) -> str:
    return str(text).replace("\r", " ").replace("\n", " ").strip()


class _WarningLog:
    """Collects the warnings of a command instead of printing them (see :func:`main`)."""

    def __init__(self):
        self.messages: dict[str, int] = {}
        self.numeric = 0

    def __call__(self, message, category, filename, lineno, file=None, line=None):
        if issubclass(category, RuntimeWarning):  # numpy/scipy arithmetic: not for users
            self.numeric += 1
            return
        text = _one_line(f"{category.__name__}: {message}")[:300]
        if text in self.messages or len(self.messages) < 20:
            self.messages[text] = self.messages.get(text, 0) + 1

    def report(self, stream) -> None:
        for text, n in list(self.messages.items())[:5]:
            stream.write(f"lti-microbots: warning: {text}" + (f" ({n} times)" if n > 1 else "")
                         + "\n")


def _signal_behind(exc: BaseException, terminated: type, late: int | None) -> str | None:
    """``"SIGINT"``/``"SIGTERM"`` when ``exc`` stands for a signal, else None.

    A C extension interrupted inside its module initialisation raises its own
    error (pybind11: ``ImportError: initialization failed``) with the
    KeyboardInterrupt as its cause, or with none; ``late`` is the signal the
    command's handler recorded (:func:`~lti_microbots.base.interrupts.received`).
    """
    seen = set()
    while exc is not None and id(exc) not in seen:
        seen.add(id(exc))
        if isinstance(exc, KeyboardInterrupt):
            return "SIGINT"
        if isinstance(exc, terminated):
            return "SIGTERM"
        exc = exc.__cause__ or exc.__context__
    if late is not None:
        return "SIGINT" if late == signal.SIGINT else "SIGTERM"
    return None


def _interrupted(signal_name: str) -> str:
    try:
        from ..reports.outputs import written_files

        files = written_files()
    except BaseException:  # noqa: BLE001 - interrupted while importing it: nothing written
        files = []
    return _stop_line(signal_name, files)


def _stopped(signal_name: str) -> int:
    """Write :func:`_interrupted` on stderr; the exit status, 130 (SIGINT) or 143 (SIGTERM)."""
    sys.stderr.write(_interrupted(signal_name))
    return 130 if signal_name == "SIGINT" else 143


#: The scenario keys the library names in its errors, and the flags that set them: an error
#: about a value given on the command line names the flag (``--controller``), not the key.
FLAG_OF_KEY = {"controller.kind": ("controller", "--controller"),
               "observer.model": ("measure", "--measure"),
               "observer": ("observer", "--observer"),
               "simulation.sample_time": ("sample_time", "--sample-time"),
               "simulation.noise_std": ("noise_std", "--noise-std"),
               "simulation.seed": ("seed", "--seed"),
               "simulation.vf": ("vf", "--vf"),
               "reference.start": ("start", "--start"),
               "reference.join_time": ("join_time", "--join-time"),
               "controller.integral": ("integral", "--integral"),
               "sensing.period": ("measure_period", "--measure-period"),
               "sensing.delay": ("delay", "--delay")}


def flag_error(exc: InputError, args) -> InputError:
    """``exc`` keyed by the flag that set its value, when a flag did (else ``exc`` itself).

    Parameters
    ----------
    exc : InputError
        An error keyed by a scenario key.
    args : argparse.Namespace
        The parsed command line.

    Returns
    -------
    InputError
        The error to report.
    """
    dest, flag = FLAG_OF_KEY.get(exc.key, (None, None))
    if dest is not None and getattr(args, dest, None) not in (None, False, []):
        return exc.rekeyed(flag)
    return exc


def _run(argv: list[str]) -> int:
    from ..base.errors import InputError
    from ..reports.outputs import prepare_out

    try:
        args = build_parser().parse_args(argv)
    except InputError as exc:  # quote the arguments actually parsed, not sys.argv
        if exc.key != "command line":
            raise
        raise InputError("command line", " ".join(argv), exc.rule) from None
    if getattr(args, "out", None) is not None:  # a bad --out (even '') fails before any
        prepare_out(args.out)                     # computation
    from ..base import progress

    progress.set_enabled(not (getattr(args, "quiet", False) or getattr(args, "json", False)))
    from ..engine.compiled import mode

    mode()  # a bad LTI_MICROBOTS_COMPILED exits 2 before any computation (and any worker)
    try:
        return int(args.func(args) or 0)
    except InputError as exc:
        raise flag_error(exc, args) from None


def main(argv: list[str] | None = None) -> int:
    """Run the command line; return the exit status.

    Parameters
    ----------
    argv : list of str, optional
        The arguments (default ``sys.argv[1:]``).

    Returns
    -------
    int
        0 success, 3 a run that did not converge, 1 failed computation or
        internal error, 2 bad input, 130 SIGINT, 143 SIGTERM; on 1, 2, 130 and
        143 exactly one line on stderr.
    """
    argv = sys.argv[1:] if argv is None else [str(a) for a in argv]
    code = _entry(argv)
    if code in (130, 143) and _is_program():  # interrupted: the line is out; end here, not
        sys.stdout.flush()                     # in the interpreter's teardown (the threads
        sys.stderr.flush()                     # of a stopped worker pool print noise there)
        os._exit(code)
    return code


def _entry(argv: list[str]) -> int:
    """:func:`main` up to its exit status (the command inside its signal handlers)."""
    try:  # the heavy imports; SIGINT here is one line and 130 too
        from ..base.interrupts import Terminated
        from ..reports.outputs import command_recorded

        try:
            with command_recorded(shlex.join(["lti-microbots", *argv])):
                return _main(argv)
        except Terminated:  # between the command's end and command_recorded's exit
            return _stopped("SIGTERM")
    except KeyboardInterrupt:
        return _stopped("SIGINT")
    finally:
        if _is_program():  # the command is over: a late signal ends the process the
            for s in (signal.SIGINT, signal.SIGTERM):  # default way (no traceback)
                signal.signal(s, signal.SIG_DFL)


def _main(argv: list[str]) -> int:
    from ..base.errors import ComputationError, InputError
    from ..base.interrupts import Terminated, received, terminate_as_exception
    from ..reports.outputs import forget_written

    debug = os.environ.get(DEBUG_ENV, "") not in ("", "0")
    forget_written()
    log = _WarningLog()
    try:
        with terminate_as_exception(), warnings.catch_warnings():
            if not debug:
                warnings.simplefilter("default")
                warnings.showwarning = log
            try:
                code = _run(argv)
            except InputError as exc:
                sys.stderr.write(_one_line(f"lti-microbots: error: {exc}") + "\n")
                return 2
            except ComputationError as exc:
                sys.stderr.write(_one_line(f"lti-microbots: failed: {exc}") + "\n")
                return 1
            except BrokenPipeError:
                return 0
            except Exception as exc:  # noqa: BLE001 - the last-resort guard, one line
                signame = _signal_behind(exc, Terminated, received())
                if signame is not None:  # an extension's import turned the signal into
                    return _stopped(signame)  # its own ImportError
                if debug:
                    import traceback

                    traceback.print_exc()
                sys.stderr.write(_one_line(
                    f"lti-microbots: internal error: {type(exc).__name__}: {exc}")[:1000]
                    + f" (set {DEBUG_ENV}=1 for the traceback)\n")
                return 1
        late = received()  # a signal the interpreter dropped inside a finalizer
        if late is not None:
            return _stopped("SIGINT" if late == signal.SIGINT else "SIGTERM")
        if code in (0, 3):  # the library's warnings, once each, on stderr
            log.report(sys.stderr)
        return code
    except KeyboardInterrupt:
        return _stopped("SIGINT")
    except Terminated:
        return _stopped("SIGTERM")
