"""Detection masks moved onto the image's own edges.

A detector's mask often sits a pixel or two outside or inside the object's true outline, and
the fit reads that outline three times: the mask loss, the size cue, and the depth the mask
gives on the road plane (``fit.evidence.road.contact_depths``), where one pixel of bottom edge at 30 m
is over 2 % of the distance. The image itself shows where the outline is: across the true
contour the colour changes, a pixel outside or inside it the colour on both sides is the
car's or the background's. ``snap_masks`` grows or shrinks each mask by the whole number of
pixels (within ``reach``) whose contour crosses the largest colour step, and keeps it as it
is where no offset clearly does better.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from data_tools.masks import grown

# An offset other than 0 must beat the mask as given by this factor of its contour contrast:
# on a blurred or textureless edge the contrasts of nearby offsets differ by noise only.
MIN_GAIN = 1.05
# Masks smaller than this many pixels keep their outline: a few pixels give no contour to read.
MIN_PIXELS = 30


@dataclass(frozen=True)
class SnappedMasks:
    """masks: (N, H, W) bool, each detection's mask grown (offset > 0) or shrunk (< 0) by
    ``offsets`` pixels; offsets: (N,) int64 pixels, 0 where the mask is kept as given."""

    masks: np.ndarray
    offsets: np.ndarray


def contour_contrast(image: np.ndarray, mask: np.ndarray) -> float:
    """Mean colour step across ``mask``'s contour: over every pair of 4-neighbours with one pixel
    inside the mask and one outside, the sum over channels of their absolute difference.
    image: (H, W, C) float; mask: (H, W) bool. 0 for a mask with no contour inside the image.

    >>> import numpy as np
    >>> image = np.zeros((8, 8, 3)); image[2:6, 2:6] = 1.0  # a white square on black
    >>> mask = np.zeros((8, 8), bool); mask[2:6, 2:6] = True
    >>> contour_contrast(image, mask), contour_contrast(image, grown(mask, 1))
    (3.0, 0.0)
    """
    image = np.asarray(image, dtype=np.float32)
    if image.ndim != 3 or image.shape[:2] != mask.shape:
        raise ValueError(f"image must be (H, W, C) with (H, W) = mask's {mask.shape}, got {image.shape}")
    total, count = 0.0, 0
    for axis in (0, 1):
        inside_first = mask[:-1] & ~mask[1:] if axis == 0 else mask[:, :-1] & ~mask[:, 1:]
        inside_second = ~mask[:-1] & mask[1:] if axis == 0 else ~mask[:, :-1] & mask[:, 1:]
        step = np.abs(np.diff(image, axis=axis)).sum(axis=-1)
        crossing = inside_first | inside_second
        total += float(step[crossing].sum())
        count += int(crossing.sum())
    return total / count if count else 0.0


def snap_masks(image: np.ndarray, masks: np.ndarray, reach: int = 3) -> SnappedMasks:
    """Each of ``masks`` grown or shrunk by the offset in [-reach, reach] pixels whose contour
    has the largest ``contour_contrast`` in ``image``, if it beats the mask as given by
    ``MIN_GAIN``; ties go to the smaller offset. reach 0 keeps every mask.

    image: (H, W, 3) float32 RGB in [0, 1]; masks: (N, H, W) bool.

    >>> import numpy as np
    >>> image = np.full((40, 60, 3), 0.2, np.float32); image[10:30, 15:45] = 0.8  # a car
    >>> masks = np.zeros((2, 40, 60), bool)
    >>> masks[0, 8:32, 13:47] = True  # drawn 2 px too big
    >>> masks[1, 11:29, 16:44] = True  # 1 px too small
    >>> snapped = snap_masks(image, masks)
    >>> snapped.offsets.tolist(), bool((snapped.masks[0] == snapped.masks[1]).all()), int(snapped.masks[0].sum())
    ([-2, 1], True, 600)
    """
    masks = np.asarray(masks)
    if masks.ndim != 3 or masks.dtype != bool:
        raise ValueError(f"masks must be (N, H, W) bool, got {masks.shape} {masks.dtype}")
    image = np.asarray(image)
    if image.ndim != 3 or image.shape[:2] != masks.shape[1:]:
        raise ValueError(f"image must be (H, W, 3) with (H, W) = the masks' {masks.shape[1:]}, got {image.shape}")
    if not (isinstance(reach, int) and not isinstance(reach, bool) and reach >= 0):
        raise ValueError(f"reach must be an integer >= 0, got {reach!r}")
    out = masks.copy()
    offsets = np.zeros(len(masks), np.int64)
    if reach == 0:
        return SnappedMasks(out, offsets)
    height, width = masks.shape[1:]
    pad = reach + 2
    for index, mask in enumerate(masks):
        if mask.sum() < MIN_PIXELS:
            continue
        rows, columns = np.nonzero(mask)
        top, bottom = max(rows.min() - pad, 0), min(rows.max() + pad + 1, height)
        left, right = max(columns.min() - pad, 0), min(columns.max() + pad + 1, width)
        crop, pixels = mask[top:bottom, left:right], image[top:bottom, left:right]
        candidates = sorted(range(-reach, reach + 1), key=abs)  # ties go to the smaller offset
        grown_crops = {offset: grown(crop, offset) for offset in candidates}
        contrasts = {o: contour_contrast(pixels, c) if c.any() else 0.0 for o, c in grown_crops.items()}
        best = max(candidates, key=lambda offset: contrasts[offset])
        if best != 0 and contrasts[best] > MIN_GAIN * contrasts[0]:
            offsets[index] = best
            out[index, top:bottom, left:right] = grown_crops[best]
    return SnappedMasks(out, offsets)


__all__ = ["SnappedMasks", "contour_contrast", "snap_masks"]
