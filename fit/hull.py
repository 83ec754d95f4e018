"""The box must hold the car's visible surface: L_hull, and the depth points it reads.

A car seen end-on shows its length mostly through the depth of its side: with a lateral offset
the whole side is in view, from the rear corner to the front wheel arch, but the side's far end
covers few pixels, so the silhouette and L_d (which compares depth only where the render
covers) move the length little; a render too short leaves those pixels uncompared. Here each
car's mask pixels are lifted to camera-frame points by the (calibrated) depth map, and L_hull
is their mean distance outside the box's footprint on the road, each point's distance capped:
a point outside pulls the box with the same force up to the cap, and one beyond it (a bleeding
edge, a pixel of another object) not at all.

Where the map is wrong at a car the points are too, and a box stretched to hold them is wrong.
Each car's term is weighed by its ``hull_trust``: exp(-e^2 / (2 sigma^2)), e the map's
measured error at the car, the hypotenuse of two road readings of ``fit.road``: how far the
map's depth of the road under the car is off the road plane (``road_ratios``, log) and how much
that changes along the road under it (``band_spreads``). An exact or LiDAR map reads about 0 on
both, so its cars get the term whole; a monocular map's errors of a few per cent give it
none.

The road's median cannot see noise of each point, and such noise only pulls a box out: points
scattered along their rays lie outside the true box as often as inside, and a box made to hold
them all is too long. So each point has a slack: it pulls only by how far it lies outside the
box beyond ``slack`` times its range, the slack a sigma of the map's scatter from pixel to
pixel on the road band beside the car (``fit.road.band_scatters``): 0 for an exact map, about
1 per cent for a sparse LiDAR-like map with 1 per cent of noise a point.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from data_tools.noise import grown
from prior.render.checks import check_tensor

from .parameters import back_project


@dataclass(frozen=True)
class HullPoints:
    """Each of N cars' visible surface points, padded to K.

    points: (N, K, 3) float32, camera frame, metres; valid: (N, K) float32, 1 for a point, 0 for
    padding; trust: (N,) float32 in [0, 1], the weight of each car's L_hull (module docstring);
    slack: (N,) float32 >= 0 or None (0): a point pulls only by how far it lies outside the box
    beyond ``slack`` times its range (module docstring).
    """

    points: torch.Tensor
    valid: torch.Tensor
    trust: torch.Tensor
    slack: torch.Tensor | None = None

    def expand(self, count: int) -> "HullPoints":
        """The same points repeated ``count`` times a car, rows car-major (hypothesis scoring)."""
        if count == 1:
            return self
        fields = (self.points, self.valid, self.trust, self.slack)
        return HullPoints(*(None if t is None else t.repeat_interleave(count, dim=0) for t in fields))


def map_trust(road_ratio: np.ndarray, spread: np.ndarray, sigma: float) -> np.ndarray:
    """(N,) float64 in [0, 1]: exp(-e^2 / (2 sigma^2)), e = hypot(log road_ratio, spread).

    A Gaussian, not a heavier tail: a map off by a few sigma at a car scatters its points by
    metres, so even a small share of L_hull there moves the box.

    >>> map_trust(np.array([1.0, 1.0, 1.02]), np.array([0.0, 0.005, 0.0]), 0.005).round(4).tolist()
    [1.0, 0.6065, 0.0004]
    """
    road_ratio, spread = np.asarray(road_ratio, np.float64), np.asarray(spread, np.float64)
    if road_ratio.shape != spread.shape:
        raise ValueError(f"road_ratio and spread must have one shape, got {road_ratio.shape} and {spread.shape}")
    if not (road_ratio > 0).all():
        raise ValueError("road_ratio must be positive")
    if not sigma > 0:
        raise ValueError(f"sigma must be > 0, got {sigma}")
    error = np.hypot(np.log(road_ratio), spread)
    return np.exp(-0.5 * (error / sigma) ** 2)


def hull_points(
    depth: np.ndarray,
    masks: np.ndarray,
    keep: np.ndarray,
    P2: np.ndarray,
    depth_ratio: np.ndarray,
    trust: np.ndarray,
    slack: np.ndarray | None = None,
    count: int = 256,
    erode_px: int = 1,
    device: torch.device | str = "cpu",
) -> HullPoints:
    """``HullPoints`` of the kept cars: each mask ``masks[keep[n]]`` eroded by ``erode_px`` (its
    edge pixels are where a map bleeds), its pixels with valid depth, at most ``count`` of them
    evenly spaced in raster order, lifted by ``depth / depth_ratio[n]``; ``slack`` is passed on
    (None: none).

    depth: (H, W) metres, 0 invalid; masks: (M, H, W) bool; keep: (N,) int indices into masks;
    P2: (3, 4); depth_ratio, trust, slack: (N,), slack >= 0 relative.
    """
    if depth.ndim != 2 or masks.ndim != 3 or masks.shape[1:] != depth.shape:
        raise ValueError(f"masks must be (M, H, W) over depth's (H, W), got {masks.shape} and {depth.shape}")
    keep = np.asarray(keep, np.int64)
    if np.shape(depth_ratio) != keep.shape or np.shape(trust) != keep.shape:
        raise ValueError(
            f"depth_ratio and trust must be ({len(keep)},), got {np.shape(depth_ratio)}, {np.shape(trust)}"
        )
    if slack is not None and (np.shape(slack) != keep.shape or not (np.asarray(slack) >= 0).all()):
        raise ValueError(f"slack must be ({len(keep)},) and >= 0, got {np.asarray(slack)!r}")
    if count < 1 or erode_px < 0:
        raise ValueError(f"count must be >= 1 and erode_px >= 0, got {count} and {erode_px}")
    points = np.zeros((len(keep), count, 3), np.float32)
    valid = np.zeros((len(keep), count), np.float32)
    P = torch.as_tensor(P2, dtype=torch.float64)
    for n, index in enumerate(keep):
        v, u = np.nonzero(grown(masks[index], -erode_px) & (depth > 0))
        if not len(v):
            continue
        pick = np.unique(np.linspace(0, len(v) - 1, min(count, len(v))).round().astype(np.int64))
        pixel = torch.from_numpy(np.stack([u[pick], v[pick]], axis=1).astype(np.float64))
        z = torch.from_numpy(depth[v[pick], u[pick]].astype(np.float64) / float(depth_ratio[n]))
        points[n, : len(pick)] = back_project(pixel, z, P).numpy()
        valid[n, : len(pick)] = 1.0
    return HullPoints(
        torch.from_numpy(points).to(device),
        torch.from_numpy(valid).to(device),
        torch.as_tensor(np.asarray(trust), dtype=torch.float32).to(device),
        None if slack is None else torch.as_tensor(np.asarray(slack), dtype=torch.float32).to(device),
    )


def hull_loss(
    location: torch.Tensor, dims: torch.Tensor, ry: torch.Tensor, hull: HullPoints, cap: float
) -> torch.Tensor:
    """(B,) L_hull: ``hull.trust`` times the mean over each car's valid points of their distance
    (metres) outside the box's footprint, along its length plus across its width, less
    ``hull.slack`` times the point's range (at least 0), each capped at ``cap``; 0 for a car
    without points.

    location: (B, 3) bottom centres, dims: (B, 3) h, w, l, ry: (B,), camera frame, metres.

    Example:
        >>> points = torch.tensor([[[2.5, 1.0, 10.0], [0.0, 1.0, 10.0]]])  # 0.5 m past the front, inside
        >>> hull = HullPoints(points, torch.ones(1, 2), torch.ones(1))
        >>> box = torch.tensor([[0.0, 1.6, 10.0]]), torch.tensor([[1.5, 1.6, 4.0]]), torch.zeros(1)
        >>> hull_loss(*box, hull, cap=1.0), hull_loss(*box, hull, cap=0.2)
        (tensor([0.2500]), tensor([0.1000]))
    """
    sizes = check_tensor(location, "location", ("B", 3), floating=True)
    check_tensor(dims, "dims", ("B", 3), sizes, floating=True)
    check_tensor(ry, "ry", ("B",), sizes, floating=True)
    check_tensor(hull.points, "hull.points", ("B", "K", 3), sizes, floating=True)
    check_tensor(hull.valid, "hull.valid", ("B", "K"), sizes, floating=True)
    check_tensor(hull.trust, "hull.trust", ("B",), sizes, floating=True)
    if hull.slack is not None:
        check_tensor(hull.slack, "hull.slack", ("B",), sizes, floating=True)
    if not cap > 0:
        raise ValueError(f"cap must be > 0, got {cap}")
    dx = hull.points[..., 0] - location[:, None, 0]
    dz = hull.points[..., 2] - location[:, None, 2]
    c, s = torch.cos(ry)[:, None], torch.sin(ry)[:, None]
    along, across = c * dx - s * dz, s * dx + c * dz
    outside = (along.abs() - 0.5 * dims[:, None, 2]).clamp(min=0) + (across.abs() - 0.5 * dims[:, None, 1]).clamp(min=0)
    if hull.slack is not None:
        outside = (outside - hull.slack[:, None] * hull.points.norm(dim=2)).clamp(min=0)
    # Capped: the gradient of a point's distance is the same up to the cap and 0 beyond it.
    capped = torch.minimum(outside, torch.full_like(outside, cap))
    count = hull.valid.sum(dim=1).clamp(min=1)
    return hull.trust * (capped * hull.valid).sum(dim=1) / count
