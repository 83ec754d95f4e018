"""How far off a depth map is at the cars, and what the fitter's depth calibrations leave of it.

For every unoccluded, untruncated car of a ``synth-kitti`` set: the median of the observed depth
(``training/depth``) over the car's visible pixels (from ``depth_gt``), against the same median
of the exact depth, raw, after dividing by the car's road ratio (``fit.road.road_ratios``, with
the frame's detections as the masks, as fit-kitti calls it), from the car's road contact alone
(``fit.road.contact_depths``, no depth map), blended with the contact at fixed weights a (log
average), and blended by reliability (``fit.road.blend_contacts``) with a fixed map error, and as
``depth_calibration: road+contact`` blends (the map's error ``hypot(contact_map_sigma,
band_spreads)``) at two floors. Prints the median and 80th percentile
relative error, the median error in metres, the share of cars within 0.5 m and 1 m, the signed
median (bias), plus the bound it puts on 3D AP: the ground-truth boxes moved along their rays
to each depth estimate (everything else exact) and evaluated with eval-kitti's code.

    .venv/bin/python benchmarks/bench_depth_calibration.py --synth SYNTH_DIR [--frames 40]
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from data_tools.kitti import read_calibration, read_frame_ids, read_labels  # noqa: E402
from data_tools.synth_kitti_cli import png_to_depth  # noqa: E402
from fit.box_overlap import image_overlap  # noqa: E402
from fit.inputs import load_frame  # noqa: E402
from fit.kitti_eval import evaluate  # noqa: E402
from fit.road import band_spreads, blend_contacts, contact_depths, road_ratios  # noqa: E402

WEIGHTS = (0.25, 0.5, 0.75)
MAP_SIGMAS = (0.02, 0.03)
FLOORS = (0.01, 0.02)


def _matches(boxes: np.ndarray, detections: np.ndarray) -> np.ndarray:
    """(N,) position of each box's best-overlapping detection (2D IoU >= 0.5), -1 for none."""
    if len(boxes) == 0 or len(detections) == 0:
        return np.full(len(boxes), -1)
    iou = image_overlap(boxes[:, None], detections[None])
    return np.where(iou.max(axis=1) >= 0.5, iou.argmax(axis=1), -1)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--synth", type=Path, required=True, help="synth-kitti output folder")
    parser.add_argument("--frames", type=int, default=40)
    parser.add_argument("--camera-height", type=float, default=1.65)
    args = parser.parse_args()
    training = args.synth / "training"
    ids = read_frame_ids(args.synth / "ImageSets" / "val.txt")[: args.frames]
    names = [
        "median in the car",
        "divided by the road ratio",
        "the contact alone",
        *(f"road and contact, a = {a}" for a in WEIGHTS),
        *(f"road+contact, map sigma {s}" for s in MAP_SIGMAS),
        *(f"road+contact, floor {f}" for f in FLOORS),
    ]
    errors = {name: [] for name in names}
    distances = []
    gt_all = {}
    moved = {name: {} for name in errors}

    for frame_id in ids:
        inputs = load_frame(training, frame_id, training / "detections.json", training / "depth")
        exact = png_to_depth(cv2.imread(str(training / "depth_gt" / f"{frame_id}.png"), cv2.IMREAD_UNCHANGED))
        labels = read_labels(training / "label_2" / f"{frame_id}.txt")
        gt_all[frame_id] = labels
        cars = labels.select(labels.type != "DontCare")
        P2 = read_calibration(training / "calib" / f"{frame_id}.txt").P2
        masks = inputs.detections.masks
        ratios = road_ratios(inputs.depth, masks, cars.bbox, P2, args.camera_height)
        matched = _matches(cars.bbox, inputs.detections.boxes)
        found = np.flatnonzero(matched >= 0)
        contact = np.full(len(cars), np.nan)
        spreads = band_spreads(inputs.depth, masks, cars.bbox, P2, args.camera_height)
        sigmas = {**{s: s for s in MAP_SIGMAS}, **{("floor", f): np.hypot(f, spreads) for f in FLOORS}}
        blended = {key: ratios.copy() for key in sigmas}
        if found.size:
            contact[found] = contact_depths(masks, matched[found], P2, args.camera_height)
            for key, sigma in sigmas.items():
                blended[key][found] = blend_contacts(
                    ratios[found],
                    inputs.depth,
                    masks,
                    matched[found],
                    P2,
                    np.broadcast_to(sigma, ratios.shape)[found],
                    args.camera_height,
                )
        locations = {name: cars.location.copy() for name in errors}
        for k in found:
            x0, y0, x1, y1 = np.round(cars.bbox[k]).astype(int)
            window = (slice(max(y0, 0), y1), slice(max(x0, 0), x1))
            visible = (
                (exact[window] > 0) & (np.abs(exact[window] - cars.location[k, 2]) < 2.5) & (inputs.depth[window] > 0)
            )
            if visible.sum() < 5:
                continue
            truth = float(np.median(exact[window][visible]))
            observed = float(np.median(inputs.depth[window][visible]))
            road = observed / ratios[k]
            ground = contact[k] if np.isfinite(contact[k]) else road
            estimates = [
                observed,
                road,
                ground,
                *(road ** (1 - a) * ground**a for a in WEIGHTS),
                *(observed / blended[key][k] for key in sigmas),
            ]
            for name, estimate in zip(names, estimates):
                locations[name][k] *= estimate / truth
                if cars.occluded[k] == 0 and cars.truncated[k] == 0:
                    errors[name].append(estimate / truth - 1)
            if cars.occluded[k] == 0 and cars.truncated[k] == 0:
                distances.append(cars.location[k, 2])
        for name in errors:
            moved[name][frame_id] = dataclasses.replace(cars, location=locations[name], score=np.ones(len(cars)))
    distances = np.asarray(distances)
    print(f"{len(ids)} frames, {len(distances)} unoccluded cars, median distance {np.median(distances):.1f} m")
    print(
        f"{'depth at the car':30s}{'|rel| median':>13s}{'p80':>7s}{'metres':>8s}{'<0.5 m':>8s}{'<1 m':>7s}"
        f"{'bias':>7s}{'3D AP40@0.5 mod':>17s}{'@0.7':>7s}"
    )
    for name, values in errors.items():
        signed = np.asarray(values)
        relative = np.abs(signed)
        metres = relative * distances
        result = evaluate(gt_all, moved[name], ious=(0.7, 0.5))
        ap = {iou: result.ap["Car"]["3d"]["R40"][f"{iou:.2f}"][1] for iou in (0.7, 0.5)}
        print(
            f"{name:30s}{np.median(relative):13.3f}{np.percentile(relative, 80):7.3f}{np.median(metres):8.2f}"
            f"{np.mean(metres < 0.5):8.2f}{np.mean(metres < 1):7.2f}{np.median(signed):7.3f}"
            f"{ap[0.5]:17.1f}{ap[0.7]:7.1f}"
        )


if __name__ == "__main__":
    main()
