"""Cars by kind, beside the averages: how each group of true cars is found and placed.

An AP averages over every car; a street's hard cases (cars cut by the image edge, cars behind
others, cars far from the mean size) are few and hide in it. So the true cars nearer than
``max_depth`` are split by KITTI's truncation and occlusion fields and by their length
(``GROUPS``), each true car is paired with the fitted car whose image box overlaps its own
most (one to one, 2D IoU at least 0.5, ``match_cars(..., by="image")``), and each group reports:

- ``cars``: true cars in the group; ``found``: the share paired with a fitted car;
- ``centre_error``: the median distance in metres between the paired cars' bottom centres;
- ``bev_05``: the share of the group's cars whose pair overlaps them at BEV IoU >= 0.5;
- ``length_error``: the median relative length error of the pairs.
"""

from __future__ import annotations

import numpy as np

from fit.evaluation.box_overlap import ground_overlap
from fit.evaluation.box_quality import match_cars

# Each grouping: its label field's reader and its groups as (name, low, high], lows exclusive
# except the first (truncation 0 is "whole").
GROUPS = {
    "truncation": (
        ("whole", -np.inf, 0.0),
        ("cut <= 0.3", 0.0, 0.3),
        ("cut 0.3-0.5", 0.3, 0.5),
        ("cut > 0.5", 0.5, 1.0),
    ),
    # KITTI's hard level keeps truncation up to 0.5: the truncated cars it counts, together
    "truncation to hard": (("whole", -np.inf, 0.0), ("cut <= 0.5", 0.0, 0.5), ("cut > 0.5", 0.5, 1.0)),
    "occlusion": (("visible (0)", -np.inf, 0.0), ("partly (1)", 0.0, 1.0), ("largely (2)", 1.0, 2.0)),
    "length": (("< 3.7 m", -np.inf, 3.7), ("3.7-4.5 m", 3.7, 4.5), ("> 4.5 m", 4.5, np.inf)),
}


def _field(labels, grouping: str) -> np.ndarray:
    if grouping.startswith("truncation"):
        return np.asarray(labels.truncated, dtype=np.float64)
    if grouping == "occlusion":
        return np.asarray(labels.occluded, dtype=np.float64)
    return np.asarray(labels.dimensions[:, 2], dtype=np.float64)


def car_groups(truth: dict, fitted: dict, frame_ids, max_depth: float = 40.0) -> dict:
    """``{grouping: {group: {"cars", "found", "centre_error", "bev_05", "length_error"}}}`` over
    ``frame_ids`` of ``{frame: Labels}`` truth and fits (module docstring); a group without
    cars has NaN shares and errors, a group without pairs NaN errors.

    Example:
        >>> from data_tools.kitti import parse_labels
        >>> gt = parse_labels("Car 0.2 0 0 0 100 100 180 1.5 1.6 3.9 -6.0 1.6 12.0 0\\n"
        ...                   "Car 0 1 0 300 100 400 180 1.5 1.6 4.6 1.0 1.6 20.0 0\\n")
        >>> fit = parse_labels("Car 0 0 0 0 100 100 182 1.5 1.6 3.9 -6.0 1.6 12.5 0 0.9\\n")
        >>> table = car_groups({"a": gt}, {"a": fit}, ["a"])
        >>> cut = table["truncation"]["cut <= 0.3"]
        >>> cut["cars"], cut["found"], round(cut["centre_error"], 2), table["truncation"]["whole"]["found"]
        (1, 1.0, 0.5, 0.0)
    """
    rows = []  # (each grouping's field, found, centre error, bev iou, length error)
    for frame in frame_ids:
        gt = truth[frame]
        if not len(gt):
            continue
        cars = np.flatnonzero((gt.type == "Car") & (gt.location[:, 2] < max_depth))
        fit = fitted.get(frame)
        pairs = {} if fit is None else {i: j for i, j, _ in match_cars(gt, fit, 0.5, max_depth, by="image")}
        for i in cars:
            values = [_field(gt, g)[i] for g in GROUPS]
            if i not in pairs:
                rows.append((*values, 0.0, np.nan, 0.0, np.nan))
                continue
            j = pairs[i]
            error = float(np.linalg.norm(gt.location[i] - fit.location[j]))
            bev = float(
                ground_overlap(
                    gt.location[i : i + 1],
                    gt.dimensions[i : i + 1],
                    gt.rotation_y[i : i + 1],
                    fit.location[j : j + 1],
                    fit.dimensions[j : j + 1],
                    fit.rotation_y[j : j + 1],
                )[0, 0]
            )
            length = float(abs(fit.dimensions[j, 2] / gt.dimensions[i, 2] - 1))
            rows.append((*values, 1.0, error, bev, length))
    width = len(GROUPS)
    table = np.array(rows, dtype=np.float64).reshape(-1, width + 4)
    out = {}
    for column, (grouping, groups) in enumerate(GROUPS.items()):
        out[grouping] = {}
        for index, (name, low, high) in enumerate(groups):
            value = table[:, column]
            inside = (value <= high) & ((value > low) if index else (value >= low))
            group = table[inside]
            found = group[:, width] > 0
            out[grouping][name] = {
                "cars": int(len(group)),
                "found": float(found.mean()) if len(group) else float("nan"),
                "centre_error": float(np.median(group[found, width + 1])) if found.any() else float("nan"),
                "bev_05": float((group[:, width + 2] >= 0.5).mean()) if len(group) else float("nan"),
                "length_error": float(np.median(group[found, width + 3])) if found.any() else float("nan"),
            }
    return out


def print_groups(results: dict) -> None:
    """One table a grouping, a row a run and group: cars, found, centre error, BEV@0.5, length error."""
    for grouping in GROUPS:
        print(
            f"\n{'by ' + grouping + ' (true cars < 40 m)':46s} {'cars':>5s} {'found':>6s} {'centre':>7s} "
            f"{'BEV@0.5':>7s} {'length':>7s}"
        )
        for name, groups in results.items():
            if not groups:
                continue
            for group, row in groups[grouping].items():
                if not row["cars"]:
                    continue
                print(
                    f"{(name[:30] + ' ' + group):46s} {row['cars']:5d} {100 * row['found']:5.1f}% "
                    f"{row['centre_error']:6.2f}m {100 * row['bev_05']:6.1f}% {100 * row['length_error']:6.1f}%"
                )
