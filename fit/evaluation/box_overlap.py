"""Overlaps between KITTI boxes: image boxes, rotated ground-plane (BEV) boxes and 3D boxes.

The definitions follow the official devkit: a BEV box is the rectangle of length l along
(cos ry, -sin ry) and width w in the x-z plane around the box's (x, z); the 3D overlap is the
BEV intersection times the overlap of the vertical extents [y - h, y]; criterion -1 divides by
the union, criterion 0 by the first box's own area or volume (used for DontCare regions).
Rotated intersections are exact (Sutherland-Hodgman clipping of one rectangle by the other).
"""

from __future__ import annotations

import numba
import numpy as np


def image_overlap(a: np.ndarray, b: np.ndarray, criterion: int = -1) -> np.ndarray:
    """a: (..., 4), b: (..., 4) x1 y1 x2 y2 (broadcast) -> (...) IoU (-1) or inter / area(a) (0)."""
    width = np.minimum(a[..., 2], b[..., 2]) - np.maximum(a[..., 0], b[..., 0])
    height = np.minimum(a[..., 3], b[..., 3]) - np.maximum(a[..., 1], b[..., 1])
    inter = np.where((width > 0) & (height > 0), width * height, 0.0)
    area_a = (a[..., 2] - a[..., 0]) * (a[..., 3] - a[..., 1])
    area_b = (b[..., 2] - b[..., 0]) * (b[..., 3] - b[..., 1])
    denominator = area_a + area_b - inter if criterion == -1 else area_a
    with np.errstate(divide="ignore", invalid="ignore"):
        out = np.where(inter > 0, inter / denominator, 0.0)
    return out


@numba.njit(cache=True)
def _rectangle(x, z, length, width, ry, out):
    c, s = np.cos(ry), np.sin(ry)
    lx = (length / 2.0, length / 2.0, -length / 2.0, -length / 2.0)
    wz = (width / 2.0, -width / 2.0, -width / 2.0, width / 2.0)
    for i in range(4):
        out[i, 0] = x + c * lx[i] + s * wz[i]
        out[i, 1] = z - s * lx[i] + c * wz[i]


@numba.njit(cache=True)
def _signed_area(poly, count):
    total = 0.0
    for i in range(count):
        j = (i + 1) % count
        total += poly[i, 0] * poly[j, 1] - poly[j, 0] * poly[i, 1]
    return 0.5 * total


@numba.njit(cache=True)
def _intersection_area(a, b):
    """Area of the intersection of two convex quadrilaterals (any orientation)."""
    # Make the clip polygon counter-clockwise so "inside" is the left side of every edge.
    clip = b.copy()
    if _signed_area(clip, 4) < 0:
        clip = clip[::-1].copy()
    poly = np.empty((16, 2))
    work = np.empty((16, 2))
    for i in range(4):
        poly[i] = a[i]
    count = 4
    for e in range(4):
        px, pz = clip[e, 0], clip[e, 1]
        qx, qz = clip[(e + 1) % 4, 0], clip[(e + 1) % 4, 1]
        ex, ez = qx - px, qz - pz
        new = 0
        for i in range(count):
            cx, cz = poly[i, 0], poly[i, 1]
            sx, sz = poly[(i + count - 1) % count, 0], poly[(i + count - 1) % count, 1]
            side_c = ex * (cz - pz) - ez * (cx - px)
            side_s = ex * (sz - pz) - ez * (sx - px)
            if side_c >= 0:
                if side_s < 0:
                    t = side_s / (side_s - side_c)
                    work[new, 0] = sx + t * (cx - sx)
                    work[new, 1] = sz + t * (cz - sz)
                    new += 1
                work[new, 0] = cx
                work[new, 1] = cz
                new += 1
            elif side_s >= 0:
                t = side_s / (side_s - side_c)
                work[new, 0] = sx + t * (cx - sx)
                work[new, 1] = sz + t * (cz - sz)
                new += 1
        count = new
        for i in range(count):
            poly[i] = work[i]
        if count < 3:
            return 0.0
    return abs(_signed_area(poly, count))


@numba.njit(cache=True)
def _pairwise(boxes_a, boxes_b, criterion, volume):
    """boxes: (N, 7) x y z h w l ry -> (Na, Nb) BEV or 3D overlaps."""
    result = np.zeros((boxes_a.shape[0], boxes_b.shape[0]))
    ra = np.empty((4, 2))
    rb = np.empty((4, 2))
    for i in range(boxes_a.shape[0]):
        xa, ya, za, ha, wa, la, rya = boxes_a[i]
        _rectangle(xa, za, la, wa, rya, ra)
        radius_a = 0.5 * np.sqrt(la * la + wa * wa)
        for j in range(boxes_b.shape[0]):
            xb, yb, zb, hb, wb, lb, ryb = boxes_b[j]
            radius_b = 0.5 * np.sqrt(lb * lb + wb * wb)
            if (xa - xb) ** 2 + (za - zb) ** 2 > (radius_a + radius_b) ** 2:
                continue
            _rectangle(xb, zb, lb, wb, ryb, rb)
            inter = _intersection_area(ra, rb)
            if inter <= 0:
                continue
            size_a, size_b = la * wa, lb * wb
            if volume:
                height = min(ya, yb) - max(ya - ha, yb - hb)
                if height <= 0:
                    continue
                inter = inter * height
                size_a, size_b = size_a * ha, size_b * hb
            denominator = size_a + size_b - inter if criterion == -1 else size_a
            if denominator > 0:
                result[i, j] = inter / denominator
    return result


def _as_boxes(location: np.ndarray, dimensions: np.ndarray, rotation_y: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(np.concatenate([location, dimensions, rotation_y[:, None]], axis=1), dtype=np.float64)


def ground_overlap(loc_a, dims_a, ry_a, loc_b, dims_b, ry_b, criterion: int = -1) -> np.ndarray:
    """BEV overlap of every a with every b: (Na, 3) locations, (Na, 3) h w l, (Na,) ry -> (Na, Nb)."""
    return _pairwise(_as_boxes(loc_a, dims_a, ry_a), _as_boxes(loc_b, dims_b, ry_b), criterion, False)


def box3d_overlap(loc_a, dims_a, ry_a, loc_b, dims_b, ry_b, criterion: int = -1) -> np.ndarray:
    """3D overlap of every a with every b (BEV intersection x height overlap) -> (Na, Nb)."""
    return _pairwise(_as_boxes(loc_a, dims_a, ry_a), _as_boxes(loc_b, dims_b, ry_b), criterion, True)
