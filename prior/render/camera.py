"""Pinhole camera maths: the one projection (``perspective``) and the intrinsics of a resized box crop.

Conventions (all of monodr): camera frame x right, y down, z forward, metres. Pixel
coordinates (u, v) have their origin at the *centre* of the top-left pixel (OpenCV / KITTI), so
pixel (row i, column j) is centred at (u, v) = (j, i) and covers [j - 0.5, j + 0.5].
"""

from __future__ import annotations

from typing import Sequence

import torch

from .checks import check_image_size, check_tensor


def check_intrinsics(K: torch.Tensor, name: str = "K", sizes: dict | None = None) -> dict:
    """Check ``K: (B, 3, 3)``: finite, last row (0, 0, 1), invertible (fx * fy != 0)."""
    sizes = check_tensor(K, name, ("B", 3, 3), sizes, floating=True, finite=True)
    last = K[:, 2]
    expected = torch.tensor([0.0, 0.0, 1.0], dtype=K.dtype, device=K.device)
    if K.shape[0] and not bool(torch.allclose(last, expected.expand_as(last))):
        raise ValueError(f"{name} must have last row (0, 0, 1), got {last[0].tolist()}")
    det = torch.linalg.det(K) if K.shape[0] else K.new_ones(0)
    if bool((det.abs() < 1e-12).any()):
        raise ValueError(f"{name} must be invertible, got determinant {det.abs().min().item():.3g}")
    return sizes


def perspective(points: torch.Tensor, matrix: torch.Tensor, min_depth: float | None = None) -> torch.Tensor:
    """The one perspective projection of monodr, unchecked (``project`` is the checked verb).

    points: (..., N, 3) camera frame, metres. matrix: intrinsics K, (3, 3) or batched (B, 3, 3),
    or a KITTI projection P = [K | t] (3, 4), whose translation column is added before the
    divide. min_depth: clamp the divisor at this (None: divide as it is).
    Returns (..., N, 2) pixels (u, v), the dtype of ``points``.

    >>> P = torch.tensor([[100.0, 0, 32, 5], [0, 100.0, 24, 0], [0, 0, 1, 0]])
    >>> perspective(torch.tensor([[0.1, -0.2, 2.0]]), P)
    tensor([[39.5000, 14.0000]])
    """
    # Computed as (3, N) rows, matrix @ points^T: the same three-term dot products as
    # points @ matrix^T, but a 3-row matrix product instead of one with an inner size of 3,
    # which the CPU's matrix kernels run several times slower.
    rows = points.transpose(-1, -2)
    if matrix.shape[-1] == 4:
        homogeneous = matrix[:, :3] @ rows + matrix[:, 3:]
    else:
        homogeneous = matrix @ rows
    depth = homogeneous[..., 2:3, :] if min_depth is None else homogeneous[..., 2:3, :].clamp(min=min_depth)
    return (homogeneous[..., :2, :] / depth).transpose(-1, -2)


def pixels_and_depth(points: torch.Tensor, K: torch.Tensor) -> torch.Tensor:
    """(..., N, 3) camera-frame points -> (..., N, 3) of (u, v, z): ``perspective``'s pixel
    position and the camera depth, unchecked (what the rasteriser works on).

    >>> pixels_and_depth(torch.tensor([[0.1, -0.2, 2.0]]), torch.tensor([[100.0, 0, 32], [0, 100.0, 24], [0, 0, 1]]))
    tensor([[37., 14.,  2.]])
    """
    return torch.cat([perspective(points, K), points[..., 2:3]], dim=-1)


def project(points: torch.Tensor, K: torch.Tensor) -> torch.Tensor:
    """Project camera-frame points to pixels (checked; ``perspective`` is the math).

    points: (B, N, 3) float, camera frame, metres (z > 0 for meaningful results).
    K: (B, 3, 3) intrinsics.
    Returns (B, N, 2) pixel coordinates (u, v), same dtype.

    >>> K = torch.tensor([[[100.0, 0, 32], [0, 100.0, 24], [0, 0, 1]]])
    >>> project(torch.tensor([[[0.1, -0.2, 2.0]]]), K)
    tensor([[[37., 14.]]])
    """
    sizes = check_tensor(points, "points", ("B", "N", 3), floating=True)
    check_intrinsics(K, sizes=sizes)
    return perspective(points, K)


def crop_intrinsics(K: torch.Tensor, boxes: torch.Tensor, crop_size: Sequence[int]) -> torch.Tensor:
    """Intrinsics of the camera that sees box ``boxes`` resized to ``crop_size``.

    Rendering with the returned K gives exactly the image-space crop ``[x1, x2] x [y1, y2]``
    of the full render, resampled to (Hc, Wc): the box edges map to the crop's outer pixel
    edges (u' = -0.5 at x1 and Wc - 0.5 at x2), so no image-sized buffer is ever made.

    K: (B, 3, 3) full-image intrinsics.
    boxes: (B, 4) float ``x1, y1, x2, y2`` in full-image pixels, x2 > x1, y2 > y1.
    crop_size: (Hc, Wc).
    Returns (B, 3, 3) crop intrinsics.

    >>> K = torch.tensor([[[700.0, 0, 600], [0, 700.0, 180], [0, 0, 1]]])
    >>> crop_intrinsics(K, torch.tensor([[500.0, 100, 700, 200]]), (64, 128))[0]
    tensor([[448.0000,   0.0000,  63.5000],
            [  0.0000, 448.0000,  50.7000],
            [  0.0000,   0.0000,   1.0000]])
    """
    sizes = check_intrinsics(K)
    check_tensor(boxes, "boxes", ("B", 4), sizes, floating=True, finite=True)
    crop_h, crop_w = check_image_size(crop_size, "crop_size")
    width = boxes[:, 2] - boxes[:, 0]
    height = boxes[:, 3] - boxes[:, 1]
    if bool((width <= 0).any() | (height <= 0).any()):
        raise ValueError("boxes must have x2 > x1 and y2 > y1, got an empty or inverted box")
    scale_x = crop_w / width
    scale_y = crop_h / height
    # u' = (u - x1) * scale_x - 0.5 applied to the rows of K.
    row_u = K[:, 0] * scale_x[:, None] - K[:, 2] * (boxes[:, 0] * scale_x + 0.5)[:, None]
    row_v = K[:, 1] * scale_y[:, None] - K[:, 2] * (boxes[:, 1] * scale_y + 0.5)[:, None]
    return torch.stack([row_u, row_v, K[:, 2]], dim=1)
