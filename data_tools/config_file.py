"""Strict configuration files: a YAML mapping onto a frozen dataclass, unknown keys are errors.

Every configurable thing in monodr is one frozen dataclass whose field defaults are its base
configuration and which checks its own values in ``__post_init__`` (with ``require_number``).
A YAML file, and ``key=value`` overrides from a command line, list only what they change; this
module merges them onto the defaults strictly (``check_keys``) with one-line errors that name
the file (and the line, for YAML syntax errors).
"""

from __future__ import annotations

from dataclasses import fields
from pathlib import Path
from typing import Any, TypeVar

T = TypeVar("T")


def check_keys(values: Any, cls: type, where: str = "") -> dict:
    """``values`` itself, after checking that it is a mapping whose keys are fields of ``cls``;
    otherwise ``ValueError`` naming the first unknown key, ``where`` it was found and the known ones.

    Example:
        >>> from dataclasses import dataclass
        >>> @dataclass
        ... class Scene:
        ...     cars: int = 1
        >>> check_keys({"cars": 3}, Scene)
        {'cars': 3}
        >>> check_keys({"car": 3}, Scene, "scene")
        Traceback (most recent call last):
        ...
        ValueError: scene: unknown key 'car' (known: cars)
    """
    prefix = f"{where}: " if where else ""
    if not isinstance(values, dict):
        raise ValueError(f"{prefix}must be a mapping, got {type(values).__name__}")
    known = {f.name for f in fields(cls)}
    unknown = sorted(set(values) - known, key=str)
    if unknown:
        raise ValueError(f"{prefix}unknown key {unknown[0]!r} (known: {', '.join(sorted(known))})")
    return values


def strict_from_dict(cls: type[T], values: Any, what: str = "config") -> T:
    """``cls(**values)`` after checking that ``values`` is a mapping with only known keys
    (missing keys keep the field defaults)."""
    if not isinstance(values, dict):
        raise ValueError(f"a {what} must be a mapping, got {type(values).__name__}")
    return cls(**check_keys(values, cls))


def parse_overrides(items: Any) -> dict:
    """``["steps=50", "decoder.texture_size=16"]`` -> ``{"steps": 50, "decoder": {"texture_size": 16}}``;
    each value is read as YAML (``hypotheses=[h]`` is a list). ``ValueError`` for an item without
    ``=``.

    Example:
        >>> parse_overrides(["steps=50", "scorer=image", "betas=[0.5, 0.9]", "decoder.bound=0.6"])
        {'steps': 50, 'scorer': 'image', 'betas': [0.5, 0.9], 'decoder': {'bound': 0.6}}
    """
    import yaml

    merged: dict = {}
    for item in items or ():
        key, sep, text = str(item).partition("=")
        if not sep or not key.strip():
            raise ValueError(f"--set expects key=value, got {item!r}")
        try:
            value = yaml.safe_load(text)
        except yaml.YAMLError:
            raise ValueError(f"--set {item!r}: the value is not valid YAML") from None
        *parents, last = key.strip().split(".")
        target = merged
        for part in parents:
            target = target.setdefault(part, {})
        target[last] = value
    return merged


def merge(base: dict, overrides: dict) -> dict:
    """``base`` with ``overrides`` applied, nested mappings merged key by key (new dicts)."""
    out = dict(base)
    for key, value in overrides.items():
        out[key] = merge(out[key], value) if isinstance(value, dict) and isinstance(out.get(key), dict) else value
    return out


def _strict_loader():
    """A ``yaml.SafeLoader`` that refuses a mapping key given twice (PyYAML keeps the last one
    silently, so a pasted override would win or lose by its position in the file)."""
    import yaml

    class StrictLoader(yaml.SafeLoader):
        pass

    def mapping(loader, node, deep=False):
        seen = set()
        for key_node, _ in node.value:
            key = loader.construct_object(key_node, deep=deep)
            if key in seen:
                raise yaml.constructor.ConstructorError(None, None, f"duplicate key {key!r}", key_node.start_mark)
            seen.add(key)
        return yaml.SafeLoader.construct_mapping(loader, node, deep)

    StrictLoader.add_constructor(yaml.resolver.BaseResolver.DEFAULT_MAPPING_TAG, mapping)
    return StrictLoader


def read_yaml(path: str | Path) -> Any:
    """The parsed YAML document (``{}`` for an empty file); ``ValueError`` with the line on bad
    syntax or on a key given twice in one mapping.

    Example:
        >>> import tempfile, os
        >>> with tempfile.NamedTemporaryFile("w", suffix=".yaml", delete=False) as handle:
        ...     _ = handle.write("steps: 3\\nsteps: 4\\n")
        >>> try:
        ...     read_yaml(handle.name)
        ... except ValueError as error:
        ...     print(str(error).split(": ", 1)[1])
        duplicate key 'steps' at line 2
        >>> os.unlink(handle.name)
    """
    import yaml

    try:
        values = yaml.load(Path(path).read_text(), Loader=_strict_loader())
    except yaml.YAMLError as error:
        mark = getattr(error, "problem_mark", None)
        line = f" at line {mark.line + 1}" if mark is not None else ""
        problem = getattr(error, "problem", None) or ""
        if problem.startswith("duplicate key"):
            raise ValueError(f"{path}: {problem}{line}") from None
        raise ValueError(f"{path}: not valid YAML{line}") from None
    return {} if values is None else values


def load_yaml_config(cls: type[T], path: str | Path | None = None, overrides: dict | None = None) -> T:
    """``cls``'s defaults, then the YAML file at ``path`` (if any), then ``overrides`` (see
    ``parse_overrides``), through ``cls.from_dict``; errors are prefixed with the path."""
    values = read_yaml(path) if path is not None else {}
    where = str(path) if path is not None else "--set"
    try:
        if overrides:
            if not isinstance(values, dict):
                raise ValueError(f"a config must be a mapping, got {type(values).__name__}")
            values = merge(values, overrides)
            where = f"{path} + --set" if path is not None else "--set"
        return cls.from_dict(values)  # type: ignore[attr-defined]
    except (TypeError, ValueError) as error:
        raise ValueError(f"{where}: {error}") from None


def require_number(
    value: Any, name: str, low: float | None = None, high: float | None = None, integer: bool = False
) -> None:
    """``ValueError`` unless ``value`` is a finite number (an int if ``integer``) in [low, high]."""
    import math

    kind = "an integer" if integer else "a number"
    ok_type = isinstance(value, int) if integer else isinstance(value, (int, float))
    if isinstance(value, bool) or not ok_type or not math.isfinite(value):
        raise ValueError(f"{name} must be {kind}, got {value!r}")
    if (low is not None and value < low) or (high is not None and value > high):
        bounds = f">= {low}" if high is None else (f"<= {high}" if low is None else f"in [{low}, {high}]")
        raise ValueError(f"{name} must be {bounds}, got {value!r}")
