"""Mask morphology shared by the synthetic detector's noise (``data_tools.noise``) and the
fitter's reading of masks (``fit.evidence``): one home for growing and shrinking a mask."""

from __future__ import annotations

import cv2
import numpy as np


def grown(mask: np.ndarray, pixels: int) -> np.ndarray:
    """(H, W) bool ``mask`` dilated (``pixels`` > 0) or eroded (< 0) by a square of that radius.

    >>> import numpy as np
    >>> mask = np.zeros((9, 9), bool); mask[3:6, 3:6] = True
    >>> int(grown(mask, 1).sum()), int(grown(mask, -1).sum()), int(grown(mask, 0).sum())
    (25, 1, 9)
    """
    if pixels == 0:
        return mask.copy()
    kernel = np.ones((2 * abs(pixels) + 1,) * 2, np.uint8)
    operation = cv2.dilate if pixels > 0 else cv2.erode
    return operation(mask.astype(np.uint8), kernel).astype(bool)
