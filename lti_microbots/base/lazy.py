"""Lazy package namespaces (PEP 562) and the deprecation path of names that moved.

Every package of ``lti_microbots`` exports the public names of its modules,
but imports a module only when one of its names is first asked for, so that
``import lti_microbots`` (and the command line's ``--help``) stays cheap:
python-control, scipy.signal, sympy and matplotlib load only when a name
that needs them is used.

A name that moved (the flat modules of earlier releases, and names that
moved between modules) keeps working from its old path: the first access
gives a :class:`DeprecationWarning` that names the new home
(:mod:`lti_microbots.base.former_names` holds the table).

Examples
--------
>>> import warnings
>>> with warnings.catch_warnings(record=True) as caught:
...     warnings.simplefilter("always")
...     from lti_microbots.kernel import run_loop
>>> run_loop.__module__
'lti_microbots.engine.kernel'
>>> "lti_microbots.engine.kernel" in str(caught[0].message)
True
"""

from __future__ import annotations

import importlib
import importlib.abc
import importlib.util
import sys
import types
import warnings

__all__ = ["attach", "former_attribute", "install_former_modules"]


def attach(package: str, submodules: dict[str, tuple[str, ...]], *,
           subpackages: tuple[str, ...] = (), former: str | None = None):
    """Lazy ``__getattr__``, ``__dir__`` and ``__all__`` for ``package``.

    Parameters
    ----------
    package : str
        The package's ``__name__``.
    submodules : dict of str to tuple of str
        For each submodule (relative name), the public names it exports
        through the package.
    subpackages : tuple of str, optional
        Subpackages (relative names, themselves lazy namespaces made by
        :func:`attach`) whose whole ``__all__`` the package exports too: their
        table is written once, in the subpackage. Importing ``package`` imports
        these subpackages' ``__init__`` (which import none of their modules).
    former : str, optional
        The name of the flat module this package replaces (``"scenario"`` for
        ``lti_microbots.scenario``): names it used to hold that now live
        elsewhere resolve with a :class:`DeprecationWarning`.

    Returns
    -------
    __getattr__ : callable
        Module-level ``__getattr__`` (PEP 562).
    __dir__ : callable
        Module-level ``__dir__``.
    __all__ : list of str
        The exported names, sorted.
    """
    where = {name: sub for sub in subpackages
             for name in importlib.import_module(f"{package}.{sub}").__all__}
    where.update({name: sub for sub, names in submodules.items() for name in names})
    clash = sorted(set(where) & (set(submodules) | set(subpackages)))
    if clash:  # a name that shadows a submodule would hide it
        raise RuntimeError(f"{package}: names equal to submodules {clash}")

    def __getattr__(name: str):
        sub = where.get(name)
        if sub is not None:
            value = getattr(importlib.import_module(f"{package}.{sub}"), name)
            setattr(sys.modules[package], name, value)  # later lookups skip this function
            return value
        if former is not None:
            found = former_attribute(former, name, stacklevel=3)
            if found is not _MISSING:
                return found
        raise AttributeError(f"module {package!r} has no attribute {name!r}")

    def __dir__():
        return sorted(set(where) | set(submodules) | set(subpackages)
                      | set(vars(sys.modules[package])))

    return __getattr__, __dir__, sorted(where)


_MISSING = object()


def _table() -> dict:
    from .former_names import FORMER

    return FORMER


def former_attribute(old: str, name: str, *, stacklevel: int = 2):
    """Resolve ``lti_microbots.<old>.<name>`` through the table of moved names.

    Parameters
    ----------
    old : str
        The former module (``"kernel"``), or ``""`` for the top level.
    name : str
        The name asked for.
    stacklevel : int, optional
        Passed to :func:`warnings.warn` (the caller of the attribute access).

    Returns
    -------
    object
        The object at its new home (after a :class:`DeprecationWarning`
        naming it), or a private sentinel when the name never lived there.
    """
    home = _table().get(old, {}).get(name)
    if home is None:
        return _MISSING
    where = f"lti_microbots.{old}.{name}" if old else f"lti_microbots.{name}"
    warnings.warn(f"{where} has moved: import {name} from lti_microbots.{home} "
                  "(the old path will be removed in a future release)",
                  DeprecationWarning, stacklevel=stacklevel)
    return getattr(importlib.import_module(f"lti_microbots.{home}"), name)


class _FormerModule(types.ModuleType):
    """A flat module of an earlier release: every attribute resolves to its new home."""

    def __getattr__(self, name: str):
        if name.startswith("__"):
            raise AttributeError(name)
        found = former_attribute(self.__name__.split(".", 1)[1], name, stacklevel=3)
        if found is _MISSING:
            raise AttributeError(f"module {self.__name__!r} has no attribute {name!r} "
                                 "(it moved with the package's layers: see docs/architecture.md)")
        return found

    def __dir__(self):
        return sorted(_table().get(self.__name__.split(".", 1)[1], {}))


class _FormerFinder(importlib.abc.MetaPathFinder, importlib.abc.Loader):
    """Finds ``lti_microbots.<old>`` for the flat modules that no longer exist."""

    def find_spec(self, fullname, path, target=None):
        # appended last to sys.meta_path: a real module or package of that name is found first
        head, _, old = fullname.partition(".")
        if head != "lti_microbots" or not old or "." in old or old not in _table():
            return None
        return importlib.util.spec_from_loader(fullname, self)

    def create_module(self, spec):
        module = _FormerModule(spec.name, f"Former module {spec.name} (moved: see "
                                          "docs/architecture.md); its names resolve to their "
                                          "new homes with a DeprecationWarning.")
        module.__all__ = []  # star-imports of a former module import nothing
        return module

    def exec_module(self, module):
        return None


def install_former_modules() -> None:
    """Serve the former flat modules (``lti_microbots.kernel`` ...) from the table (idempotent)."""
    if not any(isinstance(f, _FormerFinder) for f in sys.meta_path):
        sys.meta_path.append(_FormerFinder())
