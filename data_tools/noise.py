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
    positives per frame (Poisson mean); scores fall with visibility."""

    mask_px: int = 2
    box_jitter: float = 0.03
    miss_occluded: float = 0.4
    false_positives: float = 0.5
    score_noise: float = 0.08

    def __post_init__(self) -> None:
        require_number(self.mask_px, "detector.mask_px", 0, integer=True)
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


def noisy_mask(mask: np.ndarray, config: DetectorNoise | None, rng: np.random.Generator) -> np.ndarray:
    if config is None or config.mask_px <= 0:
        return mask.copy()
    amount = int(rng.integers(-config.mask_px, config.mask_px + 1))
    if amount == 0:
        return mask.copy()
    kernel = np.ones((2 * abs(amount) + 1, 2 * abs(amount) + 1), np.uint8)
    op = cv2.dilate if amount > 0 else cv2.erode
    out = op(mask.astype(np.uint8), kernel).astype(bool)
    return out if out.any() else mask.copy()
