"""What hides part of a car without a detection of its own: a pole, a pedestrian, a missed car.

The mask loss compares a car's render with the union of every detection mask of the frame, so a
detected car in front costs the car behind it nothing where it hides it. An occluder that no
detection covers would be charged as background: the render of the hidden part "sticks out"
of the mask, and the fit shrinks or slides the car to hide it. The depth map shows such
occluders: inside the car's box, outside every mask, pixels clearly nearer than the car's own
nearest visible surface. ``occluder_masks`` finds them, and ``fit.evidence.crops.make_crops``
adds them to that car's foreground, as the union does for detected occluders. And a detection
box ends where its mask ends: where something in front ends it (``hidden_edges``), the box edge
is the occluder's, and L_b charges a render only for falling short of it
(``fit.fitter.FrameFitter._charged_boxes``), as it does at the image's edges.

The road in the box is not nearer than the car: a level road at the box's bottom row is as far
as the car's nearest contact, and farther above it; so only what stands between the camera and
the car is found.
"""

from __future__ import annotations

import numpy as np

# The car's nearest visible surface: this percentile of the map's depth in its own mask (the
# nearest few per cent are often an edge's bleed from a nearer object).
NEAR_PERCENTILE = 10.0


def _checked(depth, masks, keep, boxes, margin: float) -> tuple:
    """The arguments of ``occluder_masks`` and ``hidden_edges`` as arrays, or a ValueError naming one."""
    depth = np.asarray(depth)
    masks = np.asarray(masks, dtype=bool)
    if depth.ndim != 2 or masks.ndim != 3 or masks.shape[1:] != depth.shape:
        raise ValueError(f"masks must be (M, H, W) over depth's (H, W), got {masks.shape} and {depth.shape}")
    keep = np.asarray(keep, dtype=np.int64)
    boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 4)
    if len(boxes) != len(keep):
        raise ValueError(f"boxes must be ({len(keep)}, 4), one per kept car, got {boxes.shape}")
    if not 0 < margin < 1:
        raise ValueError(f"margin must lie in (0, 1), got {margin}")
    return depth, masks, keep, boxes


def _nearest_surface(depth: np.ndarray, mask: np.ndarray) -> float | None:
    """The car's nearest visible surface: ``NEAR_PERCENTILE`` of the map's valid depth in its
    mask; None without any."""
    values = depth[mask & (depth > 0)]
    return float(np.percentile(values, NEAR_PERCENTILE)) if values.size else None


def _box_pixels(box: np.ndarray, height: int, width: int) -> tuple[int, int, int, int]:
    """The first and last pixel column and row (x0, y0, x1, y1, inclusive) whose centres lie in
    the box x1 y1 x2 y2, within the image."""
    x0, y0 = max(0, int(np.ceil(box[0]))), max(0, int(np.ceil(box[1])))
    return x0, y0, min(width - 1, int(np.floor(box[2]))), min(height - 1, int(np.floor(box[3])))


def occluder_masks(
    depth: np.ndarray, masks: np.ndarray, keep: np.ndarray, boxes: np.ndarray, margin: float
) -> np.ndarray:
    """(N, H, W) bool: for each kept car ``keep[n]``, the pixels inside its box ``boxes[n]`` that
    no detection mask covers and whose valid depth is nearer than ``1 - margin`` times the car's
    nearest surface (``NEAR_PERCENTILE`` of the map in its own mask); none for a car without
    depth in its mask.

    depth: (H, W) metres, 0 invalid; masks: (M, H, W) bool, every detection; keep: (N,) int
    positions in masks; boxes: (N, 4) x1 y1 x2 y2 pixels; margin: in (0, 1).

    Example:
        >>> depth = np.full((20, 30), 20.0, np.float32)
        >>> masks = np.zeros((1, 20, 30), bool); masks[0, 5:15, 5:25] = True
        >>> depth[5:15, 12:14] = 8.0; masks[0, 5:15, 12:14] = False  # a pole in front of the car
        >>> found = occluder_masks(depth, masks, np.array([0]), np.array([[4.5, 4.5, 24.5, 14.5]]), 0.1)
        >>> int(found.sum()), bool(found[0, 5:15, 12:14].all())
        (20, True)
    """
    depth, masks, keep, boxes = _checked(depth, masks, keep, boxes, margin)
    height, width = depth.shape
    free = ~masks.any(axis=0) & (depth > 0)
    out = np.zeros((len(keep), height, width), bool)
    for n, (index, box) in enumerate(zip(keep, boxes)):
        near = _nearest_surface(depth, masks[index])
        if near is None:
            continue
        x0, y0, x1, y1 = _box_pixels(box, height, width)
        x1, y1 = x1 + 1, y1 + 1
        region = free[y0:y1, x0:x1] & (depth[y0:y1, x0:x1] < (1 - margin) * near)
        out[n, y0:y1, x0:x1] = region
    return out


def hidden_edges(
    depth: np.ndarray, masks: np.ndarray, keep: np.ndarray, boxes: np.ndarray, margin: float, share: float = 0.25
) -> np.ndarray:
    """(N, 4) bool, for each kept car and each side of its box (left, top, right, bottom, as
    ``fit.evidence.inputs.EDGES``): whether something in front of the car ends its mask there,
    so that the box edge is the occluder's, not the car's. The 2-pixel strip just outside that
    side (over the box's extent along it) is hiding where at least ``share`` of it is another
    detection's mask nearer than the car (its median depth under the car's) or, outside every
    mask, map depth nearer than ``1 - margin`` times the car's nearest surface (as
    ``occluder_masks``).

    Example:
        >>> depth = np.full((20, 40), 30.0, np.float32)
        >>> masks = np.zeros((2, 20, 40), bool); masks[0, 5:15, 5:20] = True; masks[1, 3:18, 20:30] = True
        >>> depth[masks[0]] = 20.0; depth[masks[1]] = 10.0  # car 1 stands in front of car 0's right end
        >>> boxes = np.array([[4.5, 4.5, 19.5, 14.5], [19.5, 2.5, 29.5, 17.5]])
        >>> hidden_edges(depth, masks, np.array([0, 1]), boxes, 0.1).tolist()
        [[False, False, True, False], [False, False, False, False]]
    """
    depth, masks, keep, boxes = _checked(depth, masks, keep, boxes, margin)
    height, width = depth.shape
    valid = depth > 0
    medians = np.array([float(np.median(depth[m & valid])) if (m & valid).any() else np.inf for m in masks])
    out = np.zeros((len(keep), 4), bool)
    for n, (index, box) in enumerate(zip(keep, boxes)):
        near = _nearest_surface(depth, masks[index])
        if near is None:
            continue
        nearer_masks = [m for m in range(len(masks)) if m != index and medians[m] < medians[index]]
        in_front = masks[nearer_masks].any(axis=0) if nearer_masks else np.zeros((height, width), bool)
        in_front |= ~masks.any(axis=0) & valid & (depth < (1 - margin) * near)
        x0, y0, x1, y1 = _box_pixels(box, height, width)
        strips = (
            in_front[y0 : y1 + 1, max(0, x0 - 2) : x0],
            in_front[max(0, y0 - 2) : y0, x0 : x1 + 1],
            in_front[y0 : y1 + 1, x1 + 1 : x1 + 3],
            in_front[y1 + 1 : y1 + 3, x0 : x1 + 1],
        )
        out[n] = [strip.size > 0 and strip.mean() >= share for strip in strips]
    return out
