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

Real roads tilt against the camera: on ``../shared/kitti_sample`` cars at 35-58 m stand 0.5-0.7 m
lower than a level road 1.65 m down would put them (label y 2.2-2.4). ``fit_road_plane`` fits
the road's normal to the near road of the depth map itself (a plane through back-projected road
pixels, robust to kerbs and walls). A normal needs no scale, so the map's scale error does not
enter it; the plane's distance stays ``camera_height``. Every function here takes that
``normal`` (default: level, (0, 1, 0)).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from .parameters import back_project, translation_shift

MIN_PIXELS = 10
MIN_PLANE_PIXELS = 200
LEVEL = (0.0, 1.0, 0.0)


@dataclass(frozen=True)
class RoadPlane:
    """The road ``normal . X = height`` in the camera (label) frame, X in metres; ``normal`` is a
    unit vector pointing down (y > 0); ``inliers``: road pixels the fit kept (0: level fallback)."""

    normal: tuple[float, float, float] = LEVEL
    height: float = 1.65
    inliers: int = 0


def _unit_normal(normal) -> np.ndarray:
    normal = np.asarray(normal, dtype=np.float64)
    if normal.shape != (3,) or not np.isfinite(normal).all() or not normal[1] > 0:
        raise ValueError(f"normal must be 3 finite numbers with y > 0, got {normal.tolist()}")
    return normal / np.linalg.norm(normal)


def road_depth(P2: np.ndarray, image_size: tuple[int, int], camera_height: float, normal=LEVEL) -> np.ndarray:
    """(H, W) float32 depth in metres of the road plane ``normal . X = camera_height``, 0 at and
    above its horizon (and within 2 px below it, where the plane runs to infinity).

    P2: (3, 4) projection of the image (KITTI ``P2``); normal: (3,) pointing down, default level.
    A pixel's ray is X = w K^-1 (u, v, 1) - t with t = K^-1 P2[:, 3] and w its depth in the map.
    """
    P2 = np.asarray(P2, dtype=np.float64)
    if P2.shape != (3, 4):
        raise ValueError(f"P2 must be (3, 4), got {P2.shape}")
    if not camera_height > 0:
        raise ValueError(f"camera_height must be positive, got {camera_height}")
    normal = _unit_normal(normal)
    height, width = image_size
    K = P2[:, :3]
    offset = translation_shift(torch.from_numpy(P2)).numpy()
    # n . K^-1 (u, v, 1) is affine in (u, v): its coefficients are n . K^-1's columns.
    rays = normal @ np.linalg.inv(K)
    across = (
        rays[0] * np.arange(width, dtype=np.float64)[None, :]
        + rays[1] * np.arange(height, dtype=np.float64)[:, None]
        + rays[2]
    )
    below = across * K[1, 1] > 2  # more than 2 px below the horizon, as for a level road
    depth = np.where(below, (camera_height + normal @ offset) / np.where(below, across, 1.0), 0.0)
    return depth.astype(np.float32)


def _road_pixels(
    depth: np.ndarray, masks: np.ndarray, P2: np.ndarray, camera_height: float, max_ratio: float, normal
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Checked ``depth`` (H, W), its ratio to the plane's depth (0 off the plane's image), and the
    candidate road pixels: valid, below the horizon, outside every mask, ratio within ``max_ratio``."""
    depth = np.asarray(depth)
    if depth.ndim != 2:
        raise ValueError(f"depth must be (H, W), got {depth.shape}")
    masks = np.asarray(masks, dtype=bool)
    if masks.ndim != 3 or masks.shape[1:] != depth.shape:
        raise ValueError(f"masks must be (M, {depth.shape[0]}, {depth.shape[1]}), got {masks.shape}")
    if not max_ratio > 1:
        raise ValueError(f"max_ratio must be > 1, got {max_ratio}")
    truth = road_depth(P2, depth.shape, camera_height, normal)
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = np.where(truth > 0, depth / truth, 0.0)
    road = (depth > 0) & (truth > 0) & ~masks.any(axis=0) & (ratio > 1 / max_ratio) & (ratio < max_ratio)
    return depth, ratio, road


def fit_road_plane(
    depth: np.ndarray,
    masks: np.ndarray,
    P2: np.ndarray,
    camera_height: float = 1.65,
    max_ratio: float = 1.6,
    max_tilt: float = 8.0,
) -> RoadPlane:
    """The road's plane from the near road of a depth map: its normal fitted, its distance
    ``camera_height`` (a normal is free of the map's unknown scale; a distance is not).

    Candidates are the pixels a level-road calibration would use for the frame's fallback (the
    lower 45 % of the image, outside every mask, valid depth within ``max_ratio`` of a level
    road's), back-projected; a total-least-squares plane is refitted five times, each time on
    the points within three robust standard deviations of the last. With fewer than 200
    candidates, or a normal more than ``max_tilt`` degrees from level (a wall or a kerb won),
    the level road is returned (``inliers`` 0).

    depth: (H, W) float32 metres, 0 invalid; masks: (M, H, W) bool; P2: (3, 4).

    >>> import numpy as np
    >>> P2 = np.array([[700.0, 0, 600, 0], [0, 700, 170, 0], [0, 0, 1, 0]])
    >>> tilted = np.array([0.0, np.cos(0.02), np.sin(0.02)])  # the road rises ahead by 0.02 rad
    >>> plane = fit_road_plane(1.1 * road_depth(P2, (300, 1200), 1.65, tilted), np.zeros((0, 300, 1200), bool), P2)
    >>> np.round(plane.normal, 4).tolist(), plane.height
    ([0.0, 0.9998, 0.02], 1.65)
    """
    depth, _, road = _road_pixels(depth, masks, P2, camera_height, max_ratio, LEVEL)
    level = RoadPlane(LEVEL, float(camera_height), 0)
    road[: int(depth.shape[0] * 0.55)] = False
    rows, columns = np.nonzero(road)
    if len(rows) < MIN_PLANE_PIXELS:
        return level
    stride = max(1, len(rows) // 20000)  # a plane needs no more points; a fixed stride keeps it deterministic
    rows, columns = rows[::stride], columns[::stride]
    P2 = torch.as_tensor(np.asarray(P2, dtype=np.float64))
    pixels = torch.from_numpy(np.stack([columns, rows], axis=1).astype(np.float64))
    w = torch.from_numpy(depth[rows, columns].astype(np.float64))  # the map holds w = z + P2[2, 3]
    points = back_project(pixels, w - P2[2, 3], P2).numpy()
    keep = np.ones(len(points), bool)
    for _ in range(5):
        centre = points[keep].mean(axis=0)
        normal = np.linalg.svd(points[keep] - centre, full_matrices=False)[2][2]
        normal = normal if normal[1] > 0 else -normal
        residual = np.abs((points - centre) @ normal)
        keep = residual <= max(0.02, 3 * 1.4826 * np.median(residual[keep]))
        if keep.sum() < MIN_PLANE_PIXELS:
            return level
    if np.degrees(np.arccos(np.clip(normal[1], -1, 1))) > max_tilt:
        return level
    return RoadPlane(tuple(float(v) for v in normal), float(camera_height), int(keep.sum()))


def road_ratios(
    depth: np.ndarray,
    masks: np.ndarray,
    boxes: np.ndarray,
    P2: np.ndarray,
    camera_height: float = 1.65,
    band: float = 0.33,
    max_ratio: float = 1.6,
    normal=LEVEL,
) -> np.ndarray:
    """(N,) float64 ratio of observed to true depth near each car, from the road below it.

    depth: (H, W) float32 metres, 0 where invalid; masks: (M, H, W) bool, every detection of the
    frame (their pixels are never road); boxes: (N, 4) x1 y1 x2 y2 pixels of the cars to
    calibrate; band: the band's height as a fraction of the box's (at least 4 px); it spans the
    box's width plus half of it on each side; normal: the road's (``fit_road_plane``), default level.

    >>> import numpy as np
    >>> P2 = np.array([[700.0, 0, 600, 0], [0, 700, 170, 0], [0, 0, 1, 0]])
    >>> truth = road_depth(P2, (300, 1200), 1.65)
    >>> ratio = road_ratios(1.1 * truth, np.zeros((0, 300, 1200), bool), np.array([[500.0, 200, 700, 250]]), P2)
    >>> round(float(ratio[0]), 6)
    1.1
    """
    depth, ratio, road = _road_pixels(depth, masks, P2, camera_height, max_ratio, normal)
    boxes = np.asarray(boxes, dtype=np.float64)
    if boxes.ndim != 2 or boxes.shape[1] != 4:
        raise ValueError(f"boxes must be (N, 4), got {boxes.shape}")
    height, width = depth.shape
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


__all__ = ["LEVEL", "RoadPlane", "fit_road_plane", "road_depth", "road_ratios"]
