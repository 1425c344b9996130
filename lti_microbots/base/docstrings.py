r"""Shared docstring fragments: a parameter or section written once, filled into many docstrings.

Where several functions take the same parameter (or return, or raise, the
same thing), its numpydoc entry is written once as a named fragment of a
:class:`Fragments` table, and each docstring names it with a placeholder
``%(name)s`` on a line of its own. Decorating the function (or class) with
the table fills the placeholders at import time, indented like the
placeholder line, so that ``help()``, Sphinx and numpydoc see the complete
text, in the spirit of scipy's ``doccer`` and matplotlib's ``_docstring``.
A placeholder inside a line takes a one-line fragment. An unknown name is an
error at import time, never a leftover placeholder.

Examples
--------
>>> from lti_microbots.base.docstrings import Fragments
>>> shared = Fragments(path='''
...     path : str or Path
...         The target file.''')
>>> print(shared.fill("Parameters\n----------\n%(path)s"))
Parameters
----------
path : str or Path
    The target file.
"""

from __future__ import annotations

import inspect
import re
from collections.abc import Iterator, Mapping

__all__ = ["PLACEHOLDER", "Fragments"]

#: A placeholder in a docstring: ``%(name)s``.
PLACEHOLDER = re.compile(r"%\((\w+)\)s")


class Fragments(Mapping):
    """A table of named docstring fragments, and the decorator that fills them in.

    Parameters
    ----------
    *bases : Fragments
        Tables whose fragments this one holds too (later ones and ``texts`` win).
    **texts : str
        The fragments, by name; each is dedented (:func:`inspect.cleandoc`),
        so it may be written indented like the docstrings it goes into.

    Examples
    --------
    >>> from lti_microbots.base.docstrings import Fragments
    >>> Fragments(unit="Unit [m].").fill("x : float\\n    Position. %(unit)s")
    'x : float\\n    Position. Unit [m].'
    """

    def __init__(self, *bases: Fragments, **texts: str):
        self._texts: dict[str, str] = {}
        for base in bases:
            self._texts.update(base)
        self._texts.update({name: inspect.cleandoc(text) for name, text in texts.items()})

    def __getitem__(self, name: str) -> str:
        return self._texts[name]

    def __iter__(self) -> Iterator[str]:
        return iter(self._texts)

    def __len__(self) -> int:
        return len(self._texts)

    def fill(self, doc: str) -> str:
        """``doc`` with every ``%(name)s`` replaced by its fragment.

        Parameters
        ----------
        doc : str
            The docstring. A placeholder alone on its line takes a fragment of
            any length, each of its lines indented like the placeholder; one
            inside a line takes a one-line fragment.

        Returns
        -------
        str
            The filled text (other ``%`` signs are left as they are).

        Raises
        ------
        KeyError
            A placeholder names no fragment of the table.
        ValueError
            A fragment of several lines stands inside a line.
        """
        lines = []
        for line in doc.split("\n"):
            alone = PLACEHOLDER.fullmatch(line.strip())
            if alone:
                indent = line[: len(line) - len(line.lstrip())]
                lines.extend(indent + part if part else ""
                             for part in self._text(alone[1]).split("\n"))
            else:
                lines.append(PLACEHOLDER.sub(lambda m: self._inline(m[1]), line))
        return "\n".join(lines)

    def _text(self, name: str) -> str:
        if name not in self._texts:
            raise KeyError(f"no docstring fragment {name!r} (the table has {sorted(self._texts)})")
        return self._texts[name]

    def _inline(self, name: str) -> str:
        text = self._text(name)
        if "\n" in text:
            raise ValueError(f"docstring fragment {name!r} has several lines: put "
                             f"its placeholder on a line of its own")
        return text

    def __call__(self, obj):
        """Fill the placeholders of ``obj.__doc__`` in place (a decorator).

        Parameters
        ----------
        obj : function or class
            What to document (nothing happens without a docstring, as under
            ``python -OO``).

        Returns
        -------
        function or class
            ``obj`` itself.
        """
        if obj.__doc__:
            obj.__doc__ = self.fill(obj.__doc__)
        return obj
