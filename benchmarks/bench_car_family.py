"""How close the procedural car family (``make-cars``) comes to real cars.

For each real car: the best silhouette IoU over ``--count`` procedural cars, each centred and
scaled per axis to the real car's extent (as the fitter scales a decoded mesh to its fitted
dimensions), averaged over 6 views: azimuths evenly spaced with +-20 deg jitter, elevation
10-20 deg, the camera at twice the car's length (8 m for a 4 m car), f = 1.5 x 96 px, 96 x 96
images, hard coverage of the double-sided mesh drawn by monodr's renderer.

Prints per-car figures (best IoU, the matching car's type and index, the best of each type),
the mean, and writes a figure of overlays: the real car in green, its best match in magenta,
where both cover in white.

    PYOPENGL_PLATFORM=osmesa .venv/bin/python benchmarks/bench_car_family.py \
        [--real ../shared/meshes/gazebo_cars/{hatchback,pickup,prius_hybrid,suv}] \
        [--count 200] [--seed 0] [--figure outputs/car_family.png]
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time
from pathlib import Path

import numpy as np
import torch
import trimesh

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from data_tools.procedural_car import random_car  # noqa: E402
from data_tools.shapenet import load_model  # noqa: E402
from data_tools.views import look_at  # noqa: E402
from fit.parameters import normalise_extent  # noqa: E402
from prior.train import object_to_camera  # noqa: E402
from prior.render.rasterize import RasterSettings, rasterize  # noqa: E402

SIZE = 96
SHARED = Path(os.environ.get("MONODR_SHARED", Path(__file__).resolve().parents[2] / "shared"))
GAZEBO = ("hatchback", "pickup", "prius_hybrid", "suv")
# Build frame (x forward, y up, z right) -> canonical (x forward, y down, z left): a rotation.
BUILD_TO_CANONICAL = np.diag([1.0, -1.0, -1.0])


def procedural_family(count: int, seed: int) -> tuple[np.ndarray, np.ndarray, list[str]]:
    """``count`` cars of ``make-cars --seed SEED``: verts (count, V, 3) unit-box canonical,
    their shared faces (F, 3) and their types. Every car of the family has the same topology."""
    verts, types, faces = [], [], None
    for index in range(count):
        params, mesh = random_car(seed * 1_000_003 + index)
        # make-cars writes ShapeNet v2 axes (x, y, z)_v2 = (z, y, -x)_build; undo that.
        v2 = np.asarray(mesh.vertices)
        build = np.stack([-v2[:, 2], v2[:, 1], v2[:, 0]], 1)
        if faces is None:
            faces = np.asarray(mesh.faces)
        elif len(mesh.faces) != len(faces) or not np.array_equal(mesh.faces, faces):
            raise RuntimeError("procedural cars no longer share one topology; batch them one at a time")
        verts.append(build @ BUILD_TO_CANONICAL.T)
        types.append(params.car_type)
    return normalise_extent(torch.tensor(np.stack(verts))).numpy(), faces, types


def real_car(folder: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A real model: (V, 3) canonical verts in metres centred on its box, (F, 3) faces, its (l, h, w)."""
    model = load_model(folder)
    mesh = trimesh.util.concatenate(list(model.meshes))
    extent_lhw = model.metric_dimensions[[2, 0, 1]]
    unit = normalise_extent(torch.tensor(np.asarray(mesh.vertices))[None])[0].numpy()
    return unit * extent_lhw, np.asarray(mesh.faces), extent_lhw


def cameras(length: float, rng: np.random.Generator, views: int = 6) -> tuple[torch.Tensor, torch.Tensor]:
    """(views, 4, 4) float64 world_to_camera and the shared (3, 3) K."""
    poses = []
    for i in range(views):
        azimuth = 360.0 * i / views + rng.uniform(-20, 20)
        poses.append(look_at(azimuth, rng.uniform(10, 20), 2.0 * length))
    f, c = 1.5 * SIZE, (SIZE - 1) / 2
    K = torch.tensor([[f, 0, c], [0, f, c], [0, 0, 1]], dtype=torch.float32)
    return torch.tensor(np.stack(poses), dtype=torch.float32), K


def coverage(verts: torch.Tensor, faces: torch.Tensor, poses: torch.Tensor, K: torch.Tensor) -> torch.Tensor:
    """verts (B, V, 3) object frame, poses (P, 4, 4) -> (B, P, H, W) bool hard coverage."""
    batch, views = verts.shape[0], poses.shape[0]
    camera = object_to_camera(verts.repeat_interleave(views, 0), poses.repeat(batch, 1, 1), torch.ones(batch * views))
    fragments = rasterize(
        camera, faces, K.expand(batch * views, 3, 3).contiguous(), (SIZE, SIZE), RasterSettings(double_sided=True)
    )
    return fragments.covered.reshape(batch, views, SIZE, SIZE)


def best_matches(family: np.ndarray, faces: np.ndarray, real: tuple, rng: np.random.Generator, chunk: int = 25):
    """Mean-over-views IoU of every family car against one real car: (count,) and the masks."""
    real_verts, real_faces, extent = real
    poses, K = cameras(float(extent[0]), rng)
    with torch.no_grad():
        target = coverage(torch.tensor(real_verts[None], dtype=torch.float32), torch.tensor(real_faces), poses, K)[0]
        scaled = torch.tensor(family * extent, dtype=torch.float32)
        faces_t = torch.tensor(faces)
        ious, masks = [], []
        for start in range(0, len(scaled), chunk):
            cover = coverage(scaled[start : start + chunk], faces_t, poses, K)
            inter = (cover & target).flatten(2).sum(-1).float()
            union = (cover | target).flatten(2).sum(-1).float().clamp_min(1)
            ious.append((inter / union).mean(1))
            masks.append(cover)
    ious = torch.cat(ious).numpy()
    return ious, target.numpy(), torch.cat(masks)[int(ious.argmax())].numpy()


def overlay_figure(rows: list[tuple[str, float, np.ndarray, np.ndarray]], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    views = rows[0][2].shape[0]
    fig, axes = plt.subplots(len(rows), views, figsize=(1.6 * views, 1.7 * len(rows)), squeeze=False)
    for r, (name, iou, target, match) in enumerate(rows):
        for v in range(views):
            image = np.zeros((SIZE, SIZE, 3))
            image[..., 1] = target[v]
            image[..., 0] = image[..., 2] = match[v]
            image[target[v] & match[v]] = 1.0
            axes[r, v].imshow(image)
            axes[r, v].set_xticks([])
            axes[r, v].set_yticks([])
        axes[r, 0].set_ylabel(f"{name}\n{iou:.3f}", fontsize=8)
    fig.suptitle("real car (green) vs best procedural match (magenta); both: white", fontsize=9)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)
    plt.close(fig)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--real", type=Path, nargs="*", default=[SHARED / "meshes" / "gazebo_cars" / n for n in GAZEBO])
    parser.add_argument("--count", type=int, default=200)
    parser.add_argument("--seed", type=int, default=0, help="make-cars seed of the family")
    parser.add_argument("--figure", type=Path, default=Path("outputs/car_family.png"))
    args = parser.parse_args()
    torch.set_num_threads(min(2, os.cpu_count() or 1))
    start = time.perf_counter()
    family, faces, types = procedural_family(args.count, args.seed)
    made = time.perf_counter() - start
    rows, best = [], []
    kinds = sorted(set(types))
    print(f"{args.count} procedural cars (seed {args.seed}, {len(faces)} faces each) made in {made:.1f} s")
    print(f"{'real car':<14} {'best IoU':>8}  {'match':<16} " + " ".join(f"{k[:7]:>7}" for k in kinds))
    for folder in args.real:
        rng = np.random.default_rng(0)  # the same views for every family version
        ious, target, match = best_matches(family, faces, real_car(folder), rng)
        index = int(ious.argmax())
        per_type = [max((i for i, t in zip(ious, types) if t == k), default=math.nan) for k in kinds]
        print(
            f"{folder.name:<14} {ious[index]:8.3f}  {types[index] + ' #' + str(index):<16} "
            + " ".join(f"{v:7.3f}" for v in per_type)
        )
        rows.append((folder.name, float(ious[index]), target, match))
        best.append(float(ious[index]))
    print(f"{'mean':<14} {np.mean(best):8.3f}   ({time.perf_counter() - start:.0f} s)")
    overlay_figure(rows, args.figure)
    print(f"figure: {args.figure}")


if __name__ == "__main__":
    main()
