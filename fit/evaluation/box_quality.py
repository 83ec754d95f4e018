"""What AP cannot see in fitted boxes: front / back flips and dimension errors, car by car.

3D and BEV IoU are blind to a box turned by pi (it is the same box), and a length pinned at
the prior's mean costs little IoU. So fitted cars are matched to ground-truth cars (``Car``
labels) one to one, greedily by BEV IoU (at least ``min_overlap``), and for every match this
module reports

- the heading error ``|wrap(ry_fit - ry_true)|``; a car is *flipped* when it exceeds 90 degrees;
  the flip rate also by view (``VIEWS``), since a car seen end-on shows its front or back far
  less clearly than one seen side-on, and by the fit's own heading margin
  (``fit.objective.hypotheses.heading_margin``), which tells a user which headings to doubt;
- for each of height, width and length: the relative error, the Pearson correlation of
  fitted with true values over the matches, and how pinned the fitted values are: the largest
  fraction of matches whose fitted value lies within ``pin_tolerance`` (1 cm) of one value;
  and each dimension's median relative error by view, since a car seen end-on shows its length
  only through the depth along its top, which a few pixels hold: its length is mostly the size
  cue's reading of its body.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fit.evaluation.box_overlap import ground_overlap, image_overlap

DIMENSIONS = ("height", "width", "length")
# The angle between the line of sight and the car's length axis, from its true alpha: under 30
# degrees end-on, over 60 side-on.
VIEWS = ("end-on", "oblique", "side-on")


def view_of(alpha) -> np.ndarray:
    """``VIEWS`` index (0, 1, 2) of each car from its observation angle ``alpha`` (radians): the
    line of sight meets the length axis at ``arccos |sin alpha|``.

    Example:
        >>> view_of(np.array([np.pi / 2, np.pi / 4, 0.1, -2.0]))
        array([0, 1, 2, 0])
    """
    sight = np.degrees(np.arccos(np.clip(np.abs(np.sin(np.asarray(alpha, dtype=np.float64))), 0, 1)))
    return np.digitize(sight, [30.0, 60.0])


def heading_error(fit_ry, true_ry):
    """``|wrap(fit_ry - true_ry)|`` in radians, in [0, pi]; arrays or floats alike."""
    return np.abs(np.remainder(np.asarray(fit_ry) - np.asarray(true_ry) + np.pi, 2 * np.pi) - np.pi)


@dataclass(frozen=True)
class Matches:
    """Matched cars over a set of frames, (N,) or (N, 3) float64 arrays: ``frame`` ids, ``true_ry``,
    ``fit_ry`` (radians), ``true_dims``, ``fit_dims`` (h, w, l metres), ``depth`` (true camera z,
    metres), ``iou`` (BEV), ``true_alpha`` (radians, from the true box's position), ``margin``
    (the fitted car's ``heading_margin``, NaN where unknown)."""

    frame: np.ndarray
    true_ry: np.ndarray
    fit_ry: np.ndarray
    true_dims: np.ndarray
    fit_dims: np.ndarray
    depth: np.ndarray
    iou: np.ndarray
    true_alpha: np.ndarray
    margin: np.ndarray

    def __len__(self) -> int:
        return int(self.iou.shape[0])

    @property
    def heading_error(self) -> np.ndarray:
        """(N,) radians in [0, pi]."""
        return heading_error(self.fit_ry, self.true_ry)


def match_cars(
    truth, fitted, min_overlap: float = 0.5, max_depth: float | None = None, by: str = "bev"
) -> list[tuple[int, int, float]]:
    """Greedy one-to-one matches ``(true index, fitted index, IoU)`` between the ``Car`` rows of
    two ``Labels`` of one frame, best IoU first; ``max_depth`` keeps true cars nearer than it.
    ``by``: ``bev``, the boxes' IoU on the ground, or ``image``, their 2D boxes' (which pairs a
    car with its fit however far off in 3D the fit is)."""
    if by not in ("bev", "image"):
        raise ValueError(f"by must be bev or image, got {by!r}")
    cars = np.flatnonzero(truth.type == "Car") if len(truth) else np.zeros(0, int)
    if max_depth is not None and len(cars):
        cars = cars[truth.location[cars, 2] < max_depth]
    if not len(cars) or not len(fitted):
        return []
    if by == "image":
        overlap = image_overlap(truth.bbox[cars][:, None], fitted.bbox[None])
    else:
        overlap = ground_overlap(
            truth.location[cars],
            truth.dimensions[cars],
            truth.rotation_y[cars],
            fitted.location,
            fitted.dimensions,
            fitted.rotation_y,
        )
    pairs = []
    used_true, used_fit = set(), set()
    for flat in np.argsort(-overlap, axis=None):
        i, j = np.unravel_index(flat, overlap.shape)
        if overlap[i, j] < min_overlap:
            break
        if i in used_true or j in used_fit:
            continue
        used_true.add(i)
        used_fit.add(j)
        pairs.append((int(cars[i]), int(j), float(overlap[i, j])))
    return pairs


def centre_errors(truth: dict, fitted: dict, frame_ids: list[str]) -> np.ndarray:
    r"""(M,) float64 metres between each true car and the fitted car paired with it by image box
    (``match_cars(..., by="image")``, 2D IoU >= 0.5), over ``frame_ids``: how near the boxes are,
    which a 3D AP at 0.7 hides (a 5 % depth error at 30 m already fails it).

    Example:
        >>> from data_tools.kitti import parse_labels
        >>> gt = parse_labels("Car 0 0 0 100 100 200 180 1.5 1.6 3.9 1.0 1.6 20.0 0\n")
        >>> fit = parse_labels("Car 0 0 0 102 100 200 182 1.5 1.6 3.9 1.0 1.6 20.6 0 0.9\n")
        >>> centre_errors({"a": gt}, {"a": fit}, ["a"]).round(2).tolist()
        [0.6]
    """
    errors = []
    for frame in frame_ids:
        if frame not in truth or frame not in fitted:
            continue
        for i, j, _ in match_cars(truth[frame], fitted[frame], 0.5, by="image"):
            errors.append(float(np.linalg.norm(truth[frame].location[i] - fitted[frame].location[j])))
    return np.array(errors, dtype=np.float64)


def collect_matches(
    truth: dict,
    fitted: dict,
    frame_ids,
    min_overlap: float = 0.5,
    max_depth: float | None = None,
    margins: dict | None = None,
) -> Matches:
    """``Matches`` over ``frame_ids`` of ``{frame: Labels}`` ground truth and fits (a frame missing
    from ``fitted`` has no fits); ``margins``: ``{frame: (M,) float}`` each fitted row's heading
    margin (None: unknown)."""
    rows = []
    for frame in frame_ids:
        gt, fit = truth[frame], fitted.get(frame)
        if fit is None:
            continue
        margin = np.full(len(fit), np.nan) if margins is None or frame not in margins else margins[frame]
        for i, j, iou in match_cars(gt, fit, min_overlap, max_depth):
            rows.append(
                (
                    frame,
                    gt.rotation_y[i],
                    fit.rotation_y[j],
                    gt.dimensions[i],
                    fit.dimensions[j],
                    gt.location[i, 2],
                    iou,
                    gt.rotation_y[i] - np.arctan2(gt.location[i, 0], gt.location[i, 2]),
                    margin[j],
                )
            )
    if not rows:
        empty = np.zeros(0)
        return Matches(
            np.zeros(0, dtype=object), empty, empty, np.zeros((0, 3)), np.zeros((0, 3)), empty, empty, empty, empty
        )
    frame, true_ry, fit_ry, true_dims, fit_dims, depth, iou, true_alpha, margin = zip(*rows)
    return Matches(
        np.array(frame, dtype=object),
        np.array(true_ry),
        np.array(fit_ry),
        np.array(true_dims),
        np.array(fit_dims),
        np.array(depth),
        np.array(iou),
        np.array(true_alpha),
        np.array(margin, dtype=np.float64),
    )


def flips_by_margin(margin: np.ndarray, flipped: np.ndarray, groups: int = 4) -> list[dict]:
    """Flip rates of the matched cars split into ``groups`` equal groups by heading margin,
    lowest first: ``[{"matched", "flip_rate", "margin_below"}]`` (the group's largest margin;
    an infinite margin, no hypothesis turned round, counts as the largest). Cars without a
    margin (NaN) are left out; [] when none has one.

    Example:
        >>> flips_by_margin(np.array([0.01, 0.5, 0.02, 0.9]), np.array([True, False, True, False]), 2)
        [{'matched': 2, 'flip_rate': 1.0, 'margin_below': 0.02}, {'matched': 2, 'flip_rate': 0.0, 'margin_below': 0.9}]
    """
    known = ~np.isnan(margin)
    margin, flipped = margin[known], flipped[known]
    if not len(margin):
        return []
    order = np.argsort(margin, kind="stable")
    return [
        {
            "matched": int(len(part)),
            "flip_rate": float(flipped[part].mean()),
            "margin_below": float(margin[part].max()),
        }
        for part in np.array_split(order, min(groups, len(order)))
    ]


def pinned_fraction(values: np.ndarray, tolerance: float = 0.01) -> float:
    """The largest fraction of ``values`` within ``tolerance`` of one value (0 for none).

    Example:
        >>> pinned_fraction(np.array([3.88, 3.881, 3.879, 4.2, 3.5]))
        0.6
    """
    values = np.sort(np.asarray(values, dtype=np.float64))
    if not len(values):
        return 0.0
    # A window of width 2 * tolerance that starts at each value holds the values within
    # tolerance of its middle.
    ends = np.searchsorted(values, values + 2 * tolerance, side="right")
    return float((ends - np.arange(len(values))).max() / len(values))


def quality_table(matches: Matches, pin_tolerance: float = 0.01) -> dict:
    """The figures of the module docstring: ``{"matched", "flip_rate", "median_heading_deg",
    "flip_by_view": {view: {"matched", "flip_rate"}} for each of ``VIEWS`` (flip_rate None
    without cars), "flip_by_margin" (``flips_by_margin``), "size_by_view": {view: {"matched",
    "height", "width", "length"}} (each a median relative error, None without cars), "height" |
    "width" | "length": {"median_rel_error", "pearson", "pinned"}}``."""
    table: dict = {"matched": len(matches)}
    if not len(matches):
        return table
    error = matches.heading_error
    flipped = error > np.pi / 2
    table["flip_rate"] = float(flipped.mean())
    table["median_heading_deg"] = float(np.degrees(np.median(error)))
    views = view_of(matches.true_alpha)
    table["flip_by_view"] = {
        name: {
            "matched": int((views == k).sum()),
            "flip_rate": float(flipped[views == k].mean()) if (views == k).any() else None,
        }
        for k, name in enumerate(VIEWS)
    }
    table["flip_by_margin"] = flips_by_margin(matches.margin, flipped)
    relative = np.abs(matches.fit_dims - matches.true_dims) / matches.true_dims
    table["size_by_view"] = {
        name: {
            "matched": int((views == k).sum()),
            **{
                dim: float(np.median(relative[views == k, d])) if (views == k).any() else None
                for d, dim in enumerate(DIMENSIONS)
            },
        }
        for k, name in enumerate(VIEWS)
    }
    for k, name in enumerate(DIMENSIONS):
        fit, true = matches.fit_dims[:, k], matches.true_dims[:, k]
        spread = fit.std() * true.std()
        table[name] = {
            "median_rel_error": float(np.median(np.abs(fit - true) / true)),
            "pearson": float(np.mean((fit - fit.mean()) * (true - true.mean())) / spread)
            if spread > 0
            else float("nan"),
            "pinned": pinned_fraction(fit, pin_tolerance),
        }
    return table


__all__ = [
    "DIMENSIONS",
    "VIEWS",
    "Matches",
    "collect_matches",
    "flips_by_margin",
    "heading_error",
    "match_cars",
    "pinned_fraction",
    "quality_table",
    "view_of",
]
