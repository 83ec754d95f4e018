"""fit-kitti's configs on real KITTI frames: where each puts the labelled cars.

For each frame of ``--kitti`` (default ``../shared/kitti_sample/training``): the real image, the
depth from its velodyne scan (as ``lidar-depth`` writes it, nearly exact where it has points),
and as detections the masks of real CAD cars (``--cars``, default ``../shared/meshes/gazebo_cars``,
taken in turn) drawn at every labelled Car's pose and size, nearer cars over farther ones. Each
config (``--configs``, shipped names or YAML paths; ``--set`` changes keys of all) fits the
frame, and each labelled car under ``--max-depth`` metres (default 80) is compared with the fit
of its own detection; the cells give its z, its centre error and the depth map's calibration
ratio at it. The table ends with each config's cars, how many it fitted at all (cars the image
cuts included), how many within 3 m, and its median centre error.

These frames are few (six frames, five labelled cars): they show behaviour on real roads, and
are not for tuning constants. Most of their cars stand 30-60 m away.

    PYOPENGL_PLATFORM=osmesa .venv/bin/python benchmarks/bench_real_frames.py [--configs fit kitti] [--set steps=100]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from configs import by_name  # noqa: E402
from data_tools.kitti import read_calibration, read_labels  # noqa: E402
from data_tools.lidar_depth_cli import lidar_depth  # noqa: E402
from data_tools.shapenet import list_models, load_model  # noqa: E402
from fit.config import load_fit_config  # noqa: E402
from fit.evidence.inputs import Detections, FrameInputs, read_image  # noqa: E402
from fit.fitter import fit_frame  # noqa: E402
from prior.weights import load_decoder  # noqa: E402


def car_points(model, dims: np.ndarray, location: np.ndarray, ry: float) -> tuple[np.ndarray, np.ndarray]:
    """The model's vertices (V, 3) in the camera frame at a KITTI pose (bottom centre, h w l, ry)
    and its faces (F, 3): its canonical box (x forward, y down, z left) scaled to (l, h, w)."""
    verts, faces, offset = [], [], 0
    for mesh in model.meshes:
        verts.append(np.asarray(mesh.vertices, dtype=np.float64))
        faces.append(np.asarray(mesh.faces, dtype=np.int64) + offset)
        offset += len(mesh.vertices)
    verts, faces = np.concatenate(verts), np.concatenate(faces)
    low, high = model.bounds
    unit = (verts - (low + high) / 2) / (high - low)  # each axis to [-0.5, 0.5]
    scaled = unit * np.array([dims[2], dims[0], dims[1]]) - np.array([0.0, 0.5 * dims[0], 0.0])
    c, s = np.cos(ry), np.sin(ry)
    turn = np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])
    return scaled @ turn.T + location, faces


def label_masks(labels, models, P2: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """(N, H, W) bool masks of the labels' cars, each drawn as ``models[k % len(models)]``;
    a nearer car hides a farther one."""
    height, width = size
    owner = np.full(size, -1)
    for k in np.argsort(-labels.location[:, 2]):  # far to near: the near car is drawn last
        model = models[k % len(models)]
        verts, faces = car_points(model, labels.dimensions[k], labels.location[k], labels.rotation_y[k])
        front = verts[:, 2] > 0.3
        uvw = np.c_[verts, np.ones(len(verts))] @ P2.T
        uv = uvw[:, :2] / np.maximum(uvw[:, 2:], 1e-6)
        drawn = np.zeros(size, np.uint8)
        keep = front[faces].all(axis=1)
        polygons = np.round(uv[faces[keep]] * 8).astype(np.int32)  # 3 bits of sub-pixel precision
        cv2.fillPoly(drawn, list(polygons), 1, lineType=cv2.LINE_8, shift=3)
        owner[drawn > 0] = k
    if not len(labels.location):
        return np.zeros((0, *size), bool)
    return np.stack([owner == k for k in range(len(labels.location))])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--kitti", type=Path, default=ROOT.parent / "shared" / "kitti_sample" / "training")
    parser.add_argument("--cars", type=Path, default=ROOT.parent / "shared" / "meshes" / "gazebo_cars")
    parser.add_argument("--configs", nargs="+", default=["fit", "kitti"])
    parser.add_argument("--set", nargs="*", default=[], metavar="KEY=VALUE", help="applied to every config")
    parser.add_argument("--max-depth", type=float, default=80.0)
    args = parser.parse_args()
    if not (args.kitti / "velodyne").is_dir():
        raise SystemExit(f"--kitti must be a KITTI training folder with velodyne/, got {args.kitti}")
    from data_tools.config_file import parse_overrides

    models = [load_model(path) for path in list_models(args.cars)]
    decoder = load_decoder()
    configs = {}
    for name in args.configs:
        path = by_name(name, "fit") or Path(name)
        configs[name] = load_fit_config(path, parse_overrides(args.set))
    rows = {name: [] for name in configs}
    print(f"{'frame':>6s} {'car':>3s} {'true z':>7s} " + " ".join(f"{n[-10:] + ' z/err/ratio':>22s}" for n in configs))
    for path in sorted((args.kitti / "label_2").glob("*.txt")):
        frame = path.stem
        velodyne = args.kitti / "velodyne" / f"{frame}.bin"
        labels = read_labels(path)
        labels = labels.select(labels.type == "Car") if len(labels) else labels
        if not len(labels) or not velodyne.is_file():
            continue
        calib = read_calibration(args.kitti / "calib" / f"{frame}.txt")
        image = read_image(args.kitti / "image_2" / f"{frame}.png")
        size = image.shape[:2]
        depth = lidar_depth(np.fromfile(velodyne, np.float32).reshape(-1, 4), calib, size)
        masks = label_masks(labels, models, calib.P2, size)
        seen = [k for k in range(len(masks)) if masks[k].sum() >= 20]
        boxes = []
        for k in seen:
            v, u = np.nonzero(masks[k])
            boxes.append([u.min() - 0.5, v.min() - 0.5, u.max() + 0.5, v.max() + 0.5])
        detections = Detections(masks[seen], np.array(boxes).reshape(-1, 4), np.full(len(seen), 0.9))
        inputs = FrameInputs(frame, image, calib, detections, depth)
        fits = {name: fit_frame(inputs, decoder, config) for name, config in configs.items()}
        for position, k in enumerate(seen):
            z = labels.location[k, 2]
            if z >= args.max_depth:
                continue
            cells = []
            for name, fit in fits.items():
                car = next((c for c in fit.cars if c.detection == position), None)
                if car is None:
                    rows[name].append(np.nan)
                    cells.append(f"{'not fitted':>22s}")
                    continue
                error = float(np.linalg.norm(np.array(car.location) - labels.location[k]))
                rows[name].append(error)
                cut = "cut " if car.truncated else ""
                cells.append(f"{cut + f'{car.location[2]:5.1f} / {error:4.2f} / {car.depth_ratio:4.2f}':>22s}")
            print(f"{frame:>6s} {k:3d} {z:7.1f} " + " ".join(cells))
    print(f"\n{'config':24s} {'cars':>5s} {'fitted':>7s} {'within 3 m':>11s} {'median centre error':>20s}")
    for name, errors in rows.items():
        errors = np.array(errors)
        fitted = np.isfinite(errors)
        median = float(np.median(errors[fitted])) if fitted.any() else float("nan")
        within = int((errors[fitted] < 3).sum())
        print(f"{name[:24]:24s} {len(errors):5d} {int(fitted.sum()):7d} {within:11d} {median:19.2f}m")


if __name__ == "__main__":
    main()
