"""One frame's inputs to the fitter: image, calibration, 2D detections and a depth map.

Layouts accepted (METHOD.md "Input formats"):

- image: ``KITTI_ROOT/image_2/<id>.png``; calibration: ``KITTI_ROOT/calib/<id>.txt``.
- detections: a detectron2 COCO results JSON (a list of ``{image_id, category_id, bbox [x, y, w, h],
  score, segmentation {size, counts}}``, RLE masks, ``image_id`` the frame number, COCO car =
  category 3) or a folder of ``<id>.npz`` with ``masks (N, H, W) bool, boxes (N, 4) x1 y1 x2 y2,
  scores (N,)``.
- depth: a folder of ``<id>.png`` (KITTI uint16, metres x 256, 0 = invalid; sparse LiDAR maps
  work), ``<id>.npy`` or ``<id>.npz`` (key ``depth``; float32 metres, <= 0 or NaN = invalid).

Every problem is a ``FrameError`` whose message is one line naming the file.
"""
from __future__ import annotations

import json
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np

from data_tools.kitti import Calibration, KittiFormatError, read_calibration

COCO_CAR = 3


class FrameError(ValueError):
    """A frame that cannot be fitted; the message is one line."""


@dataclass(frozen=True)
class Detections:
    """2D detections of one frame. masks: (N, H, W) bool; boxes: (N, 4) float x1 y1 x2 y2 pixels; scores: (N,) float."""

    masks: np.ndarray
    boxes: np.ndarray
    scores: np.ndarray

    def __len__(self) -> int:
        return int(self.scores.shape[0])

    def select(self, keep: np.ndarray) -> "Detections":
        return Detections(self.masks[keep], self.boxes[keep], self.scores[keep])


@dataclass(frozen=True)
class FrameInputs:
    """image: (H, W, 3) float32 RGB in [0, 1]; depth: (H, W) float32 metres, 0 where invalid."""

    frame_id: str
    image: np.ndarray
    calib: Calibration
    detections: Detections
    depth: np.ndarray


def read_image(path: Path) -> np.ndarray:
    import cv2

    if not path.is_file():
        raise FrameError(f"{path}: no such image")
    image = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if image is None:
        raise FrameError(f"{path}: not a readable image")
    return image[..., ::-1].astype(np.float32) / 255.0


def read_depth(folder: Path, frame_id: str) -> np.ndarray:
    """(H, W) float32 metres, 0 where invalid, from the first of <id>.png / .npy / .npz that exists."""
    import cv2

    for suffix in (".png", ".npy", ".npz"):
        path = folder / f"{frame_id}{suffix}"
        if path.is_file():
            break
    else:
        raise FrameError(f"{folder}: no depth map {frame_id}.png, .npy or .npz")
    try:
        if suffix == ".png":
            encoded = cv2.imread(str(path), cv2.IMREAD_ANYDEPTH | cv2.IMREAD_GRAYSCALE)
            if encoded is None:
                raise FrameError(f"{path}: not a readable PNG")
            if encoded.dtype != np.uint16:
                raise FrameError(f"{path}: KITTI depth PNGs are 16-bit, got {encoded.dtype}")
            depth = encoded.astype(np.float32) / 256.0
        elif suffix == ".npy":
            depth = np.load(path, allow_pickle=False)
        else:
            with np.load(path, allow_pickle=False) as data:
                if "depth" not in data:
                    raise FrameError(f"{path}: no array named 'depth' (has {', '.join(data.files) or 'none'})")
                depth = data["depth"]
    except (OSError, ValueError) as error:
        if isinstance(error, FrameError):
            raise
        raise FrameError(f"{path}: not a readable depth file ({error})") from None
    depth = np.asarray(depth, dtype=np.float32)
    if depth.ndim != 2:
        raise FrameError(f"{path}: depth must be (H, W), got {depth.shape}")
    depth = np.where(np.isfinite(depth) & (depth > 0), depth, 0.0).astype(np.float32)
    if not depth.any():
        raise FrameError(f"{path}: depth map has no valid (finite, positive) value")
    return depth


@lru_cache(maxsize=4)
def _coco_index(path: str, mtime: float) -> dict:
    try:
        entries = json.loads(Path(path).read_text())
    except (UnicodeDecodeError, json.JSONDecodeError) as error:
        raise FrameError(f"{path}: not valid JSON ({error})") from None
    if not isinstance(entries, list):
        raise FrameError(f"{path}: a COCO results file is a JSON list, got {type(entries).__name__}")
    index: dict = {}
    for number, entry in enumerate(entries):
        if not isinstance(entry, dict) or not {"image_id", "bbox", "score", "segmentation"} <= set(entry):
            raise FrameError(f"{path}: entry {number} lacks image_id / bbox / score / segmentation")
        index.setdefault(int(entry["image_id"]), []).append(entry)
    return index


def read_coco_detections(path: Path, frame_id: str, category: int = COCO_CAR) -> Detections:
    """The frame's ``category`` detections from a COCO results JSON (RLE masks decoded)."""
    from pycocotools import mask as mask_utils

    entries = [e for e in _coco_index(str(path), path.stat().st_mtime).get(int(frame_id), []) if int(e.get("category_id", category)) == category]
    if not entries:
        return Detections(np.zeros((0, 0, 0), bool), np.zeros((0, 4)), np.zeros(0))
    masks, boxes, scores = [], [], []
    for entry in entries:
        segmentation = entry["segmentation"]
        try:
            rle = {"size": segmentation["size"], "counts": segmentation["counts"].encode("ascii") if isinstance(segmentation["counts"], str) else segmentation["counts"]}
            masks.append(mask_utils.decode(rle).astype(bool))
        except (KeyError, TypeError, ValueError, AttributeError) as error:
            raise FrameError(f"{path}: frame {frame_id}: a segmentation is not a COCO RLE ({error})") from None
        x, y, w, h = (float(v) for v in entry["bbox"])
        boxes.append([x, y, x + w, y + h])
        scores.append(float(entry["score"]))
    shapes = {m.shape for m in masks}
    if len(shapes) != 1:
        raise FrameError(f"{path}: frame {frame_id}: masks of different sizes {sorted(shapes)}")
    return Detections(np.stack(masks), np.asarray(boxes, dtype=np.float64), np.asarray(scores, dtype=np.float64))


def read_npz_detections(folder: Path, frame_id: str) -> Detections:
    path = folder / f"{frame_id}.npz"
    if not path.is_file():
        raise FrameError(f"{folder}: no detections file {frame_id}.npz")
    try:
        with np.load(path, allow_pickle=False) as data:
            missing = [k for k in ("masks", "boxes", "scores") if k not in data]
            if missing:
                raise FrameError(f"{path}: missing arrays {', '.join(missing)}")
            masks, boxes, scores = data["masks"].astype(bool), data["boxes"].astype(np.float64), data["scores"].astype(np.float64)
    except (OSError, ValueError) as error:
        if isinstance(error, FrameError):
            raise
        raise FrameError(f"{path}: not a readable npz ({error})") from None
    if masks.ndim != 3 or boxes.shape != (masks.shape[0], 4) or scores.shape != (masks.shape[0],):
        raise FrameError(f"{path}: need masks (N, H, W), boxes (N, 4), scores (N,), got {masks.shape}, {boxes.shape}, {scores.shape}")
    return Detections(masks, boxes, scores)


def load_frame(kitti_root: Path, frame_id: str, detections: Path, depth_folder: Path) -> FrameInputs:
    """Read and cross-check one frame (``FrameError`` naming the file on any problem)."""
    image = read_image(kitti_root / "image_2" / f"{frame_id}.png")
    calib_path = kitti_root / "calib" / f"{frame_id}.txt"
    if not calib_path.is_file():
        raise FrameError(f"{calib_path}: no such calibration file")
    try:
        calib = read_calibration(calib_path)
    except KittiFormatError as error:
        raise FrameError(str(error)) from None
    found = read_coco_detections(detections, frame_id) if detections.is_file() else read_npz_detections(detections, frame_id)
    height, width = image.shape[:2]
    if len(found) and found.masks.shape[1:] != (height, width):
        raise FrameError(f"{detections}: frame {frame_id}: masks are {found.masks.shape[1:]} but the image is {(height, width)}")
    if not len(found):
        found = Detections(np.zeros((0, height, width), bool), found.boxes, found.scores)
    depth = read_depth(depth_folder, frame_id)
    if depth.shape != (height, width):
        raise FrameError(f"{depth_folder}: depth map {frame_id} is {depth.shape} but the image is {(height, width)}")
    return FrameInputs(frame_id, image, calib, found, depth)


def usable_detections(detections: Detections, image_size: tuple[int, int], min_height: float, border: float) -> np.ndarray:
    """Indices of detections at least ``min_height`` px tall and not within ``border`` px of the image edge."""
    height, width = image_size
    boxes = detections.boxes
    tall = (boxes[:, 3] - boxes[:, 1]) >= min_height
    inside = (boxes[:, 0] > border) & (boxes[:, 1] > border) & (boxes[:, 2] < width - 1 - border) & (boxes[:, 3] < height - 1 - border)
    return np.flatnonzero(tall & inside)
