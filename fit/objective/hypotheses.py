"""Rotation hypotheses tried on the fit's scoring steps, and the scorers that pick one
(docs/method.md, "Rotation hypotheses").

Hypotheses of the allocentric angle h: ``h``, ``h+15`` and ``h-15`` degrees, ``-h`` (the mirror
view), ``random`` (uniform in (-pi, pi]) and ``h+180`` (the front / back turn; the defaults try
all six, the paper the first five).

Scorers compare a hypothesis's render with the observed crop (all hypotheses of a car share
one crop, so they are compared on equal box areas). Lower is better:
- ``loss``: the fitting loss itself (weighted L_p + L_b + L_m + L_d + L_dim); free, since the
  hypothesis renders give every term.
- ``image``: only the terms that compare the render with the image (weighted L_p + L_m + L_b):
  the size, ground and depth terms barely differ between a car and the same car turned round,
  and the depth map's noise in L_d drowns what the image terms tell;
- ``ssim``: 1 - SSIM (scikit-image) between the render over black and the observed crop
  masked by the foreground.
LPIPS needs backbone weights that cannot be downloaded here, so it is not offered.
"""

from __future__ import annotations

import math
from typing import Sequence

import numpy as np
import torch

from prior.render.checks import check_tensor

from fit.parameters import wrap_angle

_OFFSETS = {"h": 0.0, "h+15": math.radians(15), "h-15": -math.radians(15), "h+180": math.pi}


def hypothesis_angles(alpha: torch.Tensor, names: Sequence[str], draws: torch.Tensor) -> torch.Tensor:
    """(B,) current angles -> (B, len(names)) hypotheses, column j from ``names[j]``, wrapped to
    (-pi, pi]. ``draws``: (B,) uniform [0, 1) numbers, from which ``random`` takes its angles.

    >>> hypothesis_angles(torch.tensor([0.5]), ["h", "-h", "random"], torch.tensor([0.75]))
    tensor([[ 0.5000, -0.5000,  1.5708]])
    """
    sizes = check_tensor(alpha, "alpha", ("B",), floating=True)
    check_tensor(draws, "draws", ("B",), sizes, floating=True)
    columns = []
    for name in names:
        if name in _OFFSETS:
            columns.append(alpha + _OFFSETS[name])
        elif name == "-h":
            columns.append(-alpha)
        elif name == "random":
            columns.append((draws.to(alpha) * 2 - 1) * math.pi)
        else:
            raise ValueError(f"unknown hypothesis {name!r}")
    return wrap_angle(torch.stack(columns, dim=1))


def heading_margin(scores: torch.Tensor, angles: torch.Tensor, best: torch.Tensor) -> torch.Tensor:
    """How clearly each car's evidence tells its front from its back: the lowest score among the
    hypotheses turned more than 90 degrees from the winner, less the winner's score; +inf where
    no hypothesis is turned that far. ``scores``, ``angles``: (B, K) one scoring step's scores
    and angles (radians); ``best``: (B,) int64 the winners. Returns (B,) >= 0.

    A small margin flags a car whose heading the fit could as well have turned round (seen
    end-on, the silhouette and the depth of a car and of the car reversed nearly agree).

    >>> scores = torch.tensor([[0.2, 0.3, 0.25], [0.5, 0.4, 0.9]])
    >>> angles = torch.tensor([[0.1, 0.2, 0.1 + math.pi], [0.0, 0.3, 2.0]])
    >>> heading_margin(scores, angles, scores.argmin(1))
    tensor([0.0500, 0.5000])
    """
    sizes = check_tensor(scores, "scores", ("B", "K"), floating=True)
    check_tensor(angles, "angles", ("B", "K"), sizes, floating=True)
    check_tensor(best, "best", ("B",), sizes, floating=False)
    rows = torch.arange(sizes["B"], device=scores.device)
    turned = wrap_angle(angles - angles[rows, best][:, None]).abs() > math.pi / 2
    rival = torch.where(turned, scores, torch.full_like(scores, math.inf)).amin(dim=1)
    return rival - scores[rows, best]


def choose_turned(
    scores: torch.Tensor, turn_scores: torch.Tensor, angles: torch.Tensor, alpha: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """Pick each car's hypothesis in two decisions: first its side (facing as now, or turned more
    than 90 degrees from its angle ``alpha``) by the lowest ``turn_scores`` on each side, then the
    lowest ``scores`` on that side (``turn_scorer: image``: the side by the image terms alone).
    scores, turn_scores, angles: (B, K); alpha: (B,). Returns (best (B,) int64, margin (B,)
    >= 0: the other side's lowest turn score less the chosen side's; +inf with one side only).

    >>> angles = torch.tensor([[0.0, 0.2, math.pi]])
    >>> choose_turned(torch.tensor([[0.3, 0.2, 0.1]]), torch.tensor([[0.3, 0.25, 0.4]]), angles, torch.tensor([0.0]))
    (tensor([1]), tensor([0.1500]))
    """
    sizes = check_tensor(scores, "scores", ("B", "K"), floating=True)
    check_tensor(turn_scores, "turn_scores", ("B", "K"), sizes, floating=True)
    check_tensor(angles, "angles", ("B", "K"), sizes, floating=True)
    check_tensor(alpha, "alpha", ("B",), sizes, floating=True)
    turned = wrap_angle(angles - alpha[:, None]).abs() > math.pi / 2
    inf = torch.full_like(turn_scores, math.inf)
    best_now = torch.where(turned, inf, turn_scores).amin(dim=1)
    best_turned = torch.where(turned, turn_scores, inf).amin(dim=1)
    turn = best_turned < best_now
    side = turned == turn[:, None]
    best = torch.where(side, scores, torch.full_like(scores, math.inf)).argmin(dim=1)
    return best, torch.where(turn, best_now - best_turned, best_turned - best_now)


def ssim_scores(rendered_rgb: torch.Tensor, observed_rgb: torch.Tensor, foreground: torch.Tensor) -> torch.Tensor:
    """(N,) 1 - SSIM of each render (N, H, W, 3) against the observed crop masked by the foreground."""
    from skimage.metrics import structural_similarity

    sizes = check_tensor(rendered_rgb, "rendered_rgb", ("N", "H", "W", 3), floating=True)
    check_tensor(observed_rgb, "observed_rgb", ("N", "H", "W", 3), sizes, floating=True)
    masked = (observed_rgb * foreground[..., None]).detach().cpu().numpy().astype(np.float64)
    rendered = rendered_rgb.detach().cpu().numpy().astype(np.float64)
    window = min(7, sizes["H"] - (1 - sizes["H"] % 2), sizes["W"] - (1 - sizes["W"] % 2))
    values = [
        structural_similarity(r, m, channel_axis=2, data_range=1.0, win_size=window) for r, m in zip(rendered, masked)
    ]
    return 1 - torch.tensor(values, dtype=rendered_rgb.dtype, device=rendered_rgb.device)
