"""What hides part of a car without a detection of its own: a pole, a pedestrian, a missed car.

The mask loss compares a car's render with the union of every detection mask of the frame, so a
detected car in front costs the car behind it nothing where it hides it. An occluder that no
detection covers would be charged as background: the render of the hidden part "sticks out"
of the mask, and the fit shrinks or slides the car to hide it. The depth map shows such
occluders: inside the car's box, outside every mask, pixels clearly nearer than the car's own
nearest visible surface. ``occluder_masks`` finds them, and ``fit.evidence.crops.make_crops``
adds them to that car's foreground, as the union does for detected occluders.

The road in the box is not nearer than the car: a level road at the box's bottom row is as far
as the car's nearest contact, and farther above it; so only what stands between the camera and
the car is found.
"""

from __future__ import annotations

import numpy as np

# The car's nearest visible surface: this percentile of the map's depth in its own mask (the
# nearest few per cent are often an edge's bleed from a nearer object).
NEAR_PERCENTILE = 10.0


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
    height, width = depth.shape
    free = ~masks.any(axis=0) & (depth > 0)
    out = np.zeros((len(keep), height, width), bool)
    for n, (index, box) in enumerate(zip(keep, boxes)):
        values = depth[masks[index] & (depth > 0)]
        if not values.size:
            continue
        near = float(np.percentile(values, NEAR_PERCENTILE))
        x0, y0 = max(0, int(np.ceil(box[0]))), max(0, int(np.ceil(box[1])))
        x1, y1 = min(width, int(np.floor(box[2])) + 1), min(height, int(np.floor(box[3])) + 1)
        region = free[y0:y1, x0:x1] & (depth[y0:y1, x0:x1] < (1 - margin) * near)
        out[n, y0:y1, x0:x1] = region
    return out
