"""The shipped YAML configs, installed with the package (a built wheel has them too).

``config_path(name)`` is the one way code finds them; ``names()`` lists them.

Example:
    >>> config_path("fit.yaml").name
    'fit.yaml'
    >>> "fit_paper.yaml" in names()
    True
"""

from __future__ import annotations

from pathlib import Path

__all__ = ["config_path", "names"]

_HERE = Path(__file__).resolve().parent


def names() -> list[str]:
    """The shipped config files' names, sorted."""
    return sorted(p.name for p in _HERE.glob("*.yaml"))


def config_path(name: str) -> Path:
    """The path of the shipped config ``name`` (e.g. ``"fit.yaml"``); ``ValueError`` naming the
    shipped ones when there is no such file."""
    path = _HERE / name
    if not path.is_file():
        raise ValueError(f"no shipped config {name!r} (shipped: {', '.join(names())})")
    return path
