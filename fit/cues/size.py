"""Starting each car's length at the size cue's estimate (``fit.cues.size_net``), before the fit.

Started at the prior's mean size, a car whose length has weak evidence (a car seen end-on shows
it only through the depth map) keeps a length near the mean: Adam moves it little, so fitted
lengths cluster there and follow the truth weakly. The size cue reads the length from the car's
mask and depth directly; starting the length there lets the fit begin near the right length and
still move it where the silhouette and depth disagree. Height and width keep the mean start:
the fit's own heights are far better than the cue's and its widths about as good.

Each car's record gets ``size_cue``: the cue's (h, w, l) metres and ``size_cue_sigma``, its
relative uncertainty of each.
"""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path

import numpy as np
import torch

from fit.cues.size_net import BUNDLED_SIZE, SizeEstimate, SizeNet, load_size_net, size_scalars

from fit.cues.heading import cue_crops, setting_weights
from fit.evidence.inputs import FrameInputs

STARTED = (2,)  # the columns of (h, w, l) started at the cue's estimate


def size_weights(setting: str) -> Path | None:
    """The weights file a ``size_cue`` setting names (``fit.cues.heading.setting_weights``)."""
    return setting_weights(setting, BUNDLED_SIZE)


@lru_cache(maxsize=4)
def size_net(setting: str, device: str) -> SizeNet | None:
    """The net of a ``size_cue`` setting (None for ``none``), loaded once a process and device;
    ``prior.weights.WeightsError`` for a missing or foreign file."""
    path = size_weights(setting)
    return None if path is None else load_size_net(path, device)


def cue_sizes(inputs: FrameInputs, detections: list[int], net: SizeNet) -> SizeEstimate:
    """The cue's ``SizeEstimate`` (N cars, on the net's device) of each listed detection of the frame."""
    device = next(net.parameters()).device
    crops = cue_crops(inputs, detections, net.config.crop_size).to(device)
    fx = float(inputs.calib.P2[0, 0])
    scalars = [
        size_scalars(inputs.depth, inputs.detections.masks[d], inputs.detections.boxes[d], fx) for d in detections
    ]
    scalars = torch.from_numpy(np.stack(scalars)) if scalars else torch.zeros(0, 2)
    return net.estimate(crops, scalars.to(device))


def start_dims(estimate: SizeEstimate | None, count: int, cut: np.ndarray | None = None) -> np.ndarray:
    """(count, 3) float64 h, w, l metres to start the cars at: the cue's for the ``STARTED``
    columns, NaN (the prior's mean) elsewhere and everywhere without an estimate. ``cut``:
    (count,) bool, the cars the image cuts, which start at the mean too: a cut crop shows part
    of the length the cue would read.

    >>> estimate = SizeEstimate(torch.tensor([[1.4, 1.7, 4.5], [1.5, 1.6, 3.1]]), torch.full((2, 3), 0.1))
    >>> start_dims(estimate, 2, np.array([False, True])).tolist()
    [[nan, nan, 4.5], [nan, nan, nan]]
    """
    out = np.full((count, 3), np.nan)
    if estimate is not None:
        if estimate.dims.shape != (count, 3):
            raise ValueError(f"estimate must hold ({count}, 3) sizes, got {tuple(estimate.dims.shape)}")
        columns = list(STARTED)
        out[:, columns] = estimate.dims.cpu().double().numpy()[:, columns]
    if cut is not None:
        if np.shape(cut) != (count,):
            raise ValueError(f"cut must be ({count},) bool, got shape {np.shape(cut)}")
        out[np.asarray(cut, bool)] = np.nan
    return out
