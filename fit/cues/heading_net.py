"""The heading cue: a small CNN that tells a car's front from its back in one detection's mask
and depth, as a distribution over the allocentric angle alpha.

The render-and-compare fit cannot always tell a car from the same car turned round: the shape
latent absorbs much of a reversed car, so the converged loss of the turned car is often as low
(``benchmarks/bench_heading_evidence.py`` measures how often). This net is trained (``train-heading``) on
synth-kitti frames of procedural cars to read the front / back asymmetry directly: the bonnet
is longer and lower than the boot, the windscreen leans more than the rear window. It sees only
geometry (the detection's mask and the depth map around it, no colours), so it does not learn
the procedural cars' paint or lamps, which other cars do not share.

- ``heading_crop`` cuts one detection's input, (S, S, 3) float32 channels-last: the mask, the
  depth less the car's median depth in units of ``DEPTH_SPAN`` metres (clipped to +-1.5), and
  the depth's validity. Cuts are square around the detection box, ``MARGIN`` times its larger
  side, so the car's proportions survive.
- ``HeadingNet`` maps (N, S, S, 3) crops to (N, K) logits over K equal bins of alpha, whose
  centres ``bin_centres(K)`` gives.
- ``turn_probability`` turns those into the chance that the car faces more than 90 degrees
  away from a fitted alpha; ``mirror_alpha`` says which alpha a left-right mirrored crop shows.
- ``save_heading_net`` / ``load_heading_net``: safetensors plus a JSON config, as the decoder's
  weights (``prior.weights``); the bundled net is ``fit/cues/weights/heading_cue.safetensors``.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch
from torch import nn

from prior.render.checks import check_tensor
from prior.weights import load_net, save_weights

FORMAT = "monodr-heading"
BUNDLED_HEADING = Path(__file__).resolve().parent / "weights" / "heading_cue.safetensors"
MARGIN = 1.2
DEPTH_SPAN = 2.0  # metres a unit of the depth channel
CHANNELS = 3  # mask, depth offset, depth valid


@dataclass(frozen=True)
class HeadingConfig:
    """The net's architecture: ``crop_size`` S, ``bins`` K, ``width`` the first stage's channels
    (the stages have width, 2 width, 4 width, 4 width; each halves the crop)."""

    crop_size: int = 64
    bins: int = 24
    width: int = 32

    def __post_init__(self):
        check_crop_net(self.crop_size, self.width)
        if not (isinstance(self.bins, int) and self.bins >= 4 and self.bins % 2 == 0):
            raise ValueError(f"bins must be an even int >= 4, got {self.bins!r}")


def check_crop_net(crop_size, width) -> None:
    """``ValueError`` unless ``crop_size`` is a multiple of 16 (``crop_features`` halves it four
    times), at least 16, and ``width`` a positive int: the checks of both crop cues' configs."""
    if not (isinstance(crop_size, int) and crop_size >= 16 and crop_size % 16 == 0):
        raise ValueError(f"crop_size must be a multiple of 16, at least 16, got {crop_size!r}")
    if not (isinstance(width, int) and width >= 1):
        raise ValueError(f"width must be a positive int, got {width!r}")


def heading_crop(image_depth: np.ndarray, mask: np.ndarray, box, size: int = 64, window: bool = False) -> np.ndarray:
    """One detection's input to the net: (size, size, 3) float32, channels mask, depth offset,
    depth valid (module docstring). ``image_depth``: (H, W) float metres, <= 0 invalid;
    ``mask``: (H, W) bool, this detection's; ``box``: x1 y1 x2 y2 pixels.

    The depth offset is taken from the median valid depth inside the mask (inside the box when
    the mask holds fewer than 5 valid pixels; 0 when the box holds none either). ``window``:
    read only the image window the crop covers (``crop_window``; faster, and equal to the
    whole-image crop up to the interpolation's rounding); the fit reads the whole image.

    >>> depth = np.zeros((40, 80), np.float32); depth[10:30, 20:60] = 12.0
    >>> mask = depth > 0
    >>> crop = heading_crop(depth, mask, (20, 10, 60, 30), size=16)
    >>> crop.shape, float(crop[8, 8, 0]), float(crop[8, 8, 1]), float(crop[0, 8, 2])
    ((16, 16, 3), 1.0, 0.0, 0.0)
    """
    import cv2

    depth = np.asarray(image_depth, dtype=np.float32)
    if depth.ndim != 2:
        raise ValueError(f"image_depth must be (H, W), got {depth.shape}")
    mask = np.asarray(mask)
    if mask.shape != depth.shape or mask.dtype != bool:
        raise ValueError(f"mask must be (H, W) bool like image_depth {depth.shape}, got {mask.shape} {mask.dtype}")
    x1, y1, x2, y2 = (float(v) for v in box)
    if not (all(math.isfinite(v) for v in (x1, y1, x2, y2)) and x2 > x1 and y2 > y1):
        raise ValueError(f"box must be finite x1 y1 x2 y2 with x2 > x1 and y2 > y1, got {tuple(box)}")
    median = car_depth(depth, mask, box)
    origin = (0, 0)
    if window:
        rows, cols = crop_window(box, depth.shape)
        depth, mask, origin = depth[rows, cols], mask[rows, cols], (cols.start, rows.start)
    valid = depth > 0
    offset = np.where(valid, np.clip((depth - median) / DEPTH_SPAN, -1.5, 1.5), 0.0).astype(np.float32)
    warp = square_warp(box, size, origin)
    channels = [
        cv2.warpAffine(mask.astype(np.float32), warp, (size, size), flags=cv2.INTER_LINEAR),
        cv2.warpAffine(offset, warp, (size, size), flags=cv2.INTER_NEAREST),
        cv2.warpAffine(valid.astype(np.float32), warp, (size, size), flags=cv2.INTER_NEAREST),
    ]
    return np.stack(channels, axis=-1)


def square_warp(box, size: int, origin: tuple[int, int] = (0, 0)) -> np.ndarray:
    """(2, 3) float32 the affine map (``cv2.warpAffine``'s) from image pixels to a (size, size)
    square crop centred on ``box`` (x1 y1 x2 y2), ``MARGIN`` times its larger side: the crop
    geometry of both crop cues and of the lifter (``fit.lifter.net``). ``origin``: (x, y) of the
    image pixel that is pixel (0, 0) of the array warped (a ``crop_window``'s corner).

    >>> square_warp((10, 0, 30, 10), 24).tolist()
    [[1.0, 0.0, -8.0], [0.0, 1.0, 7.0]]
    """
    x1, y1, x2, y2 = (float(v) for v in box)
    scale = size / (max(x2 - x1, y2 - y1) * MARGIN)
    cx, cy = (x1 + x2) / 2 - origin[0], (y1 + y2) / 2 - origin[1]
    return np.array([[scale, 0, size / 2 - scale * cx], [0, scale, size / 2 - scale * cy]], np.float32)


def crop_window(box, image_size: tuple[int, int]) -> tuple[slice, slice]:
    """The rows and columns of an (H, W) image that ``square_warp``'s crop of ``box`` reads (two
    pixels of slack for the interpolation), clipped to the image.

    >>> crop_window((10, 0, 30, 10), (100, 200))
    (slice(0, 20, None), slice(6, 35, None))
    """
    x1, y1, x2, y2 = (float(v) for v in box)
    half = max(x2 - x1, y2 - y1) * MARGIN / 2 + 2
    height, width = image_size
    rows = slice(min(max(int((y1 + y2) / 2 - half), 0), height), min(max(int((y1 + y2) / 2 + half) + 1, 0), height))
    cols = slice(min(max(int((x1 + x2) / 2 - half), 0), width), min(max(int((x1 + x2) / 2 + half) + 1, 0), width))
    return rows, cols


def car_depth(image_depth: np.ndarray, mask: np.ndarray, box) -> float:
    """The median valid depth (> 0) inside ``mask``, metres; inside ``box`` (x1 y1 x2 y2) when
    the mask holds fewer than 5 valid pixels; 0 when the box holds none either.

    >>> depth = np.zeros((20, 20), np.float32); depth[5:10, 5:10] = 8.0
    >>> car_depth(depth, depth > 0, (0, 0, 19, 19)), car_depth(depth, np.zeros((20, 20), bool), (0, 0, 19, 19))
    (8.0, 8.0)
    """
    depth = np.asarray(image_depth)
    x1, y1, x2, y2 = (float(v) for v in box)
    valid = depth > 0
    inside = mask & valid
    if inside.sum() < 5:
        rows = slice(max(int(y1), 0), max(int(y2) + 1, 0))
        cols = slice(max(int(x1), 0), max(int(x2) + 1, 0))
        values = depth[rows, cols][valid[rows, cols]]
    else:
        values = depth[inside]
    return float(np.median(values)) if values.size else 0.0


def bin_centres(bins: int) -> torch.Tensor:
    """(K,) float32 centres of K equal bins covering (-pi, pi], radians.

    >>> bin_centres(4)
    tensor([-2.3562, -0.7854,  0.7854,  2.3562])
    """
    return torch.arange(bins, dtype=torch.float32) * (2 * math.pi / bins) - math.pi + math.pi / bins


def mirror_alpha(alpha: torch.Tensor) -> torch.Tensor:
    """The alpha a left-right mirrored crop shows (mirroring x turns ry into pi - ry and the
    ray's angle into its negative), wrapped to [-pi, pi).

    >>> mirror_alpha(torch.tensor([0.0, math.pi / 2]))
    tensor([-3.1416,  1.5708])
    """
    return torch.remainder(2 * math.pi - alpha, 2 * math.pi) - math.pi


def turn_probability(probabilities: torch.Tensor, alpha: torch.Tensor) -> torch.Tensor:
    """(N,) the probability mass of bins more than 90 degrees from each car's ``alpha``:
    the chance that the car faces the other way. probabilities: (N, K) rows summing to 1 over
    ``bin_centres(K)``; alpha: (N,) radians.

    >>> p = torch.tensor([[0.7, 0.1, 0.1, 0.1]])
    >>> turn_probability(p, torch.tensor([-2.3562])), turn_probability(p, torch.tensor([0.7854]))
    (tensor([0.2000]), tensor([0.8000]))
    """
    sizes = check_tensor(probabilities, "probabilities", ("N", "K"), floating=True)
    check_tensor(alpha, "alpha", ("N",), sizes, floating=True)
    centres = bin_centres(sizes["K"]).to(probabilities)
    away = torch.cos(centres[None] - alpha[:, None].to(probabilities)) < 0
    return (probabilities * away).sum(dim=1)


def crop_features(width: int, channels: int = CHANNELS) -> nn.Sequential:
    """The convolution stages that read a ``heading_crop`` (channels first): four stages of
    width, 2 width, 4 width and 4 width channels, each two 3x3 convolutions with batch norm and
    ReLU, the second of stride 2; an (N, channels, S, S) input gives (N, 4 width, S / 16, S / 16).
    The heading cue, the size cue (``fit.cues.size_net``) and the lifter (``fit.lifter.net``) share it."""
    layers = []
    for out in (width, 2 * width, 4 * width, 4 * width):
        layers += [
            nn.Conv2d(channels, out, 3, padding=1),
            nn.BatchNorm2d(out),
            nn.ReLU(),
            nn.Conv2d(out, out, 3, padding=1, stride=2),
            nn.BatchNorm2d(out),
            nn.ReLU(),
        ]
        channels = out
    return nn.Sequential(*layers)


def feature_size(crop_size: int, width: int) -> int:
    """The length of ``crop_features(width)``'s output for one crop of side ``crop_size``, flattened."""
    return 4 * width * (crop_size // 16) ** 2


class HeadingNet(nn.Module):
    """(N, S, S, 3) crops (``heading_crop``) -> (N, K) logits over ``bin_centres(K)``.

    Example:
        >>> net = HeadingNet(HeadingConfig(crop_size=16, bins=4, width=2))
        >>> net(torch.zeros(5, 16, 16, 3)).shape
        torch.Size([5, 4])
    """

    def __init__(self, config: HeadingConfig = HeadingConfig()):
        super().__init__()
        self.config = config
        self.features = crop_features(config.width)
        self.head = nn.Sequential(
            nn.Flatten(),
            nn.Linear(feature_size(config.crop_size, config.width), 256),
            nn.ReLU(),
            nn.Dropout(0.3),
            nn.Linear(256, config.bins),
        )

    def forward(self, crops: torch.Tensor) -> torch.Tensor:
        size = self.config.crop_size
        check_tensor(crops, "crops", ("N", size, size, CHANNELS), floating=True)
        return self.head(self.features(crops.permute(0, 3, 1, 2)))

    @torch.no_grad()
    def turn_probability(self, crops: torch.Tensor, alpha: torch.Tensor, mirrored: bool = True) -> torch.Tensor:
        """(N,) chance that each car faces more than 90 degrees from ``alpha`` (N,), the mean of
        the crop's and its mirror's answers (the mirror is a second look at no training cost);
        ``mirrored=False``: the crop's answer alone, at half the cost."""
        self.eval()
        if not len(crops):
            return torch.zeros(0, device=crops.device)
        straight = turn_probability(torch.softmax(self(crops), dim=1), alpha)
        if not mirrored:
            return straight
        mirrored = turn_probability(torch.softmax(self(crops.flip(2)), dim=1), mirror_alpha(alpha))
        return 0.5 * (straight + mirrored)


def save_heading_net(net: HeadingNet, path: str | Path, info: dict | None = None) -> Path:
    """Write the net's weights and config atomically (``path`` ends in ``.safetensors``)."""
    return save_weights(net, path, FORMAT, asdict(net.config), info)


def load_heading_net(path: str | Path | None = None, device: str | torch.device = "cpu") -> HeadingNet:
    """A ``HeadingNet`` from a weights file (default: the bundled one), in eval mode on
    ``device``; ``WeightsError`` (one line, naming the file) for a missing or foreign file.

    >>> load_heading_net().config.bins
    24
    >>> load_heading_net("no/such.safetensors")
    Traceback (most recent call last):
    ...
    prior.weights.WeightsError: no/such.safetensors: no such weights file
    """
    path = Path(path) if path is not None else BUNDLED_HEADING
    hint = "train one with train-heading" if path == BUNDLED_HEADING else None
    return load_net(path, FORMAT, lambda config: HeadingNet(HeadingConfig(**config)), "heading-net", hint, device)
