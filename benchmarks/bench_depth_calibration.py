"""How far off a depth map is at the cars, and what the fitter's depth calibrations leave of it.

For every unoccluded, untruncated car of a ``synth-kitti`` set: the median of the observed depth
(``training/depth``) over the car's visible pixels (from ``depth_gt``), against the same median
of the exact depth: raw; divided by the car's road ratio (``fit.evidence.road.road_ratios``, with the
frame's detections as the masks, as fit-kitti calls it); from the car's mask alone, its road
contact (``fit.evidence.road.contact_depths``) and that blended with its silhouette depth
(``fit.evidence.road.ground_depths`` with the size cue's heights); and as ``depth_calibration:
road+contact`` blends the road ratio with the mask's depth (``fit.evidence.road.blend_contacts``, the
map's error ``hypot(contact_map_sigma, band_spreads)``): the contact only, the silhouette with
the mean height, and the silhouette with the size cue's heights (the fitter's). Prints the
median and 80th percentile relative error, the median error in metres, the share of cars within
0.5 m and 1 m, the signed median (bias), plus the bound it puts on 3D AP: the ground-truth boxes
moved along their rays to each depth estimate (everything else exact) and evaluated with
eval-kitti's code.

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
from fit.evaluation.box_overlap import image_overlap  # noqa: E402
from fit.evidence.inputs import load_frame  # noqa: E402
from fit.evaluation.kitti_eval import evaluate  # noqa: E402
from fit.evidence.road import band_spreads, blend_contacts, ground_depths, road_ratios  # noqa: E402
from fit.cues.size import cue_sizes, size_net  # noqa: E402
from fit.cues.size_net import MEAN_SIZE  # noqa: E402

FLOOR = 0.01  # contact_map_sigma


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
        "contact and silhouette",
        "road+contact, contact only",
        "road+contact, mean height",
        "road+contact, size cue heights",
    ]
    errors = {name: [] for name in names}
    distances = []
    gt_all = {}
    moved = {name: {} for name in errors}
    net = size_net("bundled", "cpu")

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
        map_sigma = np.hypot(FLOOR, band_spreads(inputs.depth, masks, cars.bbox, P2, args.camera_height))
        grounds, blended = {}, {}
        if found.size:
            own = matched[found]
            cue = cue_sizes(inputs, [int(d) for d in own], net)
            heights = {
                "contact only": (None, 0.09),
                "mean height": (np.full(len(own), MEAN_SIZE[0]), 0.14 / MEAN_SIZE[0]),
                "size cue heights": (cue.dims[:, 0].numpy(), cue.sigma[:, 0].numpy()),
            }
            for key, (height, sigma) in heights.items():
                grounds[key] = ground_depths(masks, own, P2, height, sigma, args.camera_height)
                blended[key] = ratios.copy()
                blended[key][found] = blend_contacts(
                    ratios[found], inputs.depth, masks, own, grounds[key], map_sigma[found]
                )
        locations = {name: cars.location.copy() for name in errors}
        for j, k in enumerate(found):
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

            def on_ground(key):
                value = grounds[key].depth[j]
                return value if np.isfinite(value) else road

            estimates = [
                observed,
                road,
                on_ground("contact only"),
                on_ground("size cue heights"),
                *(observed / blended[key][k] for key in ("contact only", "mean height", "size cue heights")),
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
