"""What AP cannot see in fitted boxes: front / back flips and dimension errors, car by car.

3D and BEV IoU are blind to a box turned by pi (it is the same box), and a length pinned at
the prior's mean costs little IoU. So fitted cars are matched to ground-truth cars (``Car``
labels) one to one, greedily by BEV IoU (at least ``min_overlap``), and for every match this
module reports

- the heading error ``|wrap(ry_fit - ry_true)|``; a car is *flipped* when it exceeds 90 degrees;
- for each of height, width and length: the relative error, the Pearson correlation of
  fitted with true values over the matches, and how pinned the fitted values are: the largest
  fraction of matches whose fitted value lies within ``pin_tolerance`` (1 cm) of one value.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .box_overlap import ground_overlap

DIMENSIONS = ("height", "width", "length")


def heading_error(fit_ry, true_ry):
    """``|wrap(fit_ry - true_ry)|`` in radians, in [0, pi]; arrays or floats alike."""
    return np.abs(np.remainder(np.asarray(fit_ry) - np.asarray(true_ry) + np.pi, 2 * np.pi) - np.pi)


@dataclass(frozen=True)
class Matches:
    """Matched cars over a set of frames, (N,) or (N, 3) float64 arrays: ``frame`` ids, ``true_ry``,
    ``fit_ry`` (radians), ``true_dims``, ``fit_dims`` (h, w, l metres), ``depth`` (true camera z,
    metres), ``iou`` (BEV)."""

    frame: np.ndarray
    true_ry: np.ndarray
    fit_ry: np.ndarray
    true_dims: np.ndarray
    fit_dims: np.ndarray
    depth: np.ndarray
    iou: np.ndarray

    def __len__(self) -> int:
        return int(self.iou.shape[0])

    @property
    def heading_error(self) -> np.ndarray:
        """(N,) radians in [0, pi]."""
        return heading_error(self.fit_ry, self.true_ry)


def match_cars(truth, fitted, min_overlap: float = 0.5, max_depth: float | None = None) -> list[tuple[int, int, float]]:
    """Greedy one-to-one matches ``(true index, fitted index, BEV IoU)`` between the ``Car`` rows
    of two ``Labels`` of one frame, best IoU first; ``max_depth`` keeps true cars nearer than it."""
    cars = np.flatnonzero(truth.type == "Car") if len(truth) else np.zeros(0, int)
    if max_depth is not None and len(cars):
        cars = cars[truth.location[cars, 2] < max_depth]
    if not len(cars) or not len(fitted):
        return []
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


def collect_matches(
    truth: dict, fitted: dict, frame_ids, min_overlap: float = 0.5, max_depth: float | None = None
) -> Matches:
    """``Matches`` over ``frame_ids`` of ``{frame: Labels}`` ground truth and fits (a frame missing
    from ``fitted`` has no fits)."""
    rows = []
    for frame in frame_ids:
        gt, fit = truth[frame], fitted.get(frame)
        if fit is None:
            continue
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
                )
            )
    if not rows:
        empty = np.zeros(0)
        return Matches(np.zeros(0, dtype=object), empty, empty, np.zeros((0, 3)), np.zeros((0, 3)), empty, empty)
    frame, true_ry, fit_ry, true_dims, fit_dims, depth, iou = zip(*rows)
    return Matches(
        np.array(frame, dtype=object),
        np.array(true_ry),
        np.array(fit_ry),
        np.array(true_dims),
        np.array(fit_dims),
        np.array(depth),
        np.array(iou),
    )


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
    "height" | "width" | "length": {"median_rel_error", "pearson", "pinned"}}``."""
    table: dict = {"matched": len(matches)}
    if not len(matches):
        return table
    error = matches.heading_error
    table["flip_rate"] = float((error > np.pi / 2).mean())
    table["median_heading_deg"] = float(np.degrees(np.median(error)))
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
    "Matches",
    "collect_matches",
    "heading_error",
    "match_cars",
    "pinned_fraction",
    "quality_table",
]
