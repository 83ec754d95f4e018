"""The 3D confidence of a fitted car (paper: c3d = c2d * exp(-alpha_m L_m) * exp(-alpha_b b))."""

from __future__ import annotations

import torch

from prior.render.checks import check_tensor

from fit.objective.losses import box_intersection


MODES = ("full", "silhouette", "protrusion", "none")


def protrusion(rendered_boxes: torch.Tensor, detected_boxes: torch.Tensor) -> torch.Tensor:
    """(B,) fraction of each rendered box's area outside its detected box, both (B, 4) x1 y1 x2 y2.

    >>> protrusion(torch.tensor([[0.0, 0, 4, 2]]), torch.tensor([[0.0, 0, 2, 2]]))
    tensor([0.5000])
    """
    sizes = check_tensor(rendered_boxes, "rendered_boxes", ("B", 4), floating=True)
    check_tensor(detected_boxes, "detected_boxes", ("B", 4), sizes, floating=True)
    area = ((rendered_boxes[:, 2] - rendered_boxes[:, 0]) * (rendered_boxes[:, 3] - rendered_boxes[:, 1])).clamp(
        min=1e-6
    )
    return 1 - box_intersection(rendered_boxes, detected_boxes) / area


def confidence(
    score_2d: torch.Tensor,
    mask_loss: torch.Tensor,
    protruding: torch.Tensor,
    mode: str = "full",
    alpha_m: float = 0.1,
    alpha_b: float = 0.03,
) -> torch.Tensor:
    """(B,) c3d from the 2D score, the final L_m and the protrusion, each (B,).

    mode: ``full`` (both terms), ``silhouette`` (L_m term only), ``protrusion`` (b term only),
    ``none`` (c3d = c2d).
    """
    sizes = check_tensor(score_2d, "score_2d", ("B",), floating=True)
    check_tensor(mask_loss, "mask_loss", ("B",), sizes, floating=True)
    check_tensor(protruding, "protruding", ("B",), sizes, floating=True)
    if mode not in MODES:
        raise ValueError(f"mode must be one of {', '.join(MODES)}, got {mode!r}")
    factor = torch.ones_like(score_2d)
    if mode in ("full", "silhouette"):
        factor = factor * torch.exp(-alpha_m * mask_loss)
    if mode in ("full", "protrusion"):
        factor = factor * torch.exp(-alpha_b * protruding)
    return score_2d * factor
