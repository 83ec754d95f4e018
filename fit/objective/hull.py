"""The box must hold the car's visible surface: L_hull over the points of ``HullPoints``.

The points are lifted from the depth map by ``fit.evidence.lifted_points``.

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
measured error at the car, the hypotenuse of two road readings of ``fit.evidence.road``: how far the
map's depth of the road under the car is off the road plane (``road_ratios``, log) and how much
that changes along the road under it (``band_spreads``). An exact or LiDAR map reads about 0 on
both, so its cars get the term whole; a monocular map's errors of a few per cent give it
none.

The road's median cannot see noise of each point, and such noise only pulls a box out: points
scattered along their rays lie outside the true box as often as inside, and a box made to hold
them all is too long. So each point has a slack: it pulls only by how far it lies outside the
box beyond ``slack`` times its range, the slack a sigma of the map's scatter from pixel to
pixel on the road band beside the car (``fit.evidence.road.band_scatters``): 0 for an exact map, about
1 per cent for a sparse LiDAR-like map with 1 per cent of noise a point.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from prior.render.checks import check_tensor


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

    def select(self, index: torch.Tensor) -> "HullPoints":
        """The points of the cars ``index`` ((R,) int64 positions among the N) in that order."""
        fields = (self.points, self.valid, self.trust, self.slack)
        return HullPoints(*(None if t is None else t.index_select(0, index) for t in fields))

    def expand(self, count: int) -> "HullPoints":
        """The same points repeated ``count`` times a car, rows car-major (hypothesis scoring)."""
        if count == 1:
            return self
        fields = (self.points, self.valid, self.trust, self.slack)
        return HullPoints(*(None if t is None else t.repeat_interleave(count, dim=0) for t in fields))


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
