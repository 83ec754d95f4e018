"""Depth at real KITTI cars from the road: the band ratio and the mask's rows, level or fitted road.

Real roads are not the flat plane that ``depth_calibration`` assumes. For every unoccluded,
untruncated labelled car of real KITTI frames (``--kitti``, default
``../shared/kitti_sample/training``), with the depth from the frame's velodyne scan (as
``lidar-depth`` writes it, nearly exact where it has points) and the labelled 2D boxes as
masks, this prints each depth's error against the label's (the box centre's z):

- the LiDAR map's median in the box (no road at all), and that divided by the band's road ratio
  (``fit.evidence.road.road_ratios``, what ``road`` does);
- the contact and the silhouette depth (``fit.evidence.road.contact_depths``, ``silhouette_depths`` with
  the label's own height), what ``road+contact`` weighs against the map;

each on the level road ``camera_height`` down and on ``fit_road_plane``'s fitted plane.

    .venv/bin/python benchmarks/bench_real_depths.py [--kitti DIR]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from data_tools.kitti import read_calibration, read_labels  # noqa: E402
from data_tools.lidar_depth_cli import lidar_depth  # noqa: E402
from fit.evidence.inputs import read_image  # noqa: E402
from fit.evidence.road import LEVEL, contact_depths, fit_road_plane, road_ratios, silhouette_depths  # noqa: E402

sys.path.insert(0, str(ROOT / "benchmarks"))
from bench_road_plane import box_masks  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--kitti", type=Path, default=ROOT.parent / "shared" / "kitti_sample" / "training")
    parser.add_argument("--camera-height", type=float, default=1.65)
    args = parser.parse_args()
    if not (args.kitti / "label_2").is_dir():
        raise SystemExit(f"--kitti must be a KITTI training folder with label_2/, got {args.kitti}")
    print(f"{'frame':>6s} {'z (m)':>6s} {'road':>7s} {'map':>7s} {'band':>7s} {'contact':>8s} {'silhouette':>11s}")
    errors = {}
    for path in sorted((args.kitti / "label_2").glob("*.txt")):
        labels = read_labels(path)
        cars = labels.select(labels.type == "Car")
        velodyne = args.kitti / "velodyne" / f"{path.stem}.bin"
        if not len(cars.bbox) or not velodyne.is_file():
            continue
        calib = read_calibration(args.kitti / "calib" / f"{path.stem}.txt")
        size = read_image(args.kitti / "image_2" / f"{path.stem}.png").shape[:2]
        masks = box_masks(cars.bbox, size)
        depth = lidar_depth(np.fromfile(velodyne, np.float32).reshape(-1, 4), calib, size)
        own = np.arange(len(cars.bbox))
        fitted = fit_road_plane(depth, masks, calib.P2, args.camera_height).normal
        for road, normal in (("level", LEVEL), ("fitted", fitted)):
            ratios = road_ratios(depth, masks, cars.bbox, calib.P2, args.camera_height, normal=normal)
            contact = contact_depths(masks, own, calib.P2, args.camera_height, normal)
            silhouette = silhouette_depths(masks, own, calib.P2, cars.dimensions[:, 0], args.camera_height, normal)
            for k in own:
                values = depth[masks[k] & (depth > 0)]
                if cars.occluded[k] or cars.truncated[k] or values.size == 0:
                    continue
                z, median = cars.location[k, 2], float(np.median(values))
                row = {
                    "map": median / z - 1,
                    "band": median / ratios[k] / z - 1,
                    "contact": contact[k] / z - 1,
                    "silhouette": silhouette[k] / z - 1,
                }
                for name, value in row.items():
                    errors.setdefault((road, name), []).append(value)
                print(
                    f"{path.stem:>6s} {z:6.1f} {road:>7s} "
                    + " ".join(f"{100 * v:+{w}.1f}%" for v, w in zip(row.values(), (6, 6, 7, 10)))
                )
    print("median |error|:")
    for road in ("level", "fitted"):
        print(
            f"  {road:7s} "
            + "  ".join(
                f"{n} {100 * np.nanmedian(np.abs(errors[(road, n)])):.1f} %"
                for n in ("map", "band", "contact", "silhouette")
            )
        )


if __name__ == "__main__":
    main()
