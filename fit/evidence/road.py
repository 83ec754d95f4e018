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

from fit.parameters import back_project_unchecked, translation_shift_unchecked

MIN_PIXELS = 10
MIN_PLANE_PIXELS = 200
# map_scale reads a scale only where the lower image's ratios to a level road agree within this
# robust sigma of their log: a map of a road at one scale, whatever the scale.
MAX_SCALE_SPREAD = 0.25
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
    P2 = _checked_camera(P2, camera_height)
    height, width = image_size
    columns = np.arange(width, dtype=np.float64)[None, :]
    rows = np.arange(height, dtype=np.float64)[:, None]
    return _plane_depth(P2, columns, rows, camera_height, normal).astype(np.float32)


def _checked_camera(P2, camera_height: float) -> np.ndarray:
    """``P2`` as (3, 4) float64, after checking it and ``camera_height`` (> 0)."""
    P2 = np.asarray(P2, dtype=np.float64)
    if P2.shape != (3, 4):
        raise ValueError(f"P2 must be (3, 4), got {P2.shape}")
    if not camera_height > 0:
        raise ValueError(f"camera_height must be positive, got {camera_height}")
    return P2


def _plane_depth(P2: np.ndarray, u: np.ndarray, v: np.ndarray, camera_height: float, normal) -> np.ndarray:
    """float64 depth of the road plane at pixels (u, v) (broadcast), 0 within 2 px of its horizon
    and above it; P2 (3, 4) float64, camera_height > 0 (both checked by the callers)."""
    normal = _unit_normal(normal)
    K = P2[:, :3]
    offset = translation_shift_unchecked(torch.from_numpy(P2)).numpy()
    # n . K^-1 (u, v, 1) is affine in (u, v): its coefficients are n . K^-1's columns.
    rays = normal @ np.linalg.inv(K)
    across = rays[0] * u + rays[1] * v + rays[2]
    below = across * K[1, 1] > 2  # more than 2 px below the horizon, as for a level road
    return np.where(below, (camera_height + normal @ offset) / np.where(below, across, 1.0), 0.0)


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


def lower_valid_share(depth: np.ndarray) -> float:
    """The share of the image's lower 45 % (the near road and the cars on it) where ``depth``
    (H, W) is valid (> 0): near 1 for a depth network's dense map, a few per cent for a LiDAR
    scan projected into the image.

    >>> depth = np.zeros((100, 40), np.float32); depth[55:, ::10] = 5.0
    >>> lower_valid_share(depth)
    0.1
    """
    depth = np.asarray(depth)
    if depth.ndim != 2:
        raise ValueError(f"depth must be (H, W), got {depth.shape}")
    lower = depth[int(depth.shape[0] * 0.55) :]
    return float((lower > 0).mean()) if lower.size else 0.0


def map_scale(depth: np.ndarray, masks: np.ndarray, P2: np.ndarray, camera_height: float = 1.65) -> float | None:
    """The median ratio of the map's depth to a level road's over the lower 45 % of the image
    (valid depth, outside every mask), with no bound on the ratio: about 1 for a metric map of a
    road near level, about 1000 / 256 for millimetres in a PNG read as KITTI's metres x 256.
    None with fewer than 200 such pixels (no road in view to tell by).

    >>> import numpy as np
    >>> P2 = np.array([[700.0, 0, 600, 0], [0, 700, 170, 0], [0, 0, 1, 0]])
    >>> road = road_depth(P2, (300, 1200), 1.65)
    >>> round(map_scale(3.9 * road, np.zeros((0, 300, 1200), bool), P2), 3)
    3.9
    """
    depth, ratio, _ = _road_pixels(depth, masks, P2, camera_height, np.inf, LEVEL)
    lower = np.zeros(depth.shape, bool)
    lower[int(depth.shape[0] * 0.55) :] = True
    candidates = lower & (depth > 0) & (ratio > 0) & ~np.asarray(masks, bool).any(axis=0)
    if candidates.sum() < MIN_PLANE_PIXELS:
        return None
    return float(np.median(ratio[candidates]))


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
    points = back_project_unchecked(pixels, w - P2[2, 3], P2).numpy()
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
    boxes = _checked_boxes(boxes)
    height, width = depth.shape
    lower = road.copy()
    lower[: int(height * 0.55)] = False  # the frame's fallback: the road nearer the camera
    frame_ratio = float(np.median(ratio[lower])) if lower.sum() >= MIN_PIXELS else 1.0
    out = np.full(len(boxes), frame_ratio)
    for index, box in enumerate(boxes):
        top, bottom, left, right = _band(box, band, height, width)
        pixels = road[top:bottom, left:right]
        if pixels.sum() >= MIN_PIXELS:
            out[index] = float(np.median(ratio[top:bottom, left:right][pixels]))
    return out


@dataclass(frozen=True)
class RoadBand:
    """The road under N cars as one frame's depth map shows it: the inputs that ``road_ratios``,
    ``band_spreads`` and ``band_scatters`` read, held once.

    depth: (H, W) float32 metres, 0 invalid; masks: (M, H, W) bool, every detection of the frame
    (never road); boxes: (N, 4) float64 x1 y1 x2 y2 pixels of the cars; P2: (3, 4) float64;
    camera_height: metres above the road; normal: the road's unit normal, camera frame.

    >>> import numpy as np
    >>> P2 = np.array([[700.0, 0, 600, 0], [0, 700, 170, 0], [0, 0, 1, 0]])
    >>> truth = road_depth(P2, (300, 1200), 1.65)
    >>> band = RoadBand(1.1 * truth, np.zeros((0, 300, 1200), bool), np.array([[500.0, 200, 700, 250]]), P2)
    >>> round(float(band.ratios()[0]), 6), float(band.spreads()[0]) < 1e-6
    (1.1, True)
    """

    depth: np.ndarray
    masks: np.ndarray
    boxes: np.ndarray
    P2: np.ndarray
    camera_height: float = 1.65
    normal: tuple[float, float, float] = LEVEL

    def _args(self) -> tuple:
        return self.depth, self.masks, self.boxes, self.P2, self.camera_height

    def ratios(self) -> np.ndarray:
        """(N,) float64 observed / analytic road depth under each car (``road_ratios``)."""
        return road_ratios(*self._args(), normal=self.normal)

    def spreads(self) -> np.ndarray:
        """(N,) float64 how much that ratio changes along each car's band (``band_spreads``)."""
        return band_spreads(*self._args(), normal=self.normal)

    def scatters(self) -> np.ndarray:
        """(N,) float64 the map's pixel-to-pixel scatter on each band (``band_scatters``)."""
        return band_scatters(*self._args(), normal=self.normal)


def _checked_boxes(boxes) -> np.ndarray:
    boxes = np.asarray(boxes, dtype=np.float64)
    if boxes.ndim != 2 or boxes.shape[1] != 4:
        raise ValueError(f"boxes must be (N, 4), got {boxes.shape}")
    return boxes


def _band(box: np.ndarray, band: float, height: int, width: int) -> tuple[int, int, int, int]:
    """Rows top:bottom and columns left:right of the road band under ``box`` (x1 y1 x2 y2)."""
    x0, y0, x1, y1 = box
    box_width = x1 - x0
    top = int(np.clip(np.ceil(y1), 0, height))
    bottom = int(np.clip(np.ceil(y1 + max(4.0, band * (y1 - y0))), 0, height))
    left = int(np.clip(np.floor(x0 - 0.5 * box_width), 0, width))
    right = int(np.clip(np.ceil(x1 + 0.5 * box_width), 0, width))
    return top, bottom, left, right


def _band_sections(
    depth, masks, boxes, P2, camera_height: float, band: float, max_ratio: float, normal, parts: int
) -> list[list[np.ndarray]]:
    """For each box, its road band (``_band``) cut into ``parts`` equal sections left to right:
    each section's road pixels' ratios of observed to analytic depth, (P,) float64 (P may be 0)."""
    depth, ratio, road = _road_pixels(depth, masks, P2, camera_height, max_ratio, normal)
    boxes = _checked_boxes(boxes)
    if not (isinstance(parts, int) and parts >= 2):
        raise ValueError(f"parts must be an integer >= 2, got {parts!r}")
    height, width = depth.shape
    out = []
    for box in boxes:
        top, bottom, left, right = _band(box, band, height, width)
        edges = np.linspace(left, right, parts + 1).astype(int)
        out.append([ratio[top:bottom, a:b][road[top:bottom, a:b]] for a, b in zip(edges[:-1], edges[1:])])
    return out


def band_spreads(
    depth: np.ndarray,
    masks: np.ndarray,
    boxes: np.ndarray,
    P2: np.ndarray,
    camera_height: float = 1.65,
    band: float = 0.33,
    max_ratio: float = 1.6,
    normal=LEVEL,
    parts: int = 4,
) -> np.ndarray:
    """(N,) float64: how much the map's scale error changes along the road band under each car
    (the band of ``road_ratios``): half the range of log(observed / analytic depth) between the
    medians of ``parts`` equal sections of the band, left to right, each of at least 5 road
    pixels. A map whose error changes over a car's width changes between the band and the car
    too, so this measures how far the band's ratio can be trusted at the car. 0 where fewer than
    2 sections hold road (the car then keeps the frame's ratio) and for a map right, or wrong
    by one scale, along the band.

    >>> import numpy as np
    >>> P2 = np.array([[700.0, 0, 600, 0], [0, 700, 170, 0], [0, 0, 1, 0]])
    >>> truth = road_depth(P2, (300, 1200), 1.65)
    >>> ramp = truth * np.exp(np.linspace(0, 0.4, 1200))[None]  # the error grows to the right
    >>> none, box = np.zeros((0, 300, 1200), bool), np.array([[500.0, 200, 700, 250]])
    >>> band_spreads(1.1 * truth, none, box, P2).round(6).tolist(), band_spreads(ramp, none, box, P2).round(3).tolist()
    ([0.0], [0.05])
    """
    out = np.zeros(len(boxes))
    for index, sections in enumerate(
        _band_sections(depth, masks, boxes, P2, camera_height, band, max_ratio, normal, parts)
    ):
        logs = [np.log(np.median(ratios)) for ratios in sections if len(ratios) >= 5]
        if len(logs) >= 2:
            out[index] = (max(logs) - min(logs)) / 2
    return out


def band_scatters(
    depth: np.ndarray,
    masks: np.ndarray,
    boxes: np.ndarray,
    P2: np.ndarray,
    camera_height: float = 1.65,
    band: float = 0.33,
    max_ratio: float = 1.6,
    normal=LEVEL,
    parts: int = 4,
) -> np.ndarray:
    """(N,) float64: the map's scatter from pixel to pixel on the road band under each car (the
    band of ``road_ratios``), a relative sigma: 1.4826 times the median absolute deviation of
    log(observed / analytic depth) from its own section's median (``parts`` equal sections, left
    to right, as ``band_spreads``), so a slow change along the band is not counted. The road's
    median (``road_ratios``) cannot see noise of each point; this can. A car whose band holds
    fewer than ``MIN_PIXELS`` road pixels gets the median of the other cars' (0 if none has one).

    >>> import numpy as np
    >>> P2 = np.array([[700.0, 0, 600, 0], [0, 700, 170, 0], [0, 0, 1, 0]])
    >>> truth = road_depth(P2, (300, 1200), 1.65)
    >>> noisy = truth * np.exp(np.random.default_rng(0).normal(0, 0.01, truth.shape))  # 1 % a pixel
    >>> none, box = np.zeros((0, 300, 1200), bool), np.array([[500.0, 200, 700, 250]])
    >>> band_scatters(1.1 * truth, none, box, P2).round(6).tolist()
    [0.0]
    >>> band_scatters(noisy, none, box, P2).round(2).tolist()
    [0.01]
    """
    out = np.full(len(boxes), np.nan)
    for index, sections in enumerate(
        _band_sections(depth, masks, boxes, P2, camera_height, band, max_ratio, normal, parts)
    ):
        logs = [np.log(ratios) for ratios in sections if len(ratios)]
        if sum(len(section) for section in logs) >= MIN_PIXELS:
            out[index] = 1.4826 * float(np.median(np.concatenate([np.abs(v - np.median(v)) for v in logs])))
    known = np.isfinite(out)
    return np.where(known, out, float(np.median(out[known])) if known.any() else 0.0)


def _mask_rows(mask: np.ndarray) -> tuple[int, int] | None:
    """The (top, bottom) rows of a mask that hold at least 2 pixels, None for an empty one."""
    rows = np.nonzero(mask.sum(axis=1) >= 2)[0]
    return None if rows.size == 0 else (int(rows.min()), int(rows.max()))


def _edge_hidden(masks: np.ndarray, position: int, row: int, columns: np.ndarray, step: int) -> bool:
    """Whether another mask covers over a fifth of ``columns`` on the 3 rows beyond ``row``
    (below it for ``step`` 1, above for -1): an occluder hides that edge of the car."""
    rows = slice(row + 1, row + 4) if step > 0 else slice(max(row - 3, 0), row)
    beyond = masks[:, rows][:, :, columns]  # a copy: the car's own rows go
    beyond[position] = False
    return bool(beyond.size) and beyond.any(axis=(0, 1)).mean() > 0.2


def _own(masks: np.ndarray, own: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    masks = np.asarray(masks, dtype=bool)
    if masks.ndim != 3:
        raise ValueError(f"masks must be (M, H, W), got {masks.shape}")
    own = np.asarray(own, dtype=np.int64)
    if own.ndim != 1 or (own.size and (own.min() < 0 or own.max() >= len(masks))):
        raise ValueError(f"own must be (N,) positions in masks (0..{len(masks) - 1}), got {own.tolist()}")
    return masks, own


def contact_depths(
    masks: np.ndarray, own: np.ndarray, P2: np.ndarray, camera_height: float = 1.65, normal=LEVEL
) -> np.ndarray:
    """(N,) float64 depth in metres of the road where each car meets it; NaN where that contact
    is not seen.

    A car stands on the road at its mask's lowest row (the lowest row with at least 2 pixels),
    so the road plane gives that contact's depth from the mask alone, with an error set by the
    mask's edge (about a pixel in ``(v - horizon)`` pixels) and none from the depth map. The
    contact is not seen where the rows just below it belong to another mask (an occluder hides
    the car's bottom), where it touches the image's lower edge, or where it lies within 2 px of
    the horizon. masks: (M, H, W) bool, every detection of the frame; own: (N,) int positions
    in ``masks`` of the cars; P2: (3, 4); normal: the road's, default level.

    >>> import numpy as np
    >>> P2 = np.array([[700.0, 0, 600, 0], [0, 700, 170, 0], [0, 0, 1, 0]])
    >>> masks = np.zeros((3, 300, 1200), bool)
    >>> masks[0, 180:228, 560:640] = True  # bottom row 227: the road at row 227.5 is 700 * 1.65 / 57.5 m
    >>> masks[1, 150:200, 100:200] = True  # car 1's bottom is hidden ...
    >>> masks[2, 200:240, 80:220] = True  # ... by car 2 in front of it
    >>> np.round(contact_depths(masks, np.array([0, 1]), P2), 3).tolist()
    [20.087, nan]
    """
    masks, own = _own(masks, own)
    P2 = _checked_camera(P2, camera_height)
    height = masks.shape[1]
    out = np.full(len(own), np.nan)
    for index, position in enumerate(own):
        rows = _mask_rows(masks[position])
        if rows is None or rows[1] >= height - 2:
            continue
        bottom = rows[1]
        columns = np.nonzero(masks[position, bottom])[0]
        if _edge_hidden(masks, position, bottom, columns, 1):
            continue
        depth = float(_plane_depth(P2, float(np.median(columns)), bottom + 0.5, camera_height, normal))
        if depth > 0:
            out[index] = depth
    return out


def silhouette_depths(
    masks: np.ndarray,
    own: np.ndarray,
    P2: np.ndarray,
    heights: np.ndarray,
    camera_height: float = 1.65,
    normal=LEVEL,
) -> np.ndarray:
    """(N,) float64 depth in metres of each car from its mask's top and bottom rows and its
    height; NaN where either edge is not seen.

    The bottom row is on the road and the top row ``heights`` metres above it. At one depth z
    both lie on planes parallel to the road, ``n . X = camera_height`` and ``camera_height -
    height``, so with ``a(v) = n . K^-1 (u, v, 1)`` (affine in v) ``z (a_bottom + a_top) = 2 H
    - height``, H the road plane's distance from the camera centre. A mask grown or shrunk by k
    pixels moves its two rows by k in opposite directions, which leaves ``a_bottom + a_top``
    unchanged: this depth is free of that error, which the contact (``contact_depths``) has in
    full, and errs instead by the height's error over ``2 H - height``. An edge is not seen at
    the image's border or where another mask covers the 3 rows beyond it.

    heights: (N,) metres, e.g. the size cue's; masks, own, P2, normal: as ``contact_depths``.

    >>> import numpy as np
    >>> P2 = np.array([[700.0, 0, 600, 0], [0, 700, 170, 0], [0, 0, 1, 0]])
    >>> masks = np.zeros((2, 300, 1200), bool)
    >>> masks[0, 175:228, 560:640] = True  # a car 1.5 m high about 20 m away: edges 174.5 and 227.5
    >>> masks[1, 177:226, 702:778] = True  # the same car beside it, its mask 2 px smaller
    >>> np.round(silhouette_depths(masks, np.array([0, 1]), P2, np.array([1.5, 1.5])), 2).tolist()
    [20.32, 20.32]
    """
    masks, own = _own(masks, own)
    P2 = _checked_camera(P2, camera_height)
    heights = np.asarray(heights, dtype=np.float64)
    if heights.shape != own.shape or not ((heights > 0) & (heights < 2 * camera_height)).all():
        raise ValueError(
            f"heights must be {own.shape} metres in (0, 2 camera_height = {2 * camera_height}), got {heights.tolist()}"
        )
    rays = _unit_normal(normal) @ np.linalg.inv(P2[:, :3])
    plane = camera_height + _unit_normal(normal) @ translation_shift_unchecked(torch.from_numpy(P2)).numpy()
    out = np.full(len(own), np.nan)
    for index, position in enumerate(own):
        rows = _mask_rows(masks[position])
        if rows is None or rows[0] <= 1 or rows[1] >= masks.shape[1] - 2:
            continue
        across = 0.0  # a(bottom edge) + a(top edge)
        for row, step in ((rows[1], 1), (rows[0], -1)):
            columns = np.nonzero(masks[position, row])[0]
            if _edge_hidden(masks, position, row, columns, step):
                break
            across += rays[0] * np.median(columns) + rays[1] * (row + 0.5 * step) + rays[2]
        else:
            depth = (2 * plane - heights[index]) / across if across > 0 else 0.0
            if depth > 0:
                out[index] = depth
    return out


@dataclass(frozen=True)
class GroundDepths:
    """Each car's depth from where its mask meets the road, with no depth map.

    depth: (N,) float64 metres, NaN where no edge of the car is seen; sigma: (N,) float64 its
    relative error (standard deviation of log depth), inf where depth is NaN."""

    depth: np.ndarray
    sigma: np.ndarray


def ground_depths(
    masks: np.ndarray,
    own: np.ndarray,
    P2: np.ndarray,
    heights: np.ndarray | None = None,
    height_sigmas: np.ndarray | float = 0.09,
    camera_height: float = 1.65,
    edge_px: float = 1.5,
    normal=LEVEL,
    checked: bool = False,
) -> GroundDepths:
    """Each car's ``GroundDepths``: its contact (``contact_depths``) and, given ``heights``, its
    silhouette depth (``silhouette_depths``), log-averaged by inverse variance.

    ``checked``: a car whose two depths lie further apart than their sigmas allow (chi-square
    of one degree above 1) gets its sigma grown by the square root of that chi-square. A mask
    grown or shrunk by more than ``edge_px`` moves the contact in full and the silhouette depth
    not at all, so their disagreement measures the edges this car's mask really has.

    The contact errs by the bottom edge, ``edge_px`` pixels over the ``fy H / z`` rows between
    it and the horizon. The silhouette errs by the height's relative error ``height_sigmas``
    (one number, or (N,) one a car) times ``height / (2 H - height)``, and by one edge's worth
    of the rows' own error over the ``fy (2 H - height) / z`` rows they span together (a mask
    grown or shrunk evenly cancels; edges that err apart do not). The two errors are taken as
    independent. Without ``heights`` the depth is the contact's alone.

    >>> import numpy as np
    >>> P2 = np.array([[700.0, 0, 600, 0], [0, 700, 170, 0], [0, 0, 1, 0]])
    >>> masks = np.zeros((1, 300, 1200), bool)
    >>> masks[0, 177:226, 562:638] = True  # a 1.5 m car 20.3 m away, its mask 2 px smaller
    >>> contact = ground_depths(masks, np.array([0]), P2)
    >>> both = ground_depths(masks, np.array([0]), P2, np.array([1.5]), 0.03)
    >>> round(float(contact.depth[0]), 2), round(float(both.depth[0]), 2), bool(both.sigma[0] < contact.sigma[0])
    (20.81, 20.63, True)
    >>> bool(ground_depths(masks, np.array([0]), P2, np.array([1.5]), 0.03, checked=True).sigma[0] == both.sigma[0])
    True
    >>> masks[0] = False
    >>> masks[0, 181:222, 566:634] = True  # 6 px smaller: the two depths disagree beyond their sigmas
    >>> plain = ground_depths(masks, np.array([0]), P2, np.array([1.5]), 0.03)
    >>> checked = ground_depths(masks, np.array([0]), P2, np.array([1.5]), 0.03, checked=True)
    >>> bool(checked.depth[0] == plain.depth[0]), round(float(checked.sigma[0] / plain.sigma[0]), 2)
    (True, 2.17)
    """
    masks, own = _own(masks, own)
    if not edge_px > 0:
        raise ValueError(f"edge_px must be positive, got {edge_px}")
    fy = float(_checked_camera(P2, camera_height)[1, 1])
    contact = contact_depths(masks, own, P2, camera_height, normal)
    sigma = np.where(np.isfinite(contact), edge_px * contact / (fy * camera_height), np.inf)
    if heights is None:
        return GroundDepths(contact, sigma)
    heights = np.asarray(heights, dtype=np.float64)
    height_sigmas = np.broadcast_to(np.asarray(height_sigmas, dtype=np.float64), own.shape)
    if not (height_sigmas > 0).all():
        raise ValueError(f"height_sigmas must be positive, got {height_sigmas.tolist()}")
    silhouette = silhouette_depths(masks, own, P2, heights, camera_height, normal)
    span = 2 * camera_height - heights
    spread = np.hypot(height_sigmas * heights / span, edge_px * silhouette / (fy * span))
    spread = np.where(np.isfinite(silhouette), spread, np.inf)
    # Inverse-variance weights; an estimate not seen (sigma inf) weighs 0.
    weights = np.stack([1 / sigma**2, 1 / spread**2])
    logs = np.log(np.where(weights > 0, np.stack([contact, silhouette]), 1.0))
    total = weights.sum(axis=0)
    seen = total > 0
    total = np.where(seen, total, 1.0)
    depth = np.where(seen, np.exp((weights * logs).sum(axis=0) / total), np.nan)
    sigma_out = 1 / np.sqrt(total)
    if checked:
        both = np.isfinite(contact) & np.isfinite(silhouette)
        apart = np.log(np.where(both, contact, 1.0) / np.where(both, silhouette, 1.0))
        chi2 = apart**2 / (np.where(both, sigma, 1.0) ** 2 + np.where(both, spread, 1.0) ** 2)
        sigma_out = sigma_out * np.sqrt(np.maximum(1.0, chi2))
    return GroundDepths(depth, np.where(seen, sigma_out, np.inf))


def blend_contacts(
    ratios: np.ndarray,
    depth: np.ndarray,
    masks: np.ndarray,
    own: np.ndarray,
    ground: GroundDepths,
    map_sigma: float | np.ndarray,
) -> np.ndarray:
    """(N,) float64 depth ratios (observed / true, as ``road_ratios`` gives) moved towards what
    each car's road contact says (``ground_depths``), by the two estimates' reliability.

    The road-calibrated depth of a car (its map median over ``ratios``) and its ground depth
    err independently: the first by what the map gets wrong between the road band and the car
    (``map_sigma``, relative: one number, or (N,) one a car; the fitter passes
    ``hypot(contact_map_sigma, band_spreads)``), the second by ``ground.sigma``. Their
    log-average with inverse-variance weights, ``w = map_sigma^2 / (map_sigma^2 +
    ground.sigma^2)`` on the ground, is the car's depth; the returned ratio turns the map's
    median into it. A car without a ground depth, or without valid depth in its mask, keeps its
    ratio.

    masks: (M, H, W) bool, every detection; own: (N,) positions in masks of the cars whose
    ``ratios`` (N,) these are; depth: (H, W) float32 metres, 0 invalid.

    >>> import numpy as np
    >>> P2 = np.array([[700.0, 0, 600, 0], [0, 700, 170, 0], [0, 0, 1, 0]])
    >>> masks = np.zeros((1, 300, 1200), bool)
    >>> masks[0, 180:228, 560:640] = True  # contact 20.087 m; the map says 22 m, its road 1.0
    >>> ground = ground_depths(masks, np.array([0]), P2)
    >>> depth = np.full((300, 1200), 22.0, np.float32)
    >>> out = blend_contacts(np.array([1.0]), depth, masks, np.array([0]), ground, 0.03)
    >>> w = 0.03**2 / (0.03**2 + (1.5 * 20.087 / (700 * 1.65)) ** 2)
    >>> bool(np.isclose(22.0 / out[0], 22.0 ** (1 - w) * 20.087 ** w, rtol=1e-4)), round(w, 3)
    (True, 0.569)
    """
    masks, own = _own(masks, own)
    ratios = np.asarray(ratios, dtype=np.float64)
    if ratios.shape != own.shape or ground.depth.shape != own.shape:
        raise ValueError(
            f"ratios and ground must be one per car of own {own.shape}, got {ratios.shape} and {ground.depth.shape}"
        )
    map_sigma = np.broadcast_to(np.asarray(map_sigma, dtype=np.float64), own.shape)
    if not (map_sigma > 0).all():
        raise ValueError(f"map_sigma must be positive, got {map_sigma.tolist()}")
    depth = np.asarray(depth)
    if depth.shape != masks.shape[1:]:
        raise ValueError(f"depth must be {masks.shape[1:]}, got {depth.shape}")
    out = ratios.copy()
    for index, position in enumerate(own):
        values = depth[masks[position] & (depth > 0)]
        if not np.isfinite(ground.depth[index]) or values.size == 0:
            continue
        weight = map_sigma[index] ** 2 / (map_sigma[index] ** 2 + ground.sigma[index] ** 2)
        out[index] = ratios[index] ** (1 - weight) * (float(np.median(values)) / ground.depth[index]) ** weight
    return out


__all__ = [
    "GroundDepths",
    "LEVEL",
    "RoadPlane",
    "band_scatters",
    "band_spreads",
    "blend_contacts",
    "contact_depths",
    "fit_road_plane",
    "ground_depths",
    "road_depth",
    "road_ratios",
    "silhouette_depths",
]
