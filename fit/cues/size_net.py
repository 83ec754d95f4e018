"""The size cue: a small CNN that reads a car's height, width and length from one detection's
mask and depth, with its own uncertainty.

A car seen end-on, as most cars on a road are, shows its length to the render-and-compare fit
only through the depth map, and a fit started at the prior's mean length stays near it: its
lengths follow the truth weakly. This net reads the same crop as the heading cue
(``fit.cues.heading_net.heading_crop``: mask, depth offset in metres, depth valid) plus the crop's
metric scale, which the crop itself has lost:

- ``size_scalars``: (2,) float32, ``log(z / 20 m)`` and ``log(side / 5 m)``, with ``z`` the
  car's median depth (``car_depth``) and ``side`` the crop's side in metres at that depth.
- ``SizeNet`` maps (N, S, S, 3) crops and (N, 2) scalars to (N, 6): the log of each of h, w, l
  over ``MEAN_SIZE`` and the log-variance of each (trained by the Gaussian negative
  log-likelihood, so the variance is the net's own estimate of its error).
- ``SizeNet.estimate`` averages the crop and its mirror (a car and its mirror image have one
  size) into a ``SizeEstimate``.
- ``save_size_net`` / ``load_size_net``: safetensors plus a JSON config (``prior.weights``);
  the bundled net is ``fit/cues/weights/size_cue.safetensors``.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch
from torch import nn

from fit.cues.heading_net import CHANNELS, MARGIN, car_depth, check_crop_net, crop_features, feature_size
from prior.render.checks import check_tensor
from prior.weights import load_net, save_weights

FORMAT = "monodr-size"
BUNDLED_SIZE = Path(__file__).resolve().parent / "weights" / "size_cue.safetensors"
MEAN_SIZE = (1.53, 1.63, 3.88)  # h, w, l metres: the net predicts log(size / MEAN_SIZE)
SCALARS = 2


@dataclass(frozen=True)
class SizeConfig:
    """The net's architecture: ``crop_size`` S and ``width``, as ``fit.cues.heading_net.HeadingConfig``'s."""

    crop_size: int = 64
    width: int = 32

    def __post_init__(self):
        check_crop_net(self.crop_size, self.width)


@dataclass(frozen=True)
class SizeEstimate:
    """dims: (N, 3) float32 h, w, l metres; sigma: (N, 3) float32, the net's standard deviation
    of log(size), i.e. about its relative error."""

    dims: torch.Tensor
    sigma: torch.Tensor


def size_scalars(image_depth: np.ndarray, mask: np.ndarray, box, fx: float) -> np.ndarray:
    """(2,) float32 ``log(z / 20)`` and ``log(side / 5)`` (module docstring) for one detection:
    ``image_depth`` (H, W) metres, <= 0 invalid; ``mask`` (H, W) bool; ``box`` x1 y1 x2 y2
    pixels; ``fx`` the camera's focal length in pixels. A car without valid depth is taken at 1 m.

    >>> depth = np.zeros((40, 80), np.float32); depth[10:30, 20:60] = 20.0
    >>> [round(float(v), 4) for v in size_scalars(depth, depth > 0, (20, 10, 60, 30), 48.0)]  # 48 px at 20 m: 20 m
    [0.0, 1.3863]
    """
    if not (math.isfinite(fx) and fx > 0):
        raise ValueError(f"fx must be a positive focal length in pixels, got {fx!r}")
    z = max(car_depth(image_depth, mask, box), 1.0)
    x1, y1, x2, y2 = (float(v) for v in box)
    side = max(max(x2 - x1, y2 - y1) * MARGIN * z / fx, 0.1)
    return np.array([math.log(z / 20.0), math.log(side / 5.0)], np.float32)


class SizeNet(nn.Module):
    """(N, S, S, 3) crops and (N, 2) ``size_scalars`` -> (N, 6): log(h, w, l / ``MEAN_SIZE``)
    then their log-variances.

    Example:
        >>> net = SizeNet(SizeConfig(crop_size=16, width=2))
        >>> net(torch.zeros(5, 16, 16, 3), torch.zeros(5, 2)).shape
        torch.Size([5, 6])
        >>> net.estimate(torch.zeros(5, 16, 16, 3), torch.zeros(5, 2)).dims.shape
        torch.Size([5, 3])
    """

    def __init__(self, config: SizeConfig = SizeConfig()):
        super().__init__()
        self.config = config
        self.features = crop_features(config.width)
        self.head = nn.Sequential(
            nn.Linear(feature_size(config.crop_size, config.width) + SCALARS, 256),
            nn.ReLU(),
            nn.Dropout(0.2),
            nn.Linear(256, 6),
        )

    def forward(self, crops: torch.Tensor, scalars: torch.Tensor) -> torch.Tensor:
        size = self.config.crop_size
        sizes = check_tensor(crops, "crops", ("N", size, size, CHANNELS), floating=True)
        check_tensor(scalars, "scalars", ("N", SCALARS), sizes, floating=True)
        features = self.features(crops.permute(0, 3, 1, 2)).flatten(1)
        return self.head(torch.cat([features, scalars], dim=1))

    @torch.no_grad()
    def estimate(self, crops: torch.Tensor, scalars: torch.Tensor) -> SizeEstimate:
        """Each car's size and its uncertainty, the mean of the crop's and its mirror's outputs."""
        self.eval()
        if not len(crops):
            empty = torch.zeros(0, 3, device=crops.device)
            return SizeEstimate(empty, empty)
        out = 0.5 * (self(crops, scalars) + self(crops.flip(2), scalars))
        mean = out.new_tensor(MEAN_SIZE)
        return SizeEstimate(torch.exp(out[:, :3]) * mean, torch.exp(0.5 * out[:, 3:]))


def save_size_net(net: SizeNet, path: str | Path, info: dict | None = None) -> Path:
    """Write the net's weights and config atomically (``path`` ends in ``.safetensors``)."""
    return save_weights(net, path, FORMAT, asdict(net.config), info)


def load_size_net(path: str | Path | None = None, device: str | torch.device = "cpu") -> SizeNet:
    """A ``SizeNet`` from a weights file (default: the bundled one), in eval mode on ``device``;
    ``WeightsError`` (one line, naming the file) for a missing or foreign file.

    >>> load_size_net().config.width
    32
    >>> load_size_net("no/such.safetensors")
    Traceback (most recent call last):
    ...
    prior.weights.WeightsError: no/such.safetensors: no such weights file
    """
    path = Path(path) if path is not None else BUNDLED_SIZE
    hint = "train one with train-size" if path == BUNDLED_SIZE else None
    return load_net(path, FORMAT, lambda config: SizeNet(SizeConfig(**config)), "size-net", hint, device)
