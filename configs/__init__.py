"""The shipped YAML configs, installed with the package (a built wheel has them too).

``config_path(name)`` is the one way code finds them; ``names()`` lists them. A command's
``--config`` takes a path or a short name of its family (``by_name``): for fit-kitti ``fit``,
``kitti`` and ``paper`` (``fit.yaml``, ``fit_kitti.yaml``, ``fit_paper.yaml``).

Example:
    >>> config_path("fit.yaml").name
    'fit.yaml'
    >>> "fit_paper.yaml" in names()
    True
    >>> by_name("kitti", "fit").name, short_names("prior")
    ('fit_kitti.yaml', ['cpu', 'paper'])
"""

from __future__ import annotations

from pathlib import Path

__all__ = ["by_name", "config_path", "names", "short_names"]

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


def short_names(family: str) -> list[str]:
    """The short names of the shipped configs of ``family`` (``fit``, ``prior``, ``synth``):
    ``<family>_<name>.yaml`` is ``name``, ``<family>.yaml`` is ``family`` itself."""
    found = [n[len(family) + 1 : -5] for n in names() if n.startswith(f"{family}_")]
    return sorted(found + ([family] if (_HERE / f"{family}.yaml").is_file() else []))


def by_name(name: str, family: str) -> Path | None:
    """The shipped config of ``family`` that ``name`` names (see ``short_names``), or None."""
    if name not in short_names(family):
        return None
    return _HERE / (f"{family}.yaml" if name == family else f"{family}_{name}.yaml")
