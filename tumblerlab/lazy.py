"""The lazy package face that every wing uses.

A wing's ``__init__`` names its public objects and the module that holds each; the
module is imported on first use, so ``import sim`` (and ``tumbler --help``) stays fast
and numba compiles nothing until a kernel is needed. This is the pattern of
scikit-image's ``lazy_loader`` (SPEC 1), written for a plain mapping.

Examples
--------
>>> import types
>>> getattr_, dir_, all_ = attach("tumblerlab", {"sphere": ["sphere_volume"]})
>>> all_
['sphere_volume']
>>> round(getattr_("sphere_volume")(0.07) * 1e6, 1)  # cm^3 of a 14 cm sphere
1436.8
"""

from __future__ import annotations

import importlib


def attach(package: str, modules: dict[str, list[str] | tuple[str, ...]]):
    """Return ``__getattr__``, ``__dir__`` and ``__all__`` for a lazy package face.

    Parameters
    ----------
    package : str
        The package's ``__name__``.
    modules : dict
        Submodule name (relative to ``package``) -> the public names it provides.

    Returns
    -------
    getattr_, dir_ : callables
        Assign them to the package's ``__getattr__`` and ``__dir__``.
    all_ : list of str
        The sorted public names, for ``__all__``.
    """
    where = {name: module for module, names in modules.items() for name in names}
    all_ = sorted(where)

    def __getattr__(name):
        module = where.get(name)
        if module is None:
            raise AttributeError(f"module {package!r} has no attribute {name!r}")
        return getattr(importlib.import_module(f".{module}", package), name)

    def __dir__():
        return list(all_)

    return __getattr__, __dir__, all_
