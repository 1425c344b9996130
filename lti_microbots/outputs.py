"""Where report files go, and how they are written (docs/outputs.md).

Every file a command writes is built here, from a sanitised stem, strictly
inside the output directory (``--out``):

* :func:`prepare_out` checks ``--out`` up front (created if missing, must be a
  writable directory), so a bad ``--out`` fails before any computation with
  exit status 2 and one line naming ``--out``.
* :func:`output_path` names a file ``<stem>_<what>.<ext>``; the stem goes
  through :func:`lti_microbots.reports.file_stem` (``[A-Za-z0-9_.-]``, no
  leading dot, bounded length) and the result is checked to lie in the
  directory itself, whatever the scenario's name was.
* :func:`atomic_open`, :func:`write_text`, :func:`write_json` and
  :func:`save_figure` write to a temporary name in the same directory and
  rename it over the target (:func:`os.replace`), so an interrupted write
  leaves either the old file or the new one, never a truncated one.
* :func:`dumps_json` is the one JSON encoder of the package: non-finite
  numbers become ``null`` (:func:`lti_microbots.reports.json_safe`) and
  ``allow_nan=False`` guarantees strict JSON.

The files written in this process are remembered (:func:`written_files`) so
that an interrupted command can say what it left behind.
"""

from __future__ import annotations

import contextlib
import json
import os
import secrets
from pathlib import Path

from .errors import InputError
from .reports import file_stem, json_safe

__all__ = [
    "OutputError",
    "prepare_out",
    "output_path",
    "atomic_open",
    "write_text",
    "write_json",
    "save_figure",
    "dumps_json",
    "emit_json",
    "written_files",
    "forget_written",
]

#: Longest file name written [bytes] (ext4, APFS and NTFS allow 255).
MAX_NAME_BYTES = 200

_WRITTEN: list[Path] = []


class OutputError(InputError):
    """The output directory, or a file in it, cannot be written (exit status 2).

    An :class:`~lti_microbots.errors.InputError` with the key ``--out``:
    ``--out = '/x/y': cannot create the directory (...)``.

    Parameters
    ----------
    where : str or Path
        The directory or file that cannot be written.
    reason : str
        Why (the rule part of the message).
    """

    def __init__(self, where, reason: str):
        super().__init__("--out", str(where), reason)


def _reason(exc: BaseException) -> str:
    return f"cannot write there ({getattr(exc, 'strerror', None) or exc})"


def prepare_out(out) -> Path:
    """The resolved output directory ``out``, created if missing and checked writable.

    Parameters
    ----------
    out : str or Path
        The ``--out`` argument.

    Returns
    -------
    Path
        Absolute path of the directory.

    Raises
    ------
    OutputError
        ``out`` is empty, names a file, contains a NUL byte, or cannot be
        created or written.
    """
    text = str(out)
    if not text.strip():
        raise OutputError(text, "must name a directory")
    if "\x00" in text:
        raise OutputError(text, "must not contain a NUL byte")
    try:
        path = Path(text).expanduser()
        path.mkdir(parents=True, exist_ok=True)
        path = path.resolve()
        if not path.is_dir():
            raise OutputError(text, "is not a directory")
        fd, probe = _open_temp(path, "probe")
        os.close(fd)
        os.unlink(probe)
    except OutputError:
        raise
    except (OSError, ValueError, RuntimeError) as exc:
        raise OutputError(text, _reason(exc)) from None
    return path


def output_path(out, stem: str | None, what: str, ext: str) -> Path:
    """``out / "<stem>_<what>.<ext>"`` (``"<what>.<ext>"`` when ``stem`` is None), inside ``out``.

    Parameters
    ----------
    out : str or Path
        Output directory (it must exist; see :func:`prepare_out`).
    stem : str or None
        Untrusted stem, usually the scenario's name; sanitised with
        :func:`~lti_microbots.reports.file_stem`. None: a fixed name (one
        scenario per directory, or the paper's ``figure2.png``).
    what : str
        Which report (``"simulation"``, ``"plan_input"``, ...): letters, digits,
        ``_ . -`` only (a programming error otherwise).
    ext : str
        Extension without the dot (``"json"``, ``"png"``, ...).

    Returns
    -------
    Path
        A path whose parent is ``out`` (resolved) and whose name has no
        separator, no NUL byte and at most :data:`MAX_NAME_BYTES` bytes.

    Raises
    ------
    OutputError
        The name would not be a plain file inside ``out`` (never for names
        built from :func:`file_stem`; a second line of defence).
    """
    if not what or file_stem(what) != what or not ext.isalnum():
        raise InputError("output_path name", f"{what}.{ext}",
                         "must be a file stem (file_stem) and an alphanumeric extension")
    name = f"{what}.{ext}" if stem is None else f"{file_stem(stem)}_{what}.{ext}"
    folder = Path(out).resolve()
    path = folder / name
    if (os.sep in name or (os.altsep and os.altsep in name) or "\x00" in name
            or name in (".", "..") or name.startswith(".")
            or len(name.encode("utf-8", "surrogateescape")) > MAX_NAME_BYTES
            or path.parent.resolve() != folder):
        raise OutputError(path, "file name would leave the output directory")
    return path


def _open_temp(folder: Path, name: str):
    """A new file ``.<name>.<random>.tmp`` in ``folder``: (fd, path)."""
    for _ in range(100):
        tmp = folder / f".{name[:MAX_NAME_BYTES]}.{secrets.token_hex(4)}.tmp"
        try:
            fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)
        except FileExistsError:
            continue
        return fd, tmp
    raise FileExistsError(f"no free temporary name in {folder}")


@contextlib.contextmanager
def atomic_open(path, mode: str = "w", *, newline: str | None = None):
    """Open ``path`` for writing through a temporary file renamed over it on success.

    Parameters
    ----------
    path : str or Path
        Target file (its directory must exist).
    mode : str
        ``"w"`` (text, UTF-8) or ``"wb"``.
    newline : str, optional
        As for :func:`open` (``""`` for :mod:`csv`).

    Yields
    ------
    file object
        Write to it; the target appears, complete, when the block ends
        without an exception. On any exception, including
        :class:`KeyboardInterrupt`, the temporary file is removed and the old
        target, if any, is left as it was.

    Raises
    ------
    OutputError
        The file cannot be created, written or renamed.
    """
    if mode not in ("w", "wb"):
        raise InputError("atomic_open mode", mode, "must be 'w' or 'wb'")
    path = Path(path)
    try:
        fd, tmp = _open_temp(path.parent, path.name)
    except (OSError, ValueError) as exc:
        raise OutputError(path.parent, _reason(exc)) from None
    try:
        if mode == "wb":
            fh = os.fdopen(fd, "wb")
        else:
            fh = os.fdopen(fd, "w", encoding="utf-8", newline=newline)
        with fh:
            yield fh
        os.replace(tmp, path)
    except BaseException as exc:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        if isinstance(exc, OSError):
            raise OutputError(path, _reason(exc)) from None
        raise
    _WRITTEN.append(path)


def write_text(path, text: str) -> Path:
    """Write ``text`` (UTF-8) to ``path`` atomically.

    Parameters
    ----------
    path : str or Path
        Target file (its directory must exist).
    text : str
        The content.

    Returns
    -------
    Path
        ``path``, recorded for :func:`written_files`.

    Raises
    ------
    OutputError
        The file cannot be written.
    """
    with atomic_open(path) as fh:
        fh.write(text)
    return Path(path)


def dumps_json(obj, *, indent: int | None = None) -> str:
    """Strict JSON of ``obj``: numpy to Python, inf and NaN to ``null``, ``allow_nan=False``.

    Parameters
    ----------
    obj : object
        Dicts, lists, numbers, strings, numpy scalars and arrays.
    indent : int or None, optional
        As for :func:`json.dumps` (default None: one line).

    Returns
    -------
    str
        The JSON text.

    Examples
    --------
    >>> import math
    >>> from lti_microbots.outputs import dumps_json
    >>> dumps_json({"gap": 1e-3, "bad": math.nan})
    '{"gap": 0.001, "bad": null}'
    """
    return json.dumps(json_safe(obj), indent=indent, allow_nan=False)


def write_json(path, obj, *, indent: int | None = 2) -> Path:
    """Write :func:`dumps_json` of ``obj`` (and a newline) to ``path`` atomically.

    Parameters
    ----------
    path : str or Path
        Target file (its directory must exist).
    obj : object
        The JSON-able object (numpy values allowed).
    indent : int or None, optional
        Indentation (default 2).

    Returns
    -------
    Path
        ``path``, recorded for :func:`written_files`.

    Raises
    ------
    OutputError
        The file cannot be written.
    """
    return write_text(path, dumps_json(obj, indent=indent) + "\n")


def emit_json(obj, stream=None) -> None:
    """Print :func:`dumps_json` of ``obj`` as one line on ``stream``.

    Parameters
    ----------
    obj : object
        The JSON-able object.
    stream : file object, optional
        Where to write (default ``sys.stdout``).
    """
    import sys

    (stream or sys.stdout).write(dumps_json(obj) + "\n")


def save_figure(fig, path, **kwargs) -> Path:
    """``fig.savefig`` into ``path`` atomically (the format follows the extension).

    Parameters
    ----------
    fig : matplotlib.figure.Figure
        The figure (left open; the caller closes it).
    path : str or Path
        Target file, e.g. ``.../sim1_simulation.png``.
    **kwargs
        Passed to :meth:`~matplotlib.figure.Figure.savefig` (``dpi``, ...).

    Returns
    -------
    Path
        ``path``, recorded for :func:`written_files`.

    Raises
    ------
    OutputError
        The file cannot be written.
    """
    path = Path(path)
    kwargs.setdefault("format", path.suffix.lstrip(".") or "png")
    with atomic_open(path, "wb") as fh:
        fig.savefig(fh, **kwargs)
    return path


def written_files() -> list[Path]:
    """The files written through this module since the last :func:`forget_written`.

    Returns
    -------
    list of Path
        In the order written.
    """
    return list(_WRITTEN)


def forget_written() -> None:
    """Start a new list for :func:`written_files` (the CLI calls it per command)."""
    _WRITTEN.clear()
