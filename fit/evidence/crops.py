"""The cars' observed crops: each detection box grown by a margin and resampled to one size.

Every car is rendered straight into its crop through ``crop_intrinsics`` (the box edges are the
crop's outer pixel edges), the grown box cut at the image's edges, so that every crop pixel is
observed (a car the image cuts is compared only where it is in view); the observed image,
foreground and depth are resampled from the full frame the same way: bilinear for colour and
the foreground, nearest for depth so that invalid pixels stay invalid.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from prior import crop_intrinsics

from fit.config import FitConfig
from fit.evidence.inputs import FrameInputs


@dataclass(frozen=True)
class Crops:
    """What each of B cars' crops observes; float32, channels-last, on the fit's device.

    boxes: (B, 4) the detection boxes x1 y1 x2 y2, full-image pixels (not grown).
    K: (B, 3, 3) each crop's intrinsics: the camera's, moved and scaled to the grown box.
    rgb: (B, Hc, Wc, 3) the image in [0, 1] (every crop lies inside the image).
    foreground: (B, Hc, Wc) the union of every detection mask of the frame, in [0, 1], and
        what else hides each car (``make_crops``' ``occluders``).
    depth: (B, Hc, Wc) metres, 0 where the map has no valid depth.
    """

    boxes: torch.Tensor
    K: torch.Tensor
    rgb: torch.Tensor
    foreground: torch.Tensor
    depth: torch.Tensor

    @property
    def size(self) -> tuple[int, int]:
        return int(self.rgb.shape[1]), int(self.rgb.shape[2])

    def select(self, index: torch.Tensor) -> "Crops":
        """The crops of the cars ``index`` ((R,) int64 positions among the B) in that order."""
        return Crops(*(t.index_select(0, index) for t in (self.boxes, self.K, self.rgb, self.foreground, self.depth)))


def crop_boxes(boxes: torch.Tensor, margin: float) -> torch.Tensor:
    """Detection boxes (B, 4) grown by ``margin`` times their size on every side."""
    size = boxes[:, 2:] - boxes[:, :2]
    return torch.cat([boxes[:, :2] - margin * size, boxes[:, 2:] + margin * size], dim=1)


def sample_crops(image: torch.Tensor, boxes: torch.Tensor, size: tuple[int, int], mode: str) -> torch.Tensor:
    """Resample ``image (H, W, C)`` inside each of ``boxes (B, 4)`` to (B, Hc, Wc, C); beyond the
    image its edge pixels repeat (``make_crops``' boxes stop at the image's outer pixel edges,
    so that is only the half pixel that bilinear sampling reaches past the last pixel centre).

    Crop pixel (i, j) samples image point u = x1 + (j + 0.5) (x2 - x1) / Wc (the geometry of
    ``crop_intrinsics``: the box edges are the crop's outer pixel edges).
    """
    height, width, channels = image.shape
    crop_h, crop_w = size
    j = (torch.arange(crop_w, dtype=boxes.dtype, device=boxes.device) + 0.5) / crop_w
    i = (torch.arange(crop_h, dtype=boxes.dtype, device=boxes.device) + 0.5) / crop_h
    u = boxes[:, 0:1] + j[None] * (boxes[:, 2:3] - boxes[:, 0:1])  # (B, Wc)
    v = boxes[:, 1:2] + i[None] * (boxes[:, 3:4] - boxes[:, 1:2])  # (B, Hc)
    grid_x = (u + 0.5) / width * 2 - 1
    grid_y = (v + 0.5) / height * 2 - 1
    grid = torch.stack([grid_x[:, None, :].expand(-1, crop_h, -1), grid_y[:, :, None].expand(-1, -1, crop_w)], dim=-1)
    source = image.permute(2, 0, 1)[None].expand(boxes.shape[0], -1, -1, -1)
    out = torch.nn.functional.grid_sample(source, grid, mode=mode, padding_mode="border", align_corners=False)
    return out.permute(0, 2, 3, 1)


def make_crops(
    inputs: FrameInputs,
    keep: np.ndarray,
    config: FitConfig,
    device: torch.device,
    scale: float = 1.0,
    occluders: np.ndarray | None = None,
) -> Crops:
    """The cars' observed crops at ``crop_size`` times ``scale`` (the same boxes at any scale).
    ``occluders``: (N, H, W) bool, what hides each car without a detection of its own
    (``fit.evidence.occluders``), added to that car's foreground; None: nothing."""
    detections = inputs.detections
    boxes = torch.tensor(detections.boxes[keep], dtype=torch.float32, device=device)
    # The grown box stops at the image's outer pixel edges: beyond them nothing is observed, so
    # a render there (a car the image cuts, or one near its edge) is neither compared nor charged.
    height, width = inputs.image.shape[:2]
    grown = crop_boxes(boxes, config.crop_margin)
    grown = torch.stack(
        [
            grown[:, 0].clamp(min=-0.5),
            grown[:, 1].clamp(min=-0.5),
            grown[:, 2].clamp(max=width - 0.5),
            grown[:, 3].clamp(max=height - 0.5),
        ],
        dim=1,
    )
    K = torch.tensor(inputs.calib.P2[:, :3], dtype=torch.float32, device=device).expand(len(keep), 3, 3)
    size = tuple(max(8, int(round(v * scale))) for v in config.crop_size)
    union = detections.masks.any(axis=0).astype(np.float32)
    foreground = sample_crops(torch.from_numpy(union)[..., None].to(device), grown, size, "bilinear")[..., 0]
    if occluders is not None:
        if occluders.shape != (len(keep), *union.shape):
            expected = (len(keep), *union.shape)
            raise ValueError(f"occluders must be {expected}, one (H, W) a kept car, got {occluders.shape}")
        for n in np.flatnonzero(occluders.any(axis=(1, 2))):
            hidden = torch.from_numpy((occluders[n] | (union > 0)).astype(np.float32))[..., None].to(device)
            foreground[n] = sample_crops(hidden, grown[n : n + 1], size, "bilinear")[0, ..., 0]
    image = torch.from_numpy(inputs.image).to(device)
    return Crops(
        boxes=boxes,
        K=crop_intrinsics(K.contiguous(), grown, size),
        rgb=sample_crops(image, grown, size, "bilinear"),
        foreground=foreground,
        depth=sample_crops(torch.from_numpy(inputs.depth)[..., None].to(device), grown, size, "nearest")[..., 0],
    )
