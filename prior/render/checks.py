"""Input checks shared by every public function: each raises ``ValueError`` naming the argument.

Shapes are written with the project's fixed letters (B batch, V vertices, F faces, ...). A
letter binds to the first size it meets, so ``verts (B, V, 3)`` and ``K (B, 3, 3)`` must agree
on B.
"""

from __future__ import annotations

from typing import Dict, Sequence, Union

import torch

Dim = Union[int, str]


def _format(shape: Sequence[Dim]) -> str:
    return "(" + ", ".join(str(s) for s in shape) + ")"


def check_tensor(
    value: object,
    name: str,
    shape: Sequence[Dim],
    sizes: Dict[str, int] | None = None,
    *,
    floating: bool | None = None,
    finite: bool = False,
) -> Dict[str, int]:
    """Check that ``value`` is a tensor of ``shape``; bind letters into ``sizes`` and return it.

    >>> check_tensor(torch.zeros(2, 5, 3), "verts", ("B", "V", 3))
    {'B': 2, 'V': 5}
    >>> check_tensor(torch.zeros(2, 5), "verts", ("B", "V", 3))
    Traceback (most recent call last):
    ...
    ValueError: verts must be (B, V, 3), got (2, 5)
    """
    sizes = {} if sizes is None else sizes
    if not isinstance(value, torch.Tensor):
        raise ValueError(f"{name} must be a torch.Tensor {_format(shape)}, got {type(value).__name__}")
    got = tuple(value.shape)
    if len(got) != len(shape):
        raise ValueError(f"{name} must be {_format(shape)}, got {_format(got)}")
    for want, have in zip(shape, got):
        if isinstance(want, int):
            if want != have:
                raise ValueError(f"{name} must be {_format(shape)}, got {_format(got)}")
        elif want in sizes and sizes[want] != have:
            raise ValueError(f"{name} must be {_format(shape)} with {want}={sizes[want]}, got {_format(got)}")
        else:
            sizes[want] = have
    if floating is True and not value.is_floating_point():
        raise ValueError(f"{name} must be a floating-point tensor, got {value.dtype}")
    if floating is False and (value.is_floating_point() or value.is_complex()):
        raise ValueError(f"{name} must be an integer tensor, got {value.dtype}")
    # The sum of finite values is finite unless it overflows, so the exact test runs only
    # then: one reduction instead of an elementwise pass on the hot path.
    if finite and value.numel() and not bool(torch.isfinite(value.sum())) and not bool(torch.isfinite(value).all()):
        raise ValueError(f"{name} must be finite, got {int((~torch.isfinite(value)).sum())} non-finite values")
    return sizes


def check_image_size(image_size: object, name: str = "image_size") -> tuple[int, int]:
    """Return ``(H, W)`` from a pair of positive ints, or raise."""
    try:
        height, width = (int(v) for v in image_size)  # type: ignore[union-attr]
        ok = all(int(v) == v for v in image_size)  # type: ignore[union-attr]
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a pair (H, W) of positive ints, got {image_size!r}") from None
    if not ok or height <= 0 or width <= 0:
        raise ValueError(f"{name} must be a pair (H, W) of positive ints, got {image_size!r}")
    return height, width
