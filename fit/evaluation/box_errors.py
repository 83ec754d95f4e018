"""Which part of a fitted box costs it its 3D IoU: each part put right in turn.

Every ground-truth car nearer than ``max_depth`` is paired with the fitted car whose image box
overlaps its own most (one to one, 2D IoU at least 0.5), and each pair's 3D IoU with the truth is
measured as fitted and with one part of the fitted box put right (``PARTS``): the depth (the box
slid along its bearing to the true distance, at its own height), the heading, the length, or
heading and depth. ``benchmarks/box_errors.py`` prints the table.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from data_tools.kitti import read_labels
from fit.evaluation.box_overlap import box3d_overlap
from fit.evaluation.box_quality import match_cars

PARTS = ("as fitted", "depth", "heading", "length", "heading + depth")


def pairs(truth, fitted, max_depth: float) -> list[tuple[int, int]]:
    """One-to-one (truth row, fitted row) pairs, greedily by 2D IoU (at least 0.5), of the
    truth's cars nearer than ``max_depth``."""
    return [(i, j) for i, j, _ in match_cars(truth, fitted, 0.5, max_depth, by="image")]


def part_overlaps(truth, fitted, i: int, j: int) -> tuple[list[float], float]:
    """The pair's 3D IoU for each of ``PARTS`` and its relative depth error."""
    location, dims, ry = fitted.location[j : j + 1], fitted.dimensions[j : j + 1], fitted.rotation_y[j : j + 1]
    true_z = truth.location[i, 2]
    slid = location.copy()
    slid[0, [0, 2]] *= true_z / location[0, 2]  # along its bearing, on the road: its height kept
    long = dims.copy()
    long[0, 2] = truth.dimensions[i, 2]
    true_ry = truth.rotation_y[i : i + 1]
    boxes = [
        (location, dims, ry),
        (slid, dims, ry),
        (location, dims, true_ry),
        (location, long, ry),
        (slid, dims, true_ry),
    ]
    reference = (truth.location[i : i + 1], truth.dimensions[i : i + 1], truth.rotation_y[i : i + 1])
    ious = [float(box3d_overlap(*reference, *box)[0, 0]) for box in boxes]
    return ious, float(location[0, 2] / true_z - 1)


def run_table(synth: Path, fits: Path, max_depth: float) -> dict:
    """Over every fitted frame of ``fits`` (``fits/data/<id>.txt``) against ``synth``'s labels:
    the pairs, the share at 3D IoU >= 0.5 for each of ``PARTS``, the median relative depth
    error and the share within 5 % of the true depth."""
    ious, depth_errors = [], []
    for path in sorted((fits / "data").glob("*.txt")):
        truth = read_labels(synth / "training" / "label_2" / path.name)
        fitted = read_labels(path)
        for i, j in pairs(truth, fitted, max_depth):
            overlaps, error = part_overlaps(truth, fitted, i, j)
            ious.append(overlaps)
            depth_errors.append(error)
    ious = np.array(ious).reshape(-1, len(PARTS))
    return {
        "pairs": len(ious),
        "share": (ious >= 0.5).mean(axis=0) if len(ious) else np.full(len(PARTS), np.nan),
        "depth_error": float(np.median(np.abs(depth_errors))) if depth_errors else float("nan"),
        "depth_within_5": float(np.mean(np.abs(depth_errors) <= 0.05)) if depth_errors else float("nan"),
    }
