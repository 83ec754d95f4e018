"""``lidar-depth``: KITTI depth PNGs from the velodyne scans (sparse, metres x 256, 0 = none).

Each point of ``velodyne/<id>.bin`` (float32 x y z reflectance) is moved into the rectified
camera frame (``R0_rect @ Tr_velo_to_cam``), projected through the full ``P2`` onto image_2,
and written at its pixel; where several points fall on one pixel the nearest wins. Points
behind the camera (z < 0.5 m) or outside the image are dropped. The image size is read from
``image_2/<id>.png``. Output: ``OUT/<id>.png``, written atomically, so reruns resume, and
``OUT/preview/<id>.png``, the same in colour for a person (near yellow, far purple).

A frame that cannot be read (no image, a scan that is not float32 x 4, a bad calibration) is
skipped and recorded in ``OUT/errors.jsonl`` (one ``{"frame", "error"}`` line each, rewritten
every run), as ``fit-kitti`` does; the command then exits 1. Bad arguments stop it before it
writes anything.

Example:
  lidar-depth --kitti-root KITTI/object/training --out KITTI/object/training/depth_lidar
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from .command_line import (
    CommandParser,
    CommandError,
    atomic_write_bytes,
    atomic_write_text,
    check_output_folder,
    command,
    existing_folder,
)


def lidar_depth(points: np.ndarray, calib, image_size: tuple[int, int]) -> np.ndarray:
    """(N, >=3) velodyne points -> (H, W) float32 depth in metres (camera z), 0 where no point."""
    height, width = image_size
    camera = calib.velo_to_rect(points[:, :3].astype(np.float64))
    camera = camera[camera[:, 2] > 0.5]
    uv = calib.project_rect(camera)
    cols, rows = np.round(uv[:, 0]).astype(np.int64), np.round(uv[:, 1]).astype(np.int64)
    inside = (cols >= 0) & (cols < width) & (rows >= 0) & (rows < height)
    cols, rows, z = cols[inside], rows[inside], camera[inside, 2]
    depth = np.full(height * width, np.inf)
    np.minimum.at(depth, rows * width + cols, z)
    depth[~np.isfinite(depth)] = 0.0
    return depth.reshape(height, width).astype(np.float32)


@command("lidar-depth")
def main(argv: list[str] | None = None) -> int:
    parser = CommandParser(
        prog="lidar-depth", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--kitti-root", type=Path, required=True, help="folder with velodyne/, calib/ and image_2/")
    parser.add_argument("--out", type=Path, required=True, help="output folder of <id>.png depth maps")
    args = parser.parse_args(argv)
    import cv2
    from tqdm import tqdm

    from .kitti import KittiFormatError, read_calibration
    from .synth_kitti_cli import depth_preview, depth_to_png

    existing_folder(args.kitti_root / "velodyne", "--kitti-root")
    frames = sorted(p.stem for p in (args.kitti_root / "velodyne").glob("*.bin"))
    if not frames:
        raise CommandError(f"--kitti-root {args.kitti_root}: velodyne/ holds no .bin scans")
    out = check_output_folder(args.out, "--out")
    (out / "preview").mkdir(parents=True, exist_ok=True)
    written, failed = 0, {}
    for frame in tqdm(frames, desc="lidar-depth", unit="frame"):
        target = out / f"{frame}.png"
        if target.is_file():
            continue
        image_path = args.kitti_root / "image_2" / f"{frame}.png"
        scan_path = args.kitti_root / "velodyne" / f"{frame}.bin"
        image = cv2.imread(str(image_path), cv2.IMREAD_UNCHANGED)
        if image is None:
            failed[frame] = f"{image_path}: missing or not an image"
            continue
        raw = np.fromfile(scan_path, dtype=np.float32)
        if raw.size % 4:
            failed[frame] = f"{scan_path}: not a KITTI scan (float32 x 4 per point)"
            continue
        try:
            calib = read_calibration(args.kitti_root / "calib" / f"{frame}.txt")
        except (KittiFormatError, OSError) as error:
            failed[frame] = (
                str(error).splitlines()[0]
                if isinstance(error, KittiFormatError)
                else f"{error.filename}: {error.strerror}"
            )
            continue
        depth = lidar_depth(raw.reshape(-1, 4), calib, image.shape[:2])
        ok, data = cv2.imencode(".png", depth_to_png(depth))
        atomic_write_bytes(target, data.tobytes())
        ok, data = cv2.imencode(".png", depth_preview(depth)[..., ::-1])
        atomic_write_bytes(out / "preview" / f"{frame}.png", data.tobytes())
        written += 1
    atomic_write_text(
        out / "errors.jsonl", "".join(json.dumps({"frame": f, "error": e}) + "\n" for f, e in sorted(failed.items()))
    )
    print(
        f"{written} depth maps written to {out} ({len(frames) - written - len(failed)} already there, {len(failed)} "
        "failed)"
    )
    if failed:
        print(f"lidar-depth: {len(failed)} frames skipped, reasons in {out / 'errors.jsonl'}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
