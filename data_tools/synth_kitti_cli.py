"""``synth-kitti``: KITTI-format frames with exact ground truth and noisy fitter inputs.

Layout under OUT:

    training/image_2/<id>.png        1242 x 375 RGB
    training/calib/<id>.txt          KITTI calibration (P0-P3, R0_rect, Tr_velo_to_cam)
    training/label_2/<id>.txt        ground truth computed from the render
    training/depth/<id>.png          monocular depth estimate (uint16, metres x 256, 0 invalid)
    training/depth/preview/<id>.png  the same in colour for a person (near yellow, far purple)
    training/depth_gt/<id>.png       exact depth, same encoding
    training/detections/<id>.npz     masks (N, H, W) bool, boxes (N, 4) x1 y1 x2 y2, scores (N,)
    training/detections.json         the same as a COCO results list (RLE masks, category 3)
    training/label_models.json       {frame id: the car model id of each label row (null: DontCare)}
    ImageSets/val.txt                the frame ids
    synth_summary.json               settings and the measured depth abs-rel

Pass ``--kitti-root OUT/training --detections OUT/training/detections.json --depth
OUT/training/depth`` to ``fit-kitti``.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from .command_line import (
    CommandParser,
    CommandError,
    atomic_write,
    atomic_write_bytes,
    command,
    config_file,
    writable_folder,
)
from .config_file import read_yaml
from .noise import DEPTH_FAMILY, PRESETS

import numpy as np
from tqdm import tqdm


def depth_to_png(depth: np.ndarray) -> np.ndarray:
    """(H, W) float metres -> uint16 KITTI depth (metres x 256, 0 invalid, clipped at 255.99 m)."""
    encoded = np.round(np.clip(depth, 0, 65535 / 256.0) * 256.0)
    encoded[depth <= 0] = 0
    return encoded.astype(np.uint16)


def png_to_depth(encoded: np.ndarray) -> np.ndarray:
    return encoded.astype(np.float32) / 256.0


def depth_preview(depth: np.ndarray, near: float = 3.0, far: float = 80.0) -> np.ndarray:
    """(H, W) metres (0 invalid) -> (H, W, 3) uint8 RGB for a person: inverse depth between
    ``near`` and ``far`` through a perceptual colour map (near yellow, far dark purple), black
    where there is no depth. Sparse LiDAR points are grown to 3 x 3 so they can be seen."""
    import cv2

    valid = depth > 0
    if valid.mean() < 0.2:  # sparse: let each point cover its neighbours (nearest wins)
        spread = cv2.erode(np.where(valid, depth, np.inf).astype(np.float32), np.ones((3, 3), np.uint8))
        depth, valid = np.where(np.isfinite(spread), spread, 0.0), np.isfinite(spread)
    with np.errstate(divide="ignore"):
        closeness = (1 / np.clip(depth, near, far) - 1 / far) / (1 / near - 1 / far)
    colour = cv2.applyColorMap(np.round(255 * np.clip(closeness, 0, 1)).astype(np.uint8), cv2.COLORMAP_VIRIDIS)[
        ..., ::-1
    ]
    return np.where(valid[..., None], colour, 0).astype(np.uint8)


def _png(image: np.ndarray) -> bytes:
    import cv2

    ok, data = cv2.imencode(".png", image[..., ::-1] if image.ndim == 3 else image)
    if not ok:
        raise RuntimeError("PNG encoding failed")
    return data.tobytes()


def coco_results(frame_id: str, masks: np.ndarray, boxes: np.ndarray, scores: np.ndarray) -> list[dict]:
    from pycocotools import mask as mask_utils

    out = []
    for mask, box, score in zip(masks, boxes, scores):
        rle = mask_utils.encode(np.asfortranarray(mask.astype(np.uint8)))
        out.append(
            {
                "image_id": int(frame_id),
                "category_id": 3,
                "score": float(score),
                "bbox": [float(box[0]), float(box[1]), float(box[2] - box[0]), float(box[3] - box[1])],
                "segmentation": {"size": [int(s) for s in rle["size"]], "counts": rle["counts"].decode("ascii")},
            }
        )
    return out


SUMMARY = "synth_summary.json"
MARKER = ".synth-kitti"  # written first, so an interrupted run's folder is still recognised as ours


def claim_output(out: Path) -> None:
    """synth-kitti owns its output folder: a folder it wrote before is cleaned of old frames
    (so no stale frame sits beside an index that no longer lists it); any other non-empty
    folder is refused, nothing in it is touched."""
    import shutil

    writable_folder(out, "--out")
    if any(out.iterdir()):
        if not (out / MARKER).is_file():
            raise CommandError(
                f"--out {out}: folder is not empty and was not written by synth-kitti; choose an empty or new folder"
            )
        for name in ("training", "ImageSets"):
            if (out / name).exists():
                shutil.rmtree(out / name)
        if (out / SUMMARY).exists():
            (out / SUMMARY).unlink()
    (out / MARKER).write_text("this folder is written by synth-kitti, which cleans it on the next run\n")


def _parser() -> argparse.ArgumentParser:
    parser = CommandParser(
        prog="synth-kitti", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--out", required=True, type=Path, help="output folder")
    parser.add_argument("--frames", type=int, default=20, help="number of frames (default 20)")
    parser.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    parser.add_argument(
        "--cars", type=Path, help="ShapeNet-layout car folder (default: 40 procedural cars made in OUT/cars)"
    )
    parser.add_argument(
        "--config",
        help="a shipped config by name (dense, size_cue) or a YAML with 'scene' and 'noise' sections overriding "
        "the defaults; configs/synth_kitti.yaml lists every field (unknown keys are errors)",
    )
    parser.add_argument(
        "--noise",
        default="default",
        choices=sorted(PRESETS),
        metavar="PRESET",
        help="imperfection preset: none, default (the default), harsh, rough-masks (default, with masks drawn "
        "on 28 x 28 cells across their box, as a Mask R-CNN head draws them, and outlines that wobble by 1.5 px), "
        "or one of the depth-robustness family "
        f"({', '.join(DEPTH_FAMILY)}: other depth error structures at about default's abs-rel, default detector)",
    )
    return parser


def _read_config(args) -> tuple:
    """(SceneConfig, NoiseConfig) from --noise and --config, or one-line ``CommandError``."""
    from .noise import noise_from_dict
    from .synth_kitti import scene_from_dict

    overrides = {}
    if args.config:
        args.config = config_file(args.config, "synth")
        try:
            overrides = read_yaml(args.config)
        except ValueError as error:
            raise CommandError(f"--config {error}") from None
        if not isinstance(overrides, dict) or set(overrides) - {"scene", "noise"}:
            raise CommandError(f"--config {args.config}: top-level keys must be 'scene' and 'noise'")
    try:
        return scene_from_dict(overrides.get("scene")), noise_from_dict(args.noise, overrides.get("noise"))
    except (TypeError, ValueError) as error:
        raise CommandError(f"--config {args.config}: {error}") from None


@command("synth-kitti")
def main(argv: list[str] | None = None) -> int:
    parser = _parser()
    args = parser.parse_args(argv)
    if args.frames < 1:
        parser.error(f"--frames must be >= 1, got {args.frames}")
    from .kitti import format_calibration, format_labels
    from .make_cars import write_car
    from .noise import abs_rel
    from .offscreen import OffscreenRenderer
    from .shapenet import CAR_SYNSET, iter_models, list_models
    from .synth_kitti import CALIBRATION, IMAGE_SIZE, label_kind, render_frame

    scene_config, noise = _read_config(args)

    def usable_models(root: Path) -> list:
        errors: list = []
        found = list(iter_models(list_models(root), errors))
        for model_id, reason in errors:
            print(f"skipping car model {reason}")
        if not found:
            parser.error(f"--cars {root}: no usable car models")
        return found

    # A given --cars folder is read before OUT is touched, so a folder without cars costs nothing.
    models = usable_models(args.cars) if args.cars is not None else None
    claim_output(args.out)
    cars_root = args.cars
    if cars_root is None:
        cars_root = args.out / "cars"
        for index in range(40):
            if not (
                cars_root / CAR_SYNSET / f"monodr{args.seed:04d}x{index:05d}" / "models" / "model_normalized.obj"
            ).is_file():
                write_car(cars_root, args.seed, index)
        models = usable_models(cars_root)
    kinds = []
    for model in models:
        info = Path(cars_root) / CAR_SYNSET / model.model_id / "models" / "model_normalized.json"
        body_type = json.loads(info.read_text()).get("type") if info.is_file() else None
        kinds.append(label_kind(body_type, model.metric_dimensions))

    training = args.out / "training"
    folders = {name: training / name for name in ("image_2", "calib", "label_2", "depth", "depth_gt", "detections")}
    for folder in folders.values():
        folder.mkdir(parents=True, exist_ok=True)
    (folders["depth"] / "preview").mkdir()
    (args.out / "ImageSets").mkdir(parents=True, exist_ok=True)
    ids = [f"{i:06d}" for i in range(args.frames)]
    coco: list = []
    label_models: dict = {}
    errors_rel = []
    for index, frame_id in enumerate(tqdm(ids, desc="synth-kitti", unit="frame")):
        rng = np.random.default_rng([args.seed, index])
        # Fresh OSMesa contexts every frame (about 10 ms): a long-lived pair grows by some
        # 170 MB a frame, memory the GL side never gives back, and ran out of 24 GiB at
        # frame 145 of a 200-frame set.
        with OffscreenRenderer(IMAGE_SIZE) as renderer, OffscreenRenderer(IMAGE_SIZE) as solo:
            frame = render_frame(models, kinds, rng, scene_config, noise, renderer, solo)
        atomic_write_bytes(folders["image_2"] / f"{frame_id}.png", _png(frame.image))
        atomic_write_bytes(folders["depth_gt"] / f"{frame_id}.png", _png(depth_to_png(frame.depth_gt)))
        atomic_write_bytes(folders["depth"] / f"{frame_id}.png", _png(depth_to_png(frame.depth)))
        atomic_write_bytes(folders["depth"] / "preview" / f"{frame_id}.png", _png(depth_preview(frame.depth)))
        atomic_write_bytes(folders["calib"] / f"{frame_id}.txt", format_calibration(CALIBRATION).encode())
        atomic_write_bytes(folders["label_2"] / f"{frame_id}.txt", format_labels(frame.labels).encode())
        atomic_write(
            folders["detections"] / f"{frame_id}.npz",
            lambda handle: np.savez_compressed(handle, masks=frame.masks, boxes=frame.boxes, scores=frame.scores),
        )
        coco += coco_results(frame_id, frame.masks, frame.boxes, frame.scores)
        label_models[frame_id] = list(frame.label_models)
        errors_rel.append(abs_rel(frame.depth, frame.depth_gt))
    atomic_write_bytes(training / "detections.json", json.dumps(coco).encode())
    atomic_write_bytes(training / "label_models.json", json.dumps(label_models, indent=0).encode())
    atomic_write_bytes(args.out / "ImageSets" / "val.txt", "".join(f"{i}\n" for i in ids).encode())
    summary = {
        "frames": args.frames,
        "seed": args.seed,
        "noise": args.noise,
        "depth_abs_rel": float(np.mean(errors_rel)),
        "cars": str(cars_root),
        "car_models": len(models),
    }
    atomic_write_bytes(args.out / SUMMARY, json.dumps(summary, indent=1).encode())
    print(
        f"{args.frames} frames in {training}; depth abs-rel of the estimate vs depth_gt: {summary['depth_abs_rel']:.3f}"
    )
    print(
        f"fitter inputs: --kitti-root {training} --detections {training / 'detections.json'} --depth {folders['depth']}"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
