"""Each car's visible surface as camera-frame points: its mask pixels lifted by the depth map,
and the trust that L_hull (``fit.objective.hull``) gives them at that car.

The trust is a Gaussian in the map's measured error at the car (``map_trust``); the points are
taken from the mask eroded by a pixel, where maps bleed least (``hull_points``).
"""

from __future__ import annotations

import numpy as np
import torch

from data_tools.masks import grown
from fit.objective.hull import HullPoints
from fit.parameters import back_project_unchecked


def map_trust(road_ratio: np.ndarray, spread: np.ndarray, sigma: float) -> np.ndarray:
    """(N,) float64 in [0, 1]: exp(-e^2 / (2 sigma^2)), e = hypot(log road_ratio, spread).

    A Gaussian, not a heavier tail: a map off by a few sigma at a car scatters its points by
    metres, so even a small share of L_hull there moves the box.

    >>> map_trust(np.array([1.0, 1.0, 1.02]), np.array([0.0, 0.005, 0.0]), 0.005).round(4).tolist()
    [1.0, 0.6065, 0.0004]
    """
    road_ratio, spread = np.asarray(road_ratio, np.float64), np.asarray(spread, np.float64)
    if road_ratio.shape != spread.shape:
        raise ValueError(f"road_ratio and spread must have one shape, got {road_ratio.shape} and {spread.shape}")
    if not (road_ratio > 0).all():
        raise ValueError("road_ratio must be positive")
    if not sigma > 0:
        raise ValueError(f"sigma must be > 0, got {sigma}")
    error = np.hypot(np.log(road_ratio), spread)
    return np.exp(-0.5 * (error / sigma) ** 2)


def hull_points(
    depth: np.ndarray,
    masks: np.ndarray,
    keep: np.ndarray,
    P2: np.ndarray,
    depth_ratio: np.ndarray,
    trust: np.ndarray,
    slack: np.ndarray | None = None,
    count: int = 256,
    erode_px: int = 1,
    device: torch.device | str = "cpu",
) -> HullPoints:
    """``HullPoints`` of the kept cars: each mask ``masks[keep[n]]`` eroded by ``erode_px`` (its
    edge pixels are where a map bleeds), its pixels with valid depth, at most ``count`` of them
    evenly spaced in raster order, lifted by ``depth / depth_ratio[n]``; ``slack`` is passed on
    (None: none).

    depth: (H, W) metres, 0 invalid; masks: (M, H, W) bool; keep: (N,) int indices into masks;
    P2: (3, 4); depth_ratio, trust, slack: (N,), slack >= 0 relative.
    """
    if depth.ndim != 2 or masks.ndim != 3 or masks.shape[1:] != depth.shape:
        raise ValueError(f"masks must be (M, H, W) over depth's (H, W), got {masks.shape} and {depth.shape}")
    if np.shape(P2) != (3, 4) or not np.isfinite(P2).all():
        raise ValueError(f"P2 must be a finite (3, 4) projection, got shape {np.shape(P2)}")
    keep = np.asarray(keep, np.int64)
    if np.shape(depth_ratio) != keep.shape or np.shape(trust) != keep.shape:
        raise ValueError(
            f"depth_ratio and trust must be ({len(keep)},), got {np.shape(depth_ratio)}, {np.shape(trust)}"
        )
    if slack is not None and (np.shape(slack) != keep.shape or not (np.asarray(slack) >= 0).all()):
        raise ValueError(f"slack must be ({len(keep)},) and >= 0, got {np.asarray(slack)!r}")
    if count < 1 or erode_px < 0:
        raise ValueError(f"count must be >= 1 and erode_px >= 0, got {count} and {erode_px}")
    points = np.zeros((len(keep), count, 3), np.float32)
    valid = np.zeros((len(keep), count), np.float32)
    P = torch.as_tensor(P2, dtype=torch.float64)
    for n, index in enumerate(keep):
        v, u = np.nonzero(grown(masks[index], -erode_px) & (depth > 0))
        if not len(v):
            continue
        pick = np.unique(np.linspace(0, len(v) - 1, min(count, len(v))).round().astype(np.int64))
        pixel = torch.from_numpy(np.stack([u[pick], v[pick]], axis=1).astype(np.float64))
        z = torch.from_numpy(depth[v[pick], u[pick]].astype(np.float64) / float(depth_ratio[n]))
        points[n, : len(pick)] = back_project_unchecked(pixel, z, P).numpy()
        valid[n, : len(pick)] = 1.0
    return HullPoints(
        torch.from_numpy(points).to(device),
        torch.from_numpy(valid).to(device),
        torch.as_tensor(np.asarray(trust), dtype=torch.float32).to(device),
        None if slack is None else torch.as_tensor(np.asarray(slack), dtype=torch.float32).to(device),
    )
