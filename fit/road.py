"""Depth-map calibration against the road: a monocular depth map's error is mostly a scale that
varies slowly across the image, and the road around each car shows it.

With the camera ``camera_height`` metres above a flat road (KITTI: 1.65 m), the road's depth at
image row v is known exactly: ``z = fy (camera_height + t_y) / (v - cy)``, with t = K^-1 P2[:, 3]
the camera's offset from the label frame (the convention of KITTI's rectified frames and of
``synth-kitti``). For each car, the ratio of the observed depth to that analytic depth, taken
as the median over road pixels in a band just below its box (outside every detection mask,
below the horizon, valid depth), is the local scale error of the map at the car's distance;
dividing the car's depth by it removes most of that error. Where a band holds too few road
pixels, the frame's own ratio (every candidate road pixel of the lower image) stands in, and
with none at all the ratio is 1. Ratios far from 1 (a kerb, a wall or another car in the band
rather than road) are not trusted: the search keeps pixels whose ratio lies within
``max_ratio`` of 1.

This assumes a flat road at a known camera height, as KITTI's frames mostly are; it is a
switch of the fitter (``depth_calibration: road``), off in the paper's configuration.
"""
from __future__ import annotations

import numpy as np
import torch

from .parameters import translation_shift

MIN_PIXELS = 10


def road_depth(P2: np.ndarray, image_size: tuple[int, int], camera_height: float) -> np.ndarray:
    """(H, W) float32 depth in metres of a flat road ``camera_height`` below the camera, 0 at
    and above the horizon (and for rows within 2 px below it, where the plane runs to infinity).

    P2: (3, 4) projection of the image (KITTI ``P2``).
    """
    P2 = np.asarray(P2, dtype=np.float64)
    if P2.shape != (3, 4):
        raise ValueError(f"P2 must be (3, 4), got {P2.shape}")
    if not camera_height > 0:
        raise ValueError(f"camera_height must be positive, got {camera_height}")
    height, width = image_size
    K = P2[:, :3]
    offset = translation_shift(torch.from_numpy(P2)).numpy()
    rows = np.arange(height, dtype=np.float64) - K[1, 2]
    column = np.where(rows > 2, K[1, 1] * (camera_height + offset[1]) / np.maximum(rows, 1e-6), 0.0)
    return np.repeat(column[:, None], width, axis=1).astype(np.float32)


def road_ratios(depth: np.ndarray, masks: np.ndarray, boxes: np.ndarray, P2: np.ndarray, camera_height: float = 1.65,
                band: float = 0.33, max_ratio: float = 1.6) -> np.ndarray:
    """(N,) float64 ratio of observed to true depth near each car, from the road below it.

    depth: (H, W) float32 metres, 0 where invalid; masks: (M, H, W) bool, every detection of the
    frame (their pixels are never road); boxes: (N, 4) x1 y1 x2 y2 pixels of the cars to
    calibrate; band: the band's height as a fraction of the box's (at least 4 px); it spans the
    box's width plus half of it on each side.

    >>> import numpy as np
    >>> P2 = np.array([[700.0, 0, 600, 0], [0, 700, 170, 0], [0, 0, 1, 0]])
    >>> truth = road_depth(P2, (300, 1200), 1.65)
    >>> ratio = road_ratios(1.1 * truth, np.zeros((0, 300, 1200), bool), np.array([[500.0, 200, 700, 250]]), P2)
    >>> round(float(ratio[0]), 6)
    1.1
    """
    depth = np.asarray(depth)
    if depth.ndim != 2:
        raise ValueError(f"depth must be (H, W), got {depth.shape}")
    masks = np.asarray(masks, dtype=bool)
    if masks.ndim != 3 or masks.shape[1:] != depth.shape:
        raise ValueError(f"masks must be (M, {depth.shape[0]}, {depth.shape[1]}), got {masks.shape}")
    boxes = np.asarray(boxes, dtype=np.float64)
    if boxes.ndim != 2 or boxes.shape[1] != 4:
        raise ValueError(f"boxes must be (N, 4), got {boxes.shape}")
    if not max_ratio > 1:
        raise ValueError(f"max_ratio must be > 1, got {max_ratio}")
    height, width = depth.shape
    truth = road_depth(P2, (height, width), camera_height)
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = np.where(truth > 0, depth / truth, 0.0)
    road = (depth > 0) & (truth > 0) & ~masks.any(axis=0) & (ratio > 1 / max_ratio) & (ratio < max_ratio)
    lower = road.copy()
    lower[: int(height * 0.55)] = False  # the frame's fallback: the road nearer the camera
    frame_ratio = float(np.median(ratio[lower])) if lower.sum() >= MIN_PIXELS else 1.0
    out = np.full(len(boxes), frame_ratio)
    for index, (x0, y0, x1, y1) in enumerate(boxes):
        box_width = x1 - x0
        top = int(np.clip(np.ceil(y1), 0, height))
        bottom = int(np.clip(np.ceil(y1 + max(4.0, band * (y1 - y0))), 0, height))
        left = int(np.clip(np.floor(x0 - 0.5 * box_width), 0, width))
        right = int(np.clip(np.ceil(x1 + 0.5 * box_width), 0, width))
        pixels = road[top:bottom, left:right]
        if pixels.sum() >= MIN_PIXELS:
            out[index] = float(np.median(ratio[top:bottom, left:right][pixels]))
    return out


__all__ = ["road_depth", "road_ratios"]
