"""Interrupts and worker processes: SIGINT/SIGTERM end a command cleanly, no orphans.

* :func:`terminate_as_exception` turns SIGTERM into :class:`Terminated` (a
  :class:`BaseException`, like :class:`KeyboardInterrupt` for SIGINT), so that
  ``finally`` blocks run, temporary files are removed and worker pools are
  stopped. The CLI maps them to exit status 130 (SIGINT) and 143 (SIGTERM).
* :func:`worker_pool` is a :class:`~concurrent.futures.ProcessPoolExecutor`
  whose workers ignore SIGINT (the parent decides), die on SIGTERM, and
  watch their parent: a worker whose parent has gone (``os.getppid()``
  changed) exits within :data:`WATCHDOG_PERIOD` seconds, so that no worker
  outlives a killed study and keeps its caller's pipes open. (Linux's
  ``prctl(PR_SET_PDEATHSIG)`` is not used: it fires when the *thread* that
  started the worker ends, which for a pool is not the parent's death.)
* :func:`stop_pool` ends a pool at once: pending work cancelled, workers
  terminated (then killed if they do not stop within a second).
"""

from __future__ import annotations

import os
import signal
import threading
import time
from contextlib import contextmanager
from typing import TYPE_CHECKING

if TYPE_CHECKING:  # imported by worker_pool: the CLI start needs no process pool
    from concurrent.futures import ProcessPoolExecutor

__all__ = [
    "Terminated",
    "WATCHDOG_PERIOD",
    "terminate_as_exception",
    "received",
    "worker_pool",
    "stop_pool",
]

#: Seconds between two checks of a worker on its parent.
WATCHDOG_PERIOD = 0.25


class Terminated(BaseException):  # noqa: N818 - named like KeyboardInterrupt
    """SIGTERM received (raised in the main thread by :func:`terminate_as_exception`).

    Parameters
    ----------
    signum : int, optional
        The signal number (default ``signal.SIGTERM``).
    """

    def __init__(self, signum: int = signal.SIGTERM):
        super().__init__(f"terminated by signal {signum}")
        self.signum = signum


_RECEIVED: list[int] = []
#: The process that installed the handlers (a forked worker inherits them).
_OWNER: list[int] = []


def _raise_for(signum, frame):  # noqa: ARG001 - signal handler signature
    if _OWNER and os.getpid() != _OWNER[-1]:
        # a worker forked from the command, signalled before its initializer
        # reset the handlers: end quietly, as SIG_DFL would
        os._exit(128 + signum)
    _RECEIVED.append(signum)
    if signum == signal.SIGINT:
        raise KeyboardInterrupt
    raise Terminated(signum)


def received() -> int | None:
    """The last signal caught inside :func:`terminate_as_exception`.

    An exception raised by a signal handler while Python runs a finalizer or
    ``__del__`` is printed and dropped by the interpreter; this flag lets the
    CLI honour such a signal anyway once the command returns.

    Returns
    -------
    int or None
        The signal number, None if none was caught.
    """
    return _RECEIVED[-1] if _RECEIVED else None


def _unraisable(hook):
    def quiet(unraisable):
        if issubclass(unraisable.exc_type, KeyboardInterrupt | Terminated):
            return  # recorded by _raise_for; the CLI reports it on one line
        hook(unraisable)

    return quiet


@contextmanager
def terminate_as_exception():
    """Within the block SIGINT raises KeyboardInterrupt and SIGTERM :class:`Terminated`.

    A signal that is ignored when the block starts (SIG_IGN inherited from the
    parent: ``nohup``, a background job of a non-interactive shell) stays ignored.

    Both are recorded for :func:`received`, also when they fire inside a
    finalizer (where the interpreter drops them); such a dropped one prints
    nothing. Outside the main thread (where handlers cannot be installed) the
    block runs unchanged. The previous handlers are restored afterwards.

    Yields
    ------
    None
        A context manager: ``with terminate_as_exception(): ...``.
    """
    _RECEIVED.clear()
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    import sys

    _OWNER[:] = [os.getpid()]
    # an ignored signal stays ignored (as at start-up, and as Python itself does): a
    # command started under nohup or in the background of a shell keeps ignoring Ctrl-C
    previous = {s: signal.signal(s, _raise_for) for s in (signal.SIGINT, signal.SIGTERM)
                if signal.getsignal(s) is not signal.SIG_IGN}
    hook, sys.unraisablehook = sys.unraisablehook, _unraisable(sys.unraisablehook)
    try:
        yield
    finally:
        for s, h in previous.items():
            signal.signal(s, h)
        sys.unraisablehook = hook


def _watch_parent(parent: int) -> None:
    while True:
        time.sleep(WATCHDOG_PERIOD)
        if os.getppid() != parent:
            os._exit(1)


def _init_worker(parent: int) -> None:
    """Initializer of :func:`worker_pool`'s processes (see the module notes)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    if os.getppid() != parent:  # parent already gone (or a fork server between us)
        parent = os.getppid()
    threading.Thread(target=_watch_parent, args=(parent,), daemon=True,
                     name="lti-microbots-parent-watchdog").start()


def worker_pool(workers: int) -> ProcessPoolExecutor:
    """A process pool of ``workers`` processes that die with their parent.

    Parameters
    ----------
    workers : int
        Number of worker processes (>= 1); each watches this process and exits
        when it goes (a killed parent leaves no orphans).

    Returns
    -------
    concurrent.futures.ProcessPoolExecutor
        The pool; stop it with :func:`stop_pool`.
    """
    from concurrent.futures import ProcessPoolExecutor

    return ProcessPoolExecutor(max_workers=workers, initializer=_init_worker,
                               initargs=(os.getpid(),))


def _children() -> set:
    import multiprocessing

    return set(multiprocessing.active_children())


def stop_pool(pool: ProcessPoolExecutor, *, grace: float = 1.0) -> None:
    """Cancel the pending work of ``pool`` and end its worker processes now.

    Parameters
    ----------
    pool : ProcessPoolExecutor
        A pool made by :func:`worker_pool` (or any process pool).
    grace : float
        Seconds [s] the workers get to exit after SIGTERM before SIGKILL.
    """
    procs = list((getattr(pool, "_processes", None) or {}).values()) or list(_children())
    for p in procs:
        if p.is_alive():
            p.terminate()
    deadline = time.monotonic() + grace
    for p in procs:
        p.join(max(0.0, deadline - time.monotonic()))
        if p.is_alive():
            p.kill()
            p.join(grace)
    pool.shutdown(wait=False, cancel_futures=True)
