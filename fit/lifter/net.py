"""The lifter: a small CNN that maps one detection to its 3D box at once, with an uncertainty
for each part of it, trained on ``fit-kitti``'s own boxes (``fit.lifter.training``).

It predicts the fitter's own variables (``fit.parameters``), so that its answer is both a box
and a start for the fit:

- the bottom centre's reference pixel as an offset from the detection box, in half box sizes
  (``fit.parameters.reference_pixel``);
- the bottom centre's camera z as ``log(z / z_ref)``, with ``z_ref`` the car's median depth in
  the map (the pinhole distance of a 1.5 m tall box where the map has none);
- ``log(h, w, l / MEAN_SIZE)``;
- alpha (KITTI's observation angle) as K bins and a residual in each, so the front and the back
  of a car are two classes, never the two ends of one regression.

Inputs (``lifter_inputs``): a (S, S, 6) float32 channels-last crop, square around the box
(``fit.cues.heading_net.square_warp``): RGB in [0, 1], the detection's own mask, the depth less
``z_ref`` in units of ``DEPTH_SPAN`` metres (clipped to +-1.5) and the depth's validity; and
``SCALARS`` numbers the crop has lost: log(z_ref / 20 m), the share of the mask with depth, the
pinhole log-distance, the ray's two angles, the box's log aspect, which image edges cut it and
the log of the map's error on the road under the car (``fit.evidence.road.road_ratios``, the
ratio the fit's depth calibration starts from), so that a map off by a scale is read as such.

``LifterNet.lift`` averages the crop and its mirror (a mirrored car is the same car turned the
other way: ``mirror_inputs``) and gives ``Lifted``: the boxes and their uncertainties.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch
from torch import nn

from fit.cues.heading_net import (
    DEPTH_SPAN,
    bin_centres,
    crop_window,
    car_depth,
    crop_features,
    feature_size,
    mirror_alpha,
)
from fit.cues.heading_net import check_crop_net, square_warp, turn_probability
from fit.cues.size_net import MEAN_SIZE
from fit.parameters import Boxes3D, alpha_to_ry, back_project, reference_pixel, wrap_angle
from prior.render.checks import check_tensor
from prior.weights import load_net, save_weights

FORMAT = "monodr-lifter"
BUNDLED_LIFTER = Path(__file__).resolve().parent / "weights" / "lifter.safetensors"
CHANNELS = 6  # R, G, B, mask, depth offset, depth valid
SCALARS = 11
REGRESSED = 6  # offset u, offset v, log z / z_ref, log h, w, l / MEAN_SIZE
PINHOLE_HEIGHT = 1.5  # metres: the car height of the pinhole distance


@dataclass(frozen=True)
class LifterConfig:
    """The net's architecture: ``crop_size`` S (a multiple of 16), ``width`` the first
    convolution stage's channels (``fit.cues.heading_net.crop_features``), ``bins`` K of alpha."""

    crop_size: int = 48
    width: int = 16
    bins: int = 12

    def __post_init__(self):
        check_crop_net(self.crop_size, self.width)
        if not (isinstance(self.bins, int) and self.bins >= 4 and self.bins % 2 == 0):
            raise ValueError(f"bins must be an even int >= 4, got {self.bins!r}")


@dataclass(frozen=True)
class LifterInputs:
    """N detections as the net reads them. crops: (N, S, S, 6) float32 channels-last;
    scalars: (N, 11) float32; z_ref: (N,) float32 metres; boxes: (N, 4) float32 x1 y1 x2 y2
    pixels (the detection boxes)."""

    crops: torch.Tensor
    scalars: torch.Tensor
    z_ref: torch.Tensor
    boxes: torch.Tensor


@dataclass(frozen=True)
class Lifted:
    """The lifter's answer for N cars, float32 on the net's device.

    boxes: ``Boxes3D`` (location: bottom centre, camera frame, metres; dims h, w, l; ry; alpha).
    offset: (N, 2) the reference pixel's offset in half box sizes; z: (N,) the bottom centre's
        camera z, metres: with ``boxes.dims`` and ``alpha`` a start for the fit.
    sigma: (N, 6) the net's standard deviation of offset u, v (half box sizes), log z and
        log h, w, l (about their relative errors).
    flip: (N,) the probability mass of alpha's bins more than 90 degrees from ``alpha``: the
        chance that the car faces the other way.
    """

    boxes: Boxes3D
    offset: torch.Tensor
    z: torch.Tensor
    sigma: torch.Tensor
    flip: torch.Tensor


def crop_and_scalars(
    image: np.ndarray,
    depth: np.ndarray,
    mask: np.ndarray,
    box,
    P2: np.ndarray,
    cut: np.ndarray,
    size: int,
    road_ratio: float = 1.0,
) -> tuple[np.ndarray, np.ndarray, float]:
    """One detection's (S, S, 6) float32 crop, (11,) float32 scalars and z_ref metres (module
    docstring). ``image``: (H, W, 3) float32 in [0, 1]; ``depth``: (H, W) metres, <= 0
    invalid; ``mask``: (H, W) bool; ``box``: x1 y1 x2 y2 pixels; ``P2``: (3, 4) the camera;
    ``cut``: (4,) bool, whether the left, top, right, bottom image edge cuts the box;
    ``road_ratio``: observed / analytic road depth under the car (1: none known).

    >>> depth = np.zeros((40, 80), np.float32); depth[10:30, 20:60] = 12.0
    >>> P2 = np.array([[50.0, 0, 40, 0], [0, 50, 20, 0], [0, 0, 1, 0]])
    >>> crop, scalars, z_ref = crop_and_scalars(np.zeros((40, 80, 3), np.float32), depth, depth > 0,
    ...                                         (20, 10, 60, 30), P2, np.zeros(4, bool), 16)
    >>> crop.shape, z_ref, [round(float(v), 3) for v in scalars[:3]]
    ((16, 16, 6), 12.0, [-0.511, 1.0, -1.674])
    """
    import cv2

    x1, y1, x2, y2 = (float(v) for v in box)
    fx, fy, cx, cy = float(P2[0, 0]), float(P2[1, 1]), float(P2[0, 2]), float(P2[1, 2])
    pinhole = PINHOLE_HEIGHT * fy / max(y2 - y1, 1.0)
    share = float((depth[mask] > 0).mean()) if mask.any() else 0.0
    measured = car_depth(depth, mask, box)
    z_ref = measured if measured > 0 else pinhole
    rows, cols = crop_window(box, depth.shape)  # only the window the square crop covers is read
    image, depth, mask = image[rows, cols], depth[rows, cols], mask[rows, cols]
    warp = square_warp(box, size, (cols.start, rows.start))

    def warped(plane: np.ndarray, flags: int) -> np.ndarray:
        return cv2.warpAffine(plane, warp, (size, size), flags=flags)

    # nearest sampling commutes with the per-pixel offset: warp the map, then take the offset
    near = warped(np.ascontiguousarray(depth, dtype=np.float32), cv2.INTER_NEAREST)
    valid = near > 0
    offset = np.where(valid, np.clip((near - z_ref) / DEPTH_SPAN, -1.5, 1.5), 0.0).astype(np.float32)
    colour = warped(np.ascontiguousarray(image, dtype=np.float32), cv2.INTER_LINEAR)
    crop = np.concatenate(
        [
            colour.reshape(size, size, 3),
            warped(mask.astype(np.float32), cv2.INTER_LINEAR)[..., None],
            offset[..., None],
            valid.astype(np.float32)[..., None],
        ],
        axis=-1,
    )
    scalars = [
        math.log(z_ref / 20.0),
        share,
        math.log(pinhole / 20.0),
        math.atan2((x1 + x2) / 2 - cx, fx),
        math.atan2((y1 + y2) / 2 - cy, fy),
        math.log(max(x2 - x1, 1.0) / max(y2 - y1, 1.0)),
        *(float(c) for c in cut),
        float(np.clip(math.log(road_ratio) if road_ratio > 0 and math.isfinite(road_ratio) else 0.0, -1.0, 1.0)),
    ]
    return crop.astype(np.float32), np.array(scalars, np.float32), float(z_ref)


def mirror_inputs(crops: torch.Tensor, scalars: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """The inputs of the left-right mirrored scene: crops (N, S, S, 6) flipped along their
    width, the ray's horizontal angle negated, the left and right cuts swapped."""
    mirrored = scalars.clone()
    mirrored[:, 3] = -scalars[:, 3]
    mirrored[:, 6], mirrored[:, 8] = scalars[:, 8], scalars[:, 6]
    return crops.flip(2), mirrored


def mirror_targets(regressed: torch.Tensor, alpha: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """What the mirrored scene's targets are: offset u negated, alpha mirrored (``mirror_alpha``)."""
    mirrored = regressed.clone()
    mirrored[:, 0] = -regressed[:, 0]
    return mirrored, mirror_alpha(alpha)


class LifterNet(nn.Module):
    """(N, S, S, 6) crops and (N, 11) scalars -> (N, 12 + 2 K): the six regressed means
    (``REGRESSED``), their six log-variances, K bin logits of alpha and K residuals (radians,
    each bin's angle from its centre, bounded to half a bin by tanh).

    Example:
        >>> net = LifterNet(LifterConfig(crop_size=16, width=2, bins=4))
        >>> net(torch.zeros(5, 16, 16, 6), torch.zeros(5, 11)).shape
        torch.Size([5, 20])
    """

    def __init__(self, config: LifterConfig = LifterConfig()):
        super().__init__()
        self.config = config
        self.features = crop_features(config.width, CHANNELS)
        self.head = nn.Sequential(
            nn.Linear(feature_size(config.crop_size, config.width) + SCALARS, 256),
            nn.ReLU(),
            nn.Dropout(0.1),
            nn.Linear(256, 2 * REGRESSED + 2 * config.bins),
        )

    def forward(self, crops: torch.Tensor, scalars: torch.Tensor) -> torch.Tensor:
        size = self.config.crop_size
        sizes = check_tensor(crops, "crops", ("N", size, size, CHANNELS), floating=True)
        check_tensor(scalars, "scalars", ("N", SCALARS), sizes, floating=True)
        out = self.head(torch.cat([self.features(crops.permute(0, 3, 1, 2)).flatten(1), scalars], dim=1))
        half_bin = math.pi / self.config.bins
        residual = torch.tanh(out[:, 2 * REGRESSED + self.config.bins :]) * half_bin
        return torch.cat([out[:, : 2 * REGRESSED + self.config.bins], residual], dim=1)

    @torch.no_grad()
    def lift(self, inputs: LifterInputs, P: torch.Tensor) -> Lifted:
        """The boxes of ``inputs`` under the camera ``P`` (3, 4), the mean of the crop's and its
        mirror's answers (the mirror's alpha mirrored back)."""
        self.eval()
        bins = self.config.bins
        crops, scalars = mirror_inputs(inputs.crops, inputs.scalars)
        both = self(torch.cat([inputs.crops, crops]), torch.cat([inputs.scalars, scalars]))  # one pass for both
        straight, mirrored = both[: len(crops)], both[len(crops) :]
        mean_reg, _ = mirror_targets(mirrored[:, :REGRESSED], torch.zeros(len(mirrored), device=mirrored.device))
        regressed = 0.5 * (straight[:, :REGRESSED] + mean_reg)
        log_var = 0.5 * (straight[:, REGRESSED : 2 * REGRESSED] + mirrored[:, REGRESSED : 2 * REGRESSED])
        probabilities, angles = alpha_bins(straight, bins)
        mirrored_p, mirrored_angles = alpha_bins(mirrored, bins)
        # the mirror's bin k shows the car's bin mirror_bins(K)[k]; its angles mirror back
        order = mirror_bins(bins).to(probabilities.device)
        probabilities = 0.5 * (probabilities + mirrored_p[:, order])
        back = mirror_alpha(mirrored_angles[:, order])
        angles = torch.atan2(torch.sin(angles) + torch.sin(back), torch.cos(angles) + torch.cos(back))
        alpha = wrap_angle(angles.gather(1, probabilities.argmax(dim=1)[:, None])[:, 0])
        return decode(regressed, log_var, alpha, turn_probability(probabilities, alpha), inputs, P)


def mirror_bins(bins: int) -> torch.Tensor:
    """(K,) long: the bin of ``bin_centres(K)`` that each bin's centre lands in when mirrored
    (``mirror_alpha``: alpha -> pi - alpha); an involution.

    >>> mirror_bins(4).tolist()
    [1, 0, 3, 2]
    """
    return (bins // 2 - 1 - torch.arange(bins)) % bins


def alpha_bins(out: torch.Tensor, bins: int) -> tuple[torch.Tensor, torch.Tensor]:
    """(N, K) the bins' probabilities and (N, K) each bin's angle (centre plus residual),
    radians, from the net's output (N, 12 + 2 K)."""
    logits = out[:, 2 * REGRESSED : 2 * REGRESSED + bins]
    residual = out[:, 2 * REGRESSED + bins :]
    return torch.softmax(logits, dim=1), bin_centres(bins).to(out)[None] + residual


def decode(
    regressed: torch.Tensor,
    log_var: torch.Tensor,
    alpha: torch.Tensor,
    flip: torch.Tensor,
    inputs: LifterInputs,
    P: torch.Tensor,
) -> Lifted:
    """``Lifted`` from the regressed means (N, 6), their log-variances (N, 6), alpha (N,) and
    the flip probability (N,): the reference pixel back-projected at z through ``P`` (3, 4)."""
    offset = regressed[:, :2]
    z = inputs.z_ref * torch.exp(regressed[:, 2])
    dims = torch.exp(regressed[:, 3:6]) * regressed.new_tensor(MEAN_SIZE)
    if len(regressed):
        location = back_project(reference_pixel(offset, inputs.boxes), z, P.to(regressed))
    else:
        location = regressed.new_zeros(0, 3)
    boxes = Boxes3D(location=location, dims=dims, ry=alpha_to_ry(alpha, location), alpha=alpha)
    return Lifted(boxes, offset, z, torch.exp(0.5 * log_var.clamp(-12, 4)), flip)


def save_lifter(net: LifterNet, path: str | Path, info: dict | None = None) -> Path:
    """Write the net's weights and config atomically (``path`` ends in ``.safetensors``)."""
    return save_weights(net, path, FORMAT, asdict(net.config), info)


def load_lifter(path: str | Path | None = None, device: str | torch.device = "cpu") -> LifterNet:
    """A ``LifterNet`` from a weights file (default: the bundled one), in eval mode on ``device``;
    ``WeightsError`` (one line, naming the file) for a missing or foreign file.

    >>> load_lifter("no/such.safetensors")
    Traceback (most recent call last):
    ...
    prior.weights.WeightsError: no/such.safetensors: no such weights file
    """
    path = Path(path) if path is not None else BUNDLED_LIFTER
    hint = "train one with train-lifter" if path == BUNDLED_LIFTER else None
    return load_net(path, FORMAT, lambda config: LifterNet(LifterConfig(**config)), "lifter", hint, device)
