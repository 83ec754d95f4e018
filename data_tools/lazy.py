"""Package faces that import nothing until a name is used.

Every command imports its package before it parses its arguments; a package whose
``__init__`` imported its modules would load torch (seconds) before ``--help`` could answer.
``lazy_names`` gives a package a module ``__getattr__`` (PEP 562) that imports each public name
from its home module on first use: ``from fit import evaluate`` and ``fit.evaluate`` work, and
``import fit.commands.fit_kitti`` stays light.

Example:
    >>> import sys
    >>> get = lazy_names("example", {"sqrt": "math"})
    >>> get("sqrt")(9.0)
    3.0
    >>> get("cbrt")
    Traceback (most recent call last):
    ...
    AttributeError: module 'example' has no attribute 'cbrt'
"""

from __future__ import annotations

from importlib import import_module
from typing import Callable


def lazy_names(package: str, homes: dict[str, str]) -> Callable[[str], object]:
    """A module ``__getattr__`` for ``package``: ``homes`` maps each public name to the module
    (absolute dotted path) that defines it."""

    def __getattr__(name: str) -> object:
        if name not in homes:
            raise AttributeError(f"module {package!r} has no attribute {name!r}")
        return getattr(import_module(homes[name]), name)

    return __getattr__
