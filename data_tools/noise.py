"""Imperfections of the fitter's inputs: a monocular depth error model and detector noise.

Presets (``--noise``): ``none`` (exact masks, boxes and depth), ``default`` (a good
self-supervised depth network and a strong instance segmenter) and ``harsh``. Every field
can be overridden from a YAML file that loads strictly (an unknown key is an error).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import cv2
import numpy as np

from .config_file import check_keys, require_number
from .masks import grown


@dataclass(frozen=True)
class DepthNoise:
    """scale_sigma: per-frame log-scale bias; field_sigma: relative amplitude of a smooth
    error field with ``field_cells`` cells across the image; bleed_px: depth smeared across
    object edges; far_dropout: fraction of pixels beyond ``far_metres`` left invalid (0);
    pixel_sigma: relative per-pixel noise. Off (0) in the three presets: object_sigma: each
    object's own relative depth offset (its surface off from where it meets the road);
    scale_bias: a further per-frame scale, uniform in [1 - scale_bias, 1 + scale_bias];
    hole_fraction: share of the image in blocky holes without depth; sparse_fraction < 1:
    only this random share of the pixels keeps depth (LiDAR-like density)."""

    scale_sigma: float = 0.07
    field_sigma: float = 0.1
    field_cells: int = 6
    bleed_px: int = 3
    far_metres: float = 60.0
    far_dropout: float = 0.5
    pixel_sigma: float = 0.02
    object_sigma: float = 0.0
    scale_bias: float = 0.0
    hole_fraction: float = 0.0
    sparse_fraction: float = 1.0

    def __post_init__(self) -> None:
        for name in ("scale_sigma", "field_sigma", "far_metres", "pixel_sigma", "object_sigma"):
            require_number(getattr(self, name), f"depth.{name}", 0)
        for name in ("field_cells", "bleed_px"):
            require_number(getattr(self, name), f"depth.{name}", 0, integer=True)
        for name in ("far_dropout", "hole_fraction"):
            require_number(getattr(self, name), f"depth.{name}", 0, 1)
        require_number(self.scale_bias, "depth.scale_bias", 0, 0.5)
        require_number(self.sparse_fraction, "depth.sparse_fraction", 0.001, 1)
        if self.field_cells < 1:
            raise ValueError(f"depth.field_cells must be >= 1, got {self.field_cells}")


@dataclass(frozen=True)
class DetectorNoise:
    """Mask erosion / dilation up to ``mask_px``; box jitter (fraction of the box size);
    ``miss_occluded``: chance to miss a car that is largely occluded (level 2); false
    positives per frame (Poisson mean); scores fall with visibility. ``mask_grid`` > 0: each
    mask is first drawn on a grid of that many cells across its box and resampled to the
    image, as a Mask R-CNN head predicts masks on 28 x 28 cells: rounded corners, wheels and
    mirrors smoothed away (0: off). ``mask_wobble_px`` > 0: the outline is then moved by a
    smooth random displacement of that standard deviation (pixels, changing every ~8 px along
    the contour), so that its error varies around the car instead of being one offset."""

    mask_px: int = 2
    mask_grid: int = 0
    mask_wobble_px: float = 0.0
    box_jitter: float = 0.03
    miss_occluded: float = 0.4
    false_positives: float = 0.5
    score_noise: float = 0.08

    def __post_init__(self) -> None:
        require_number(self.mask_px, "detector.mask_px", 0, integer=True)
        require_number(self.mask_grid, "detector.mask_grid", 0, integer=True)
        require_number(self.mask_wobble_px, "detector.mask_wobble_px", 0, 10)
        if 0 < self.mask_grid < 4:
            raise ValueError(f"detector.mask_grid must be 0 (off) or at least 4 cells, got {self.mask_grid}")
        for name in ("box_jitter", "false_positives", "score_noise"):
            require_number(getattr(self, name), f"detector.{name}", 0)
        require_number(self.miss_occluded, "detector.miss_occluded", 0, 1)


@dataclass(frozen=True)
class NoiseConfig:
    depth: DepthNoise | None = DepthNoise()
    detector: DetectorNoise | None = DetectorNoise()


# The depth-robustness family: error structures a monocular network (or a LiDAR) could give,
# each with the default detector. Amplitudes are set so that the depth abs-rel is about that of
# ``default`` (0.09) where the structure allows: the members differ in the shape of the error,
# not in its size. ``depth-lidar`` is sparse and nearly exact instead.
_QUIET = {"scale_sigma": 0.0, "field_sigma": 0.0, "bleed_px": 0, "far_dropout": 0.0, "pixel_sigma": 0.01}
DEPTH_FAMILY = {
    "depth-field-6": DepthNoise(**{**_QUIET, "field_sigma": 0.125, "field_cells": 6}),
    "depth-field-12": DepthNoise(**{**_QUIET, "field_sigma": 0.127, "field_cells": 12}),
    "depth-field-24": DepthNoise(**{**_QUIET, "field_sigma": 0.128, "field_cells": 24}),
    "depth-objects": DepthNoise(**{**_QUIET, "object_sigma": 0.05, "field_sigma": 0.13, "field_cells": 12}),
    "depth-scale-bias": DepthNoise(**{**_QUIET, "scale_bias": 0.10, "field_sigma": 0.11, "field_cells": 12}),
    "depth-bleed": DepthNoise(**{**_QUIET, "bleed_px": 8, "field_sigma": 0.12, "field_cells": 12}),
    "depth-holes": DepthNoise(hole_fraction=0.25),
    "depth-far-dropout": DepthNoise(far_metres=30.0, far_dropout=0.9),
    "depth-lidar": DepthNoise(**{**_QUIET, "sparse_fraction": 0.05}),
}

PRESETS = {
    "none": NoiseConfig(depth=None, detector=None),
    "default": NoiseConfig(),
    "harsh": NoiseConfig(
        depth=DepthNoise(
            scale_sigma=0.1, field_sigma=0.15, bleed_px=6, far_metres=40.0, far_dropout=0.8, pixel_sigma=0.05
        ),
        detector=DetectorNoise(mask_px=4, box_jitter=0.08, miss_occluded=0.7, false_positives=2.0, score_noise=0.15),
    ),
    **{name: NoiseConfig(depth=depth) for name, depth in DEPTH_FAMILY.items()},
    # default's depth and detector, with the masks of a detector that predicts them on coarse cells
    "rough-masks": NoiseConfig(detector=DetectorNoise(mask_grid=28, mask_wobble_px=1.5)),
}


def noise_from_dict(preset: str, overrides: dict | None) -> NoiseConfig:
    """The preset with ``overrides`` ({"depth": {...}, "detector": {...}}) applied strictly."""
    if preset not in PRESETS:
        raise ValueError(f"noise preset must be one of {', '.join(PRESETS)}, got {preset!r}")
    config = PRESETS[preset]
    if not overrides:
        return config
    check_keys(overrides, NoiseConfig, "noise")
    changes = {}
    for name, cls in (("depth", DepthNoise), ("detector", DetectorNoise)):
        if name in overrides:
            part = overrides[name]
            if part is None:
                changes[name] = None
                continue
            base = getattr(config, name) or cls()
            changes[name] = replace(base, **check_keys(part, cls, f"noise.{name}"))
    return replace(config, **changes)


def noisy_depth(
    depth: np.ndarray, config: DepthNoise | None, rng: np.random.Generator, instances: np.ndarray | None = None
) -> np.ndarray:
    """(H, W) float32 metres, 0 invalid -> a plausible monocular estimate (0 still invalid).

    instances: (H, W) int, 0 for the background and k > 0 on object k, for ``object_sigma``.
    The errors that are off by default draw their random numbers after all the others, and
    only when on, so the presets' maps do not change with them.

    The bleed acts at depth discontinuities only: pixels within ``bleed_px`` of a jump of more
    than 10 % between neighbours (or of an invalid pixel) in the true depth. A slanted surface
    such as the road far ahead changes by a few percent a row and is left alone (a test on the
    spread of the whole window would flag the far road's every pixel and pull the road nearer
    than the cars standing on it). The bleed blends the
    smooth estimate (before per-pixel noise) with its local minimum, so the minimum of noisy
    pixels does not pull the near side of an edge towards the camera too.
    """
    if config is None:
        return depth.copy()
    height, width = depth.shape
    valid = depth > 0
    scale = float(np.exp(rng.normal(0, config.scale_sigma)))
    cells = max(2, config.field_cells)
    coarse = rng.normal(0, config.field_sigma, (max(2, cells * height // width), cells)).astype(np.float32)
    field = cv2.resize(coarse, (width, height), interpolation=cv2.INTER_CUBIC)
    smooth = (depth * scale * np.exp(field)).astype(np.float32)
    pixel = np.exp(rng.normal(0, config.pixel_sigma, depth.shape)).astype(np.float32)
    if config.bleed_px > 0:
        # Networks blur depth across object boundaries: near depth spreads outwards a little.
        filled = np.where(valid, depth, 1e4).astype(np.float32)
        jump = np.zeros(depth.shape, bool)  # both pixels of every > 10 % step between neighbours
        down = np.abs(filled[1:] - filled[:-1]) > 0.1 * np.minimum(filled[1:], filled[:-1])
        across = np.abs(filled[:, 1:] - filled[:, :-1]) > 0.1 * np.minimum(filled[:, 1:], filled[:, :-1])
        jump[1:] |= down
        jump[:-1] |= down
        jump[:, 1:] |= across
        jump[:, :-1] |= across
        kernel = np.ones((2 * config.bleed_px + 1, 2 * config.bleed_px + 1), np.uint8)
        edges = cv2.dilate(jump.astype(np.uint8), kernel).astype(bool)
        near = cv2.erode(np.where(valid, smooth, 1e4).astype(np.float32), kernel)
        blend = np.clip(rng.uniform(0.3, 0.7), 0, 1)
        smooth = np.where(edges & valid, blend * near + (1 - blend) * smooth, smooth)
    out = smooth * pixel
    far = valid & (depth > config.far_metres) & (rng.uniform(size=depth.shape) < config.far_dropout)
    out[far | ~valid] = 0
    if config.object_sigma > 0:
        if instances is None or instances.shape != depth.shape:
            raise ValueError(
                f"object_sigma needs instances of shape {depth.shape}, got "
                f"{None if instances is None else instances.shape}"
            )
        ids = np.unique(instances[instances > 0])
        offsets = np.ones(int(instances.max()) + 1 if ids.size else 1, np.float32)
        offsets[ids] = 1 + rng.normal(0, config.object_sigma, ids.size)
        out = np.where(instances > 0, out * offsets[np.clip(instances, 0, None)], out)
    if config.scale_bias > 0:
        out = out * float(1 + rng.uniform(-config.scale_bias, config.scale_bias))
    if config.hole_fraction > 0:  # blocks of 8 x 8 pixels
        blocks = rng.uniform(size=((height + 7) // 8, (width + 7) // 8)) < config.hole_fraction
        out[np.kron(blocks, np.ones((8, 8), bool))[:height, :width]] = 0
    if config.sparse_fraction < 1:
        out[rng.uniform(size=depth.shape) >= config.sparse_fraction] = 0
    return out.astype(np.float32)


def abs_rel(estimate: np.ndarray, truth: np.ndarray) -> float:
    """Mean |d - d*| / d* over pixels valid in both."""
    both = (estimate > 0) & (truth > 0)
    return float(np.mean(np.abs(estimate[both] - truth[both]) / truth[both])) if both.any() else 0.0


def coarse_mask(mask: np.ndarray, cells: int) -> np.ndarray:
    """(H, W) bool ``mask`` as a head with ``cells`` x ``cells`` outputs over its box draws it:
    averaged onto the cells, resampled bilinearly to the box's pixels, kept where >= 0.5.

    >>> import numpy as np
    >>> mask = np.zeros((60, 80), bool); mask[10:50, 10:70] = True; mask[10:14, 10:14] = False  # a notch
    >>> coarse = coarse_mask(mask, 4)
    >>> bool(coarse[30, 40]), bool(coarse[0, 0]), int((coarse != mask).sum()) > 0
    (True, False, True)
    """
    rows, columns = np.nonzero(mask)
    if rows.size == 0:
        return mask.copy()
    top, bottom, left, right = rows.min(), rows.max() + 1, columns.min(), columns.max() + 1
    box = mask[top:bottom, left:right].astype(np.float32)
    cells_image = cv2.resize(box, (cells, cells), interpolation=cv2.INTER_AREA)
    back = cv2.resize(cells_image, (right - left, bottom - top), interpolation=cv2.INTER_LINEAR)
    out = np.zeros_like(mask)
    out[top:bottom, left:right] = back >= 0.5
    return out if out.any() else mask.copy()


def wobbly_mask(mask: np.ndarray, sigma_px: float, rng: np.random.Generator, cell_px: int = 8) -> np.ndarray:
    """(H, W) bool ``mask`` resampled through a smooth random displacement field: each pixel
    reads the mask ``(dx, dy)`` away, both N(0, sigma_px) on a grid of ``cell_px`` cells,
    interpolated bicubically between them. Draws from ``rng`` only for a non-empty mask."""
    rows, columns = np.nonzero(mask)
    if rows.size == 0 or sigma_px <= 0:
        return mask.copy()
    height, width = mask.shape
    pad = int(np.ceil(4 * sigma_px)) + 2
    top, bottom = max(rows.min() - pad, 0), min(rows.max() + pad + 1, height)
    left, right = max(columns.min() - pad, 0), min(columns.max() + pad + 1, width)
    crop_h, crop_w = bottom - top, right - left
    cells = (max(2, crop_h // cell_px + 1), max(2, crop_w // cell_px + 1))
    dx, dy = (
        cv2.resize((sigma_px * rng.standard_normal(cells)).astype(np.float32), (crop_w, crop_h), cv2.INTER_CUBIC)
        for _ in range(2)
    )
    grid_y, grid_x = np.mgrid[0:crop_h, 0:crop_w].astype(np.float32)
    crop = mask[top:bottom, left:right].astype(np.float32)
    moved = cv2.remap(crop, grid_x + dx, grid_y + dy, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    out = np.zeros_like(mask)
    out[top:bottom, left:right] = moved >= 0.5
    return out if out.any() else mask.copy()


def noisy_mask(mask: np.ndarray, config: DetectorNoise | None, rng: np.random.Generator) -> np.ndarray:
    if config is None:
        return mask.copy()
    if config.mask_grid > 0:
        mask = coarse_mask(mask, config.mask_grid)
    if config.mask_wobble_px > 0:
        mask = wobbly_mask(mask, config.mask_wobble_px, rng)
    if config.mask_px <= 0:
        return mask.copy()
    out = grown(mask, int(rng.integers(-config.mask_px, config.mask_px + 1)))
    return out if out.any() else mask.copy()
