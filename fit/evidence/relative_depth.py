"""Metres from an affine-invariant inverse depth map, fitted on the road.

Many monocular depth networks (MiDaS, Depth Anything's relative models) predict inverse depth
up to an unknown scale and shift per image: ``r = a / w + b`` with a > 0, where w is the
metric depth the map should have held (w = z + P2[2, 3], the depth along camera 2's axis).
The road fixes both unknowns: with the camera ``camera_height`` above a level road, each
road pixel's true depth is known (``fit.evidence.road.road_depth``), so a line through the pairs
(1 / w_road, r) over the visible road gives a and b.

Which pixels are road is not known. The candidates are the lower 45 % of the image outside
every detection mask and below the horizon; kerbs, walls and undetected cars are outliers.
The line is found by RANSAC on pairs of candidates (a fixed seed: the same map gives the same
metres), counting a candidate as an inlier when the line puts it within ``tolerance`` (relative
depth error) of the road, then refitted by least squares in relative depth on the inliers.
A frame is refused (``RelativeDepthError``) when fewer than ``min_pixels`` candidates are
inliers, when they are under ``min_fraction`` of the candidates, or when the fit says the map
does not grow towards the camera (a <= 0).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fit.evidence.road import road_depth

MAX_DEPTH = 200.0


class RelativeDepthError(ValueError):
    """Too little road in view to fix a relative map's scale and shift; one line."""


@dataclass(frozen=True)
class RelativeDepthFit:
    """depth: (H, W) float32 metres, 0 where invalid (non-finite, or beyond 200 m); scale, shift:
    the fitted a, b of ``r = a / w + b``; inliers: road pixels that fixed them; candidates:
    pixels that could have been road."""

    depth: np.ndarray
    scale: float
    shift: float
    inliers: int
    candidates: int


def _line(x: np.ndarray, y: np.ndarray, weight: np.ndarray) -> tuple[float, float]:
    """Weighted least-squares y = a x + b."""
    design = np.stack([x, np.ones_like(x)], axis=1) * weight[:, None]
    (a, b), *_ = np.linalg.lstsq(design, y * weight, rcond=None)
    return float(a), float(b)


def metric_from_inverse(
    inverse: np.ndarray,
    masks: np.ndarray,
    P2: np.ndarray,
    camera_height: float = 1.65,
    tolerance: float = 0.1,
    min_pixels: int = 500,
    min_fraction: float = 0.25,
    iterations: int = 300,
) -> RelativeDepthFit:
    """Metric depth from an inverse-relative map ``inverse (H, W)`` float (NaN invalid), given the
    frame's detection ``masks (M, H, W)`` bool (never road) and ``P2 (3, 4)``.

    Example:
        >>> import numpy as np
        >>> P2 = np.array([[700.0, 0, 600, 0], [0, 700, 170, 0], [0, 0, 1, 0]])
        >>> road = road_depth(P2, (300, 1200), 1.65)
        >>> inverse = np.where(road > 0, 3.0 / np.where(road > 0, road, 1) + 0.2, 0.2)  # a = 3, b = 0.2
        >>> fit = metric_from_inverse(inverse, np.zeros((0, 300, 1200), bool), P2)
        >>> near = (road > 0) & (road < 100)
        >>> round(fit.scale, 6), round(fit.shift, 6), bool(np.allclose(fit.depth[near], road[near], rtol=1e-5))
        (3.0, 0.2, True)
    """
    inverse = np.asarray(inverse, dtype=np.float64)
    if inverse.ndim != 2:
        raise ValueError(f"inverse must be (H, W), got {inverse.shape}")
    masks = np.asarray(masks, dtype=bool)
    if masks.ndim != 3 or masks.shape[1:] != inverse.shape:
        raise ValueError(f"masks must be (M, {inverse.shape[0]}, {inverse.shape[1]}), got {masks.shape}")
    truth = road_depth(P2, inverse.shape, camera_height).astype(np.float64)
    candidate = np.isfinite(inverse) & (truth > 0) & (truth < 80) & ~masks.any(axis=0)
    candidate[: int(inverse.shape[0] * 0.55)] = False
    rows, columns = np.nonzero(candidate)
    stride = max(1, len(rows) // 20000)
    rows, columns = rows[::stride], columns[::stride]
    count = len(rows)
    if count < min_pixels:
        raise RelativeDepthError(
            f"too little road in view to fix the map's scale and shift ({count} candidate pixels, need {min_pixels})"
        )
    x, y = 1.0 / truth[rows, columns], inverse[rows, columns]
    rng = np.random.default_rng(0)
    best, best_count = None, -1
    pairs = rng.integers(0, count, size=(iterations, 2))
    for i, j in pairs:
        if abs(x[i] - x[j]) < 1e-3 * max(x[i], x[j]):
            continue
        a = (y[i] - y[j]) / (x[i] - x[j])
        if not a > 0:
            continue
        b = y[i] - a * x[i]
        inlier = np.abs(y - a * x - b) <= tolerance * a * x  # |dr| / (a / w) is the relative depth error
        found = int(inlier.sum())
        if found > best_count:
            best, best_count = inlier, found
    if best is None or best_count < min_pixels or best_count < min_fraction * count:
        raise RelativeDepthError(
            f"too little road in view to fix the map's scale and shift ({max(best_count, 0)} of {count} "
            f"candidate pixels fit one road, need {min_pixels} and {min_fraction:.0%})"
        )
    inlier = best
    for _ in range(3):  # least squares in relative depth error: weight 1 / (a x) per pixel
        a, b = _line(x[inlier], y[inlier], 1.0 / x[inlier])
        if not a > 0:
            raise RelativeDepthError("the map does not grow towards the camera on the road (fitted scale <= 0)")
        inlier = np.abs(y - a * x - b) <= tolerance * a * x
        if inlier.sum() < min_pixels:
            raise RelativeDepthError(
                f"too little road in view to fix the map's scale and shift ({int(inlier.sum())} road pixels, need "
                f"{min_pixels})"
            )
    with np.errstate(divide="ignore", invalid="ignore"):
        depth = a / (inverse - b)
    depth = np.where(np.isfinite(depth) & (depth > 0) & (depth < MAX_DEPTH), depth, 0.0).astype(np.float32)
    return RelativeDepthFit(depth, a, b, int(inlier.sum()) * stride, count * stride)


__all__ = ["RelativeDepthError", "RelativeDepthFit", "metric_from_inverse"]
