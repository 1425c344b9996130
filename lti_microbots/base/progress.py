"""Progress of long jobs: a tqdm bar on stderr, only on a terminal, never with ``--quiet``.

Every loop that can run past a few seconds takes a ``progress`` callable
(``progress(n)`` advances by n steps, ``progress("text")`` names the step) and
:func:`progress_bar` makes one::

    with progress_bar(total=len(items), unit="run", desc="montecarlo") as bar:
        for item in items:
            work(item)
            bar(1)

Off a terminal (CI, pipes, ``--json`` output) or when disabled the bar is a
no-op, so stdout stays clean and nothing is written to stderr. The CLI turns
the bar off with ``--quiet`` (module flag :data:`ENABLED`).
"""

from __future__ import annotations

import sys

__all__ = ["ENABLED", "Progress", "progress_bar", "set_enabled", "report"]

#: Whether bars may be shown at all (the CLI's ``--quiet`` and ``--json`` set it False).
ENABLED = True


def set_enabled(flag: bool) -> None:
    """Allow (True) or forbid (False) progress bars for this process.

    Parameters
    ----------
    flag : bool
        True: bars show on a terminal; False: never.
    """
    global ENABLED
    ENABLED = bool(flag)


class Progress:
    """A progress callable: ``bar(n)`` advances, ``bar("text")`` names the current step.

    Parameters
    ----------
    total : int or None
        Number of steps (None: unknown).
    unit : str
        Name of a step ("run", "case", "point").
    desc : str
        What is being done (shown left of the bar).
    enabled : bool or None
        Force on (True) or off (False); default: :data:`ENABLED` and stderr is
        a terminal.
    """

    def __init__(self, total: int | None = None, *, unit: str = "step", desc: str = "",
                 enabled: bool | None = None):
        self.bar = None
        self._named = False
        on = (ENABLED and _isatty()) if enabled is None else bool(enabled)
        if on:
            try:
                from tqdm import tqdm
            except ImportError:  # pragma: no cover - tqdm is a dependency
                return
            self.bar = tqdm(total=total, unit=unit, desc=desc or None, file=sys.stderr,
                            leave=False, dynamic_ncols=True)

    @property
    def active(self) -> bool:
        """Whether a bar is shown."""
        return self.bar is not None

    def __call__(self, step=1) -> None:
        """Advance by ``step`` (int) or show ``step`` (str) as the current step.

        Parameters
        ----------
        step : int or str
            Steps done since the last call, or the name of the step now
            starting (the previous named step then counts as done).
        """
        if self.bar is None:
            return
        if isinstance(step, str):  # a named step: shown, and counted once it is done
            if self._named:
                self.bar.update(1)
            self._named = True
            self.bar.set_postfix_str(step[:60], refresh=True)
        else:
            self.bar.update(int(step))

    def close(self) -> None:
        """Remove the bar."""
        if self.bar is not None:
            self.bar.close()
            self.bar = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False


def progress_bar(total: int | None = None, *, unit: str = "step", desc: str = "",
                 enabled: bool | None = None) -> Progress:
    """A :class:`Progress` (a context manager): a tqdm bar on a terminal, else a no-op.

    Parameters
    ----------
    total : int or None
        Number of steps (None: unknown).
    unit : str
        Name of a step.
    desc : str
        What is being done.
    enabled : bool or None
        Force on or off (default :data:`ENABLED` and stderr is a terminal).

    Returns
    -------
    Progress
        Call it with a number of steps done, or a string naming the current step.
    """
    return Progress(total, unit=unit, desc=desc, enabled=enabled)


def report(progress, step=1) -> None:
    """Call ``progress(step)`` when ``progress`` is given (loops take ``progress=None``).

    Parameters
    ----------
    progress : callable or None
        A :class:`Progress` or any callable taking an int or a str.
    step : int or str
        Steps done, or the name of the current step.
    """
    if progress is not None:
        progress(step)


def _isatty() -> bool:
    try:
        return bool(sys.stderr.isatty())
    except (AttributeError, ValueError):
        return False
