"""Where the road is under each car: a level road ``camera_height`` down, or ``fit_road_plane``.

``depth_calibration: road`` and ``ground_weight`` both put a car's bottom on a road plane. This
measures, at every labelled car, how far the label's bottom centre lies from each plane
(``|normal . X - camera_height|``, metres):

- real KITTI frames (``--kitti``, default ``../shared/kitti_sample/training``) with the depth
  from their velodyne scans (as ``lidar-depth`` writes it) and the labelled 2D boxes as masks,
  the map also scaled by 0.9 and 1.1 (a monocular map's scale error: the fitted normal should
  not move);
- a ``synth-kitti`` set (``--synth``), whose road is level, so whatever the fitted plane adds
  there is the depth noise's doing; its detections are the masks.

    .venv/bin/python benchmarks/bench_road_plane.py [--kitti DIR] [--synth SYNTH_DIR] [--frames 40]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from data_tools.kitti import read_calibration, read_frame_ids, read_labels  # noqa: E402
from data_tools.lidar_depth_cli import lidar_depth  # noqa: E402
from fit.evidence.inputs import load_frame, read_image  # noqa: E402
from fit.objective.losses import ground_loss  # noqa: E402
from fit.evidence.road import LEVEL, fit_road_plane  # noqa: E402


def distances(location: np.ndarray, normal, camera_height: float) -> np.ndarray:
    """(N,) metres from the plane: the fitter's own L_g."""
    return ground_loss(
        torch.from_numpy(location.reshape(-1, 3)), camera_height, torch.tensor(normal, dtype=torch.float64)
    ).numpy()


def box_masks(boxes: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    masks = np.zeros((len(boxes), *size), bool)
    for index, (x0, y0, x1, y1) in enumerate(np.round(boxes).astype(int)):
        masks[index, max(y0, 0) : y1 + 1, max(x0, 0) : x1 + 1] = True
    return masks


def summary(name: str, level: list, fitted: list, tilts: list) -> None:
    level, fitted = np.concatenate(level), np.concatenate(fitted)
    print(
        f"{name:34s}{len(level):6d}{np.median(level):14.2f}{np.percentile(level, 80):7.2f}{np.median(fitted):15.2f}"
        f"{np.percentile(fitted, 80):7.2f}{np.median(tilts):9.2f}"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--kitti", type=Path, default=ROOT.parent / "shared" / "kitti_sample" / "training")
    parser.add_argument("--synth", type=Path, help="synth-kitti output folder")
    parser.add_argument("--frames", type=int, default=40)
    parser.add_argument("--camera-height", type=float, default=1.65)
    args = parser.parse_args()
    h = args.camera_height
    print(
        f"{'frames':34s}{'cars':>6s}{'level median':>14s}{'p80':>7s}{'fitted median':>15s}{'p80':>7s}{'tilt deg':>9s}"
    )
    if (args.kitti / "velodyne").is_dir():
        for scale in (1.0, 0.9, 1.1):
            level, fitted, tilts = [], [], []
            for path in sorted((args.kitti / "velodyne").glob("*.bin")):
                calib = read_calibration(args.kitti / "calib" / f"{path.stem}.txt")
                size = read_image(args.kitti / "image_2" / f"{path.stem}.png").shape[:2]
                depth = scale * lidar_depth(np.fromfile(path, dtype=np.float32).reshape(-1, 4), calib, size)
                labels = read_labels(args.kitti / "label_2" / f"{path.stem}.txt")
                plane = fit_road_plane(depth, box_masks(labels.bbox[labels.type != "DontCare"], size), calib.P2, h)
                tilts.append(np.degrees(np.arccos(plane.normal[1])))
                cars = labels.location[labels.type == "Car"]
                level.append(distances(cars, LEVEL, h))
                fitted.append(distances(cars, plane.normal, h))
            summary(f"KITTI, LiDAR depth x {scale}", level, fitted, tilts)
    if args.synth:
        training = args.synth / "training"
        level, fitted, tilts = [], [], []
        for frame_id in read_frame_ids(args.synth / "ImageSets" / "val.txt")[: args.frames]:
            inputs = load_frame(training, frame_id, training / "detections.json", training / "depth")
            plane = fit_road_plane(inputs.depth, inputs.detections.masks, inputs.calib.P2, h)
            tilts.append(np.degrees(np.arccos(plane.normal[1])))
            labels = read_labels(training / "label_2" / f"{frame_id}.txt")
            cars = labels.location[labels.type == "Car"]
            level.append(distances(cars, LEVEL, h))
            fitted.append(distances(cars, plane.normal, h))
        summary(f"synth-kitti {args.synth.name}", level, fitted, tilts)


if __name__ == "__main__":
    main()
