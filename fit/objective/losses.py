"""The fitting losses (paper section "Loss Functions"): pure functions of renders and crops.

Each returns a (B,) float tensor, one value per car, so that hypotheses can be scored and cars
weighted independently. Buffers are channels-last crops of one size (H, W). ``TERMS`` names
every term of the fitting loss once: the fitter computes, weighs, records and configures the
terms from it.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import torch

from prior.losses import soft_iou
from prior.render.checks import check_tensor

from fit.objective.hull import HullPoints, hull_loss


def mask_loss(alpha: torch.Tensor, foreground: torch.Tensor) -> torch.Tensor:
    """L_m = 1 - soft IoU of the rendered silhouette ``alpha (B, H, W)`` and ``foreground (B, H, W)``.

    The foreground is the union of every detection mask of the frame, so an occluding car does
    not count against the occluded one.
    """
    sizes = check_tensor(alpha, "alpha", ("B", "H", "W"), floating=True)
    check_tensor(foreground, "foreground", ("B", "H", "W"), sizes, floating=True)
    return 1 - soft_iou(alpha, foreground)


def box_area(boxes: torch.Tensor) -> torch.Tensor:
    """(B,) areas of boxes (B, 4) x1 y1 x2 y2 (0 for inverted boxes)."""
    return (boxes[:, 2] - boxes[:, 0]).clamp(min=0) * (boxes[:, 3] - boxes[:, 1]).clamp(min=0)


def box_intersection(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """(B,) overlap areas of boxes ``a, b (B, 4)`` x1 y1 x2 y2."""
    inter_w = (torch.minimum(a[:, 2], b[:, 2]) - torch.maximum(a[:, 0], b[:, 0])).clamp(min=0)
    inter_h = (torch.minimum(a[:, 3], b[:, 3]) - torch.maximum(a[:, 1], b[:, 1])).clamp(min=0)
    return inter_w * inter_h


def box_iou(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """IoU of axis-aligned boxes ``a, b (B, 4)`` x1 y1 x2 y2 -> (B,)."""
    inter = box_intersection(a, b)
    return inter / (box_area(a) + box_area(b) - inter).clamp(min=1e-6)


def box_loss(rendered_boxes: torch.Tensor, detected_boxes: torch.Tensor, margin: float) -> torch.Tensor:
    """L_b = max(1 - IoU - margin, 0) of the projected-mesh box and the detection box, (B, 4) each."""
    sizes = check_tensor(rendered_boxes, "rendered_boxes", ("B", 4), floating=True)
    check_tensor(detected_boxes, "detected_boxes", ("B", 4), sizes, floating=True)
    return (1 - box_iou(rendered_boxes, detected_boxes) - margin).clamp(min=0)


def depth_loss(
    rendered_depth: torch.Tensor,
    observed_depth: torch.Tensor,
    foreground: torch.Tensor,
    coverage: torch.Tensor,
    centred: bool = False,
    tilt_share: torch.Tensor | None = None,
) -> torch.Tensor:
    """L_d: mean |rendered - observed| depth (metres) over pixels that are foreground, covered by
    the render and valid in the depth map (observed > 0). The mask carries no gradient; a car
    with no such pixel contributes 0.

    ``tilt_share``: (B,) in [0, 1], the share of the residual's left-right tilt across each car
    (its least-squares slope over the compared pixels' columns; its mean, the offset, is kept)
    that costs nothing. A car seen end-on turns by showing its side, and the map's depth across
    it says how far; a map whose error changes across the car says so too, and turns it wrongly.
    The fitter sets the share from how much the map's error changes along the road under the
    car (``FitConfig.depth_tilt_spread``).

    ``centred``: compare each car's surface shape only: the rendered and the observed depth each
    less its own median over those pixels. A depth map that is off by
    any constant at a car then costs nothing, and the car's distance is left to its ground
    contact, silhouette and box (a monocular map's error is mostly such a per-car offset).

    rendered_depth, observed_depth, foreground, coverage: (B, H, W) float.

    Example:
        >>> rendered = torch.tensor([[[10.0, 11.0], [12.0, 0.0]]])
        >>> observed = rendered + 3.0 * (rendered > 0)
        >>> ones = torch.ones(1, 2, 2)
        >>> depth_loss(rendered, observed, ones, (rendered > 0).float())
        tensor([3.])
        >>> depth_loss(rendered, observed, ones, (rendered > 0).float(), centred=True)
        tensor([0.])
        >>> tilted = torch.full((1, 2, 2), 10.0) + torch.tensor([-0.5, 0.5])  # 1 m deeper on the right
        >>> plain = torch.full((1, 2, 2), 10.0)
        >>> depth_loss(plain, tilted, ones, ones), depth_loss(plain, tilted, ones, ones, tilt_share=torch.tensor([0.5]))
        (tensor([0.5000]), tensor([0.2500]))
    """
    sizes = check_tensor(rendered_depth, "rendered_depth", ("B", "H", "W"), floating=True)
    for value, name in ((observed_depth, "observed_depth"), (foreground, "foreground"), (coverage, "coverage")):
        check_tensor(value, name, ("B", "H", "W"), sizes, floating=True)
    if tilt_share is not None:
        check_tensor(tilt_share, "tilt_share", ("B",), sizes, floating=True)
        if not ((tilt_share >= 0) & (tilt_share <= 1)).all():
            raise ValueError(f"tilt_share must lie in [0, 1], got {tilt_share.tolist()}")
    mask = ((foreground > 0.5) & (coverage > 0.5) & (observed_depth > 0)).to(rendered_depth.dtype).detach()
    count = mask.sum(dim=(1, 2)).clamp(min=1)
    if centred:
        # Each side less its own median over the compared pixels (the same statistic on both, so
        # a constant offset cancels exactly); the median also ignores bleeding edges.
        def centre(depth: torch.Tensor) -> torch.Tensor:
            masked = torch.where(mask > 0, depth, torch.full_like(depth, float("nan")))
            return masked.flatten(1).nanmedian(dim=1).values.nan_to_num(0.0)[:, None, None]

        rendered_depth = rendered_depth - centre(rendered_depth)
        observed_depth = observed_depth - centre(observed_depth)
    residual = (rendered_depth - observed_depth) * mask
    if tilt_share is not None:
        columns = torch.arange(mask.shape[2], dtype=mask.dtype, device=mask.device)[None, None, :]
        across = (columns - (mask * columns).sum(dim=(1, 2), keepdim=True) / count[:, None, None]) * mask
        slope = (residual * across).sum(dim=(1, 2), keepdim=True) / (across**2).sum(dim=(1, 2), keepdim=True).clamp(
            min=1e-6
        )
        residual = residual - tilt_share[:, None, None] * slope * across
    return residual.abs().sum(dim=(1, 2)) / count


def pixel_loss(rendered_rgb: torch.Tensor, alpha: torch.Tensor, observed_rgb: torch.Tensor) -> torch.Tensor:
    """L_p: mean L1 colour difference over the crop after compositing the render over the
    observed crop. Background pixels therefore cost nothing, and the silhouette's alpha gets a
    gradient towards where the render's colours match the image.

    rendered_rgb: (B, H, W, 3) colour premultiplied by ``alpha`` (``render_mesh`` over black);
    alpha: (B, H, W); observed_rgb: (B, H, W, 3).
    """
    sizes = check_tensor(rendered_rgb, "rendered_rgb", ("B", "H", "W", 3), floating=True)
    check_tensor(alpha, "alpha", ("B", "H", "W"), sizes, floating=True)
    check_tensor(observed_rgb, "observed_rgb", ("B", "H", "W", 3), sizes, floating=True)
    # composite - observed = rendered + (1 - alpha) observed - observed = rendered - alpha observed
    return torch.addcmul(rendered_rgb, alpha[..., None], observed_rgb, value=-1).abs().mean(dim=(1, 2, 3))


# The degrees of freedom of ``dimension_prior: student`` (``dimension_loss``): its pull on a
# size peaks at sqrt(2) standard deviations from the mean, at 0.71 of the Gaussian's there.
STUDENT_DOF = 2.0


def dimension_loss(
    dims: torch.Tensor, mean_dims: torch.Tensor, std_dims: torch.Tensor | None = None, dof: float | None = None
) -> torch.Tensor:
    """L_dim, the prior on a car's size; ``dims (B, 3)`` h, w, l metres, ``mean_dims (3,)``.

    Without ``std_dims``: the paper's L1 distance in metres, summed over h, w, l. Its gradient
    has the same size however near the mean, so it pins every dimension whose evidence pulls
    more weakly than the prior's weight at exactly the mean. With ``std_dims (3,)``: a Gaussian,
    half the squared distance in standard deviations, ``0.5 sum(((d - mean) / std)^2)``, whose
    pull fades at the mean, so weak evidence still moves the size. With ``dof`` too: Student's t
    on the same standardised distance z, ``sum(dof / 2 * log(1 + z^2 / dof))``: the Gaussian
    near the mean, but its pull ``z / (1 + z^2 / dof)`` peaks at z = sqrt(dof) and fades beyond,
    so a car far from the mean that its evidence says is far (a 5.5 m pickup, 4 sd long) is not
    dragged back to it.

    >>> mean, std = torch.tensor([1.5, 1.6, 3.9]), torch.tensor([0.1, 0.1, 0.4])
    >>> dims = torch.tensor([[1.5, 1.6, 4.3]])
    >>> dimension_loss(dims, mean), dimension_loss(dims, mean, std)
    (tensor([0.4000]), tensor([0.5000]))
    >>> dimension_loss(dims, mean, std, dof=STUDENT_DOF)  # log(1.5)
    tensor([0.4055])
    """
    check_tensor(dims, "dims", ("B", 3), floating=True)
    if std_dims is None:
        return (dims - mean_dims).abs().sum(dim=1)
    check_tensor(std_dims, "std_dims", (3,), floating=True)
    square = ((dims - mean_dims) / std_dims).square()
    if dof is not None:
        if not dof > 0:
            raise ValueError(f"dof must be > 0, got {dof}")
        return (0.5 * dof * torch.log1p(square / dof)).sum(dim=1)
    return 0.5 * square.sum(dim=1)


def ground_loss(location: torch.Tensor, camera_height: float, normal: torch.Tensor | None = None) -> torch.Tensor:
    """L_g: the distance in metres of each car's bottom centre ``location (B, 3)`` (camera frame,
    y down) from the road ``normal . X = camera_height`` (``normal (3,)`` unit, pointing down;
    default level, so L_g = |y - camera_height|): the car stands on the road.

    Not in the paper. It is the road assumption of ``depth_calibration: road`` used a second
    way: with the car's projected bottom pinned by the box and mask losses, its height above the
    road fixes its distance, an estimate whose error is independent of the depth map's.

    >>> ground_loss(torch.tensor([[1.0, 1.5, 20.0], [0.0, 1.75, 9.0]]), 1.65)
    tensor([0.1500, 0.1000])
    """
    check_tensor(location, "location", ("B", 3), floating=True)
    if not camera_height > 0:
        raise ValueError(f"camera_height must be positive, got {camera_height}")
    if normal is None:
        normal = location.new_tensor([0.0, 1.0, 0.0])
    check_tensor(normal, "normal", (3,), floating=True)
    return (location @ normal.to(location.dtype) - camera_height).abs()


@dataclass(frozen=True)
class Comparison:
    """One render set against the observations it is compared with; N rows (cars, or cars x
    hypotheses car-major), every tensor row-aligned, float32, one crop size (H, W).

    rgb: (N, H, W, 3) premultiplied render; alpha, depth: (N, H, W) soft silhouette and hard
    camera depth (0 off the mesh); rendered_boxes: (N, 4) x1 y1 x2 y2 image pixels of the
    projected mesh; observed_rgb (N, H, W, 3), foreground (N, H, W), observed_depth (N, H, W)
    metres (0: invalid) and detected_boxes (N, 4): the crops; location (N, 3) bottom centres and
    dims (N, 3) h, w, l, camera frame, metres; tilt_share: (N,) or None, ``depth_loss``'s; ry
    (N,) radians and hull (N rows) or None: L_hull's box angle and points (``fit.objective.hull``), capped
    at hull_cap metres. The rest are the priors and modes the terms use. rgb, alpha, depth,
    observed_rgb, foreground and observed_depth may be None where only the terms outside
    ``PIXEL_TERMS`` are computed from it.
    """

    rgb: torch.Tensor
    alpha: torch.Tensor
    depth: torch.Tensor
    rendered_boxes: torch.Tensor
    observed_rgb: torch.Tensor
    foreground: torch.Tensor
    observed_depth: torch.Tensor
    detected_boxes: torch.Tensor
    location: torch.Tensor
    dims: torch.Tensor
    box_margin: float
    mean_dims: torch.Tensor
    std_dims: torch.Tensor | None
    camera_height: float
    road_normal: torch.Tensor
    depth_loss: str = "absolute"
    dimension_dof: float | None = None
    tilt_share: torch.Tensor | None = None
    ry: torch.Tensor | None = None
    hull: HullPoints | None = None
    hull_cap: float = 1.5


def hull_term(c: Comparison) -> torch.Tensor:
    """L_hull (``fit.objective.hull.hull_loss``) of the rows, 0 where the comparison has no hull points."""
    if c.hull is None or c.ry is None:
        return c.location.new_zeros(c.location.shape[0])
    return hull_loss(c.location, c.dims, c.ry, c.hull, c.hull_cap)


# Each ``depth_loss`` mode and the share of the centred L_d in it (the rest is L_d in metres):
# ``both`` keeps the metres where the map is right and the car's depth profile where a per-car
# offset of the map hides the metres. ``fit.objective.scoring_kernels`` mixes the two by the same shares.
CENTRED_SHARES = {"absolute": 0.0, "centred": 1.0, "both": 0.5}


def depth_term(c: Comparison) -> torch.Tensor:
    """L_d as ``c.depth_loss`` asks (``CENTRED_SHARES``); each part is ``depth_loss``, with
    ``c.tilt_share`` (None: every tilt counts)."""
    args = (c.depth, c.observed_depth, c.foreground, (c.depth > 0).to(c.depth.dtype))
    share = CENTRED_SHARES[c.depth_loss]
    if share in (0.0, 1.0):
        return depth_loss(*args, centred=share == 1.0, tilt_share=c.tilt_share)
    return (1.0 - share) * depth_loss(*args, tilt_share=c.tilt_share) + share * depth_loss(
        *args, centred=True, tilt_share=c.tilt_share
    )


# The fitting loss, one entry a term: its name (the key of the per-car record and the config's
# ``<name>_weight``) and the function computing its (N,) values. The total is the weighted sum
# in this order.
TERMS: dict[str, Callable[[Comparison], torch.Tensor]] = {
    "pixel": lambda c: pixel_loss(c.rgb, c.alpha, c.observed_rgb),
    "box": lambda c: box_loss(c.rendered_boxes, c.detected_boxes, c.box_margin),
    "mask": lambda c: mask_loss(c.alpha, c.foreground),
    "depth": lambda c: depth_term(c),
    "dimension": lambda c: dimension_loss(c.dims, c.mean_dims, c.std_dims, c.dimension_dof),
    "ground": lambda c: ground_loss(c.location, c.camera_height, c.road_normal),
    "hull": hull_term,
}
WEIGHTS = tuple(f"{name}_weight" for name in TERMS)
# The terms that read the render's pixels (rgb, alpha, depth): ``fit.objective.scoring_kernels``
# computes these in one compiled call when scoring hypotheses, and TERMS gives the rest there too.
PIXEL_TERMS = ("pixel", "mask", "depth")


def weighted_total(terms: dict[str, torch.Tensor], config, names: tuple[str, ...] | None = None) -> torch.Tensor:
    """(N,) sum of ``config.<name>_weight * terms[name]`` over ``names`` (default: every term),
    added in that order."""
    names = tuple(TERMS) if names is None else names
    total = getattr(config, f"{names[0]}_weight") * terms[names[0]]
    for name in names[1:]:
        total = total + getattr(config, f"{name}_weight") * terms[name]
    return total
