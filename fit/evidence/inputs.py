"""One frame's inputs to the fitter: image, calibration, 2D detections and a depth map.

The input contract (``fit-kitti --help`` and ``docs/inputs.md`` say the same):

- image ``KITTI_ROOT/image_2/<id>.png``; calibration ``KITTI_ROOT/calib/<id>.txt`` (KITTI's
  ``P2`` is used). ``<id>`` is the frame number, six digits.
- detections, either
  - a COCO results JSON: a list of ``{image_id, category_id, bbox [x, y, w, h], score,
    segmentation {size, counts}}`` (RLE masks, as detectron2 and pycocotools write them).
    ``image_id`` is the frame number (``123`` or ``"000123"``), or a file name
    (``"000123.png"``), or an id of an ``images`` table (``[{id, file_name}]``) whose file
    name's stem is the frame number. The table comes from a JSON object ``{"images": [...],
    "annotations": [...]}`` given as the detections themselves, or from ``images_table`` (a
    COCO dataset JSON, as the detector was run on). Only ``categories`` count as cars (COCO
    car, id 3, unless told otherwise; names resolve through the file's ``categories`` table
    or COCO's ids);
  - or a folder of ``<id>.npz`` with ``masks (N, H, W) bool, boxes (N, 4) x1 y1 x2 y2 pixels,
    scores (N,)``.
  Scores are probabilities in [0, 1]; a box is 4 finite numbers of positive size within a
  pixel of the image. A frame with a detection that breaks this is refused (``FrameError``,
  recorded by ``fit-kitti``), never fitted with it.
- depth ``DEPTH/<id>.png`` (16-bit, metres x 256, 0 = invalid: KITTI's depth and LiDAR maps),
  ``.npy`` or ``.npz`` (key ``depth``, float metres; <= 0 or NaN = invalid). ``scale``
  multiplies the stored values instead (e.g. 0.001 for integer millimetres; a PNG's 1/256 is
  then replaced); an integer ``.npy`` / ``.npz`` without a scale is refused, since its unit is
  unknown. ``kind: inverse-relative`` reads an affine-invariant inverse depth (MiDaS, Depth
  Anything's relative models) and turns it into metres per frame (``fit.evidence.relative_depth``).

Detections are then dropped, not refused, when the fitter cannot use them (``dropped_detections``
says which and why): boxes under ``min_height`` pixels tall, and boxes within ``border``
pixels of the image edge (truncated cars, whose box does not bound the car).

Run-level problems (a file that is no COCO results JSON at all, unknown categories) raise
``InputError``; per-frame problems raise ``FrameError``. Both messages are one line naming the file.
"""

from __future__ import annotations

import json
import math
from collections import Counter
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path

import numpy as np

from data_tools.kitti import Calibration, KittiFormatError, read_calibration

COCO_CAR = 3
# COCO's ids of the classes a user might count as cars (any id may be given as a number).
COCO_IDS = {"person": 1, "bicycle": 2, "car": 3, "motorcycle": 4, "bus": 6, "train": 7, "truck": 8}
DEPTH_KINDS = ("metric", "inverse-relative")


class FrameError(ValueError):
    """A frame that cannot be fitted; the message is one line."""


class InputError(ValueError):
    """Inputs that no frame of a run can use (a detections file of the wrong form, an unknown
    category); the message is one line."""


@dataclass(frozen=True)
class Detections:
    """2D detections of one frame. masks: (N, H, W) bool; boxes: (N, 4) float64 x1 y1 x2 y2
    pixels; scores: (N,) float64 in [0, 1]."""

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


@dataclass(frozen=True)
class DepthSource:
    """Where and how a run's depth maps are read: ``folder`` of ``<id>.png / .npy / .npz``;
    ``kind`` metric or inverse-relative; ``scale`` multiplies the stored values (None: the
    format's own unit, metres x 256 for PNG and metres for float arrays)."""

    folder: Path
    kind: str = "metric"
    scale: float | None = None

    def __post_init__(self) -> None:
        if self.kind not in DEPTH_KINDS:
            raise InputError(f"depth kind must be one of {', '.join(DEPTH_KINDS)}, got {self.kind!r}")
        if self.scale is not None and not (math.isfinite(self.scale) and self.scale > 0):
            raise InputError(f"depth scale must be a positive number, got {self.scale!r}")


@dataclass(frozen=True)
class DetectionSource:
    """A run's detections, opened and checked once: ``kind`` coco or npz; ``categories`` the
    COCO ids counted as cars; ``frames`` the frame ids with at least one detection of them (for
    npz: the files present); ``seen`` the category ids in the file with their counts;
    ``unmatched`` entries whose image names no KITTI frame."""

    path: Path
    kind: str
    categories: tuple[int, ...] = (COCO_CAR,)
    frames: frozenset = frozenset()
    seen: dict = field(default_factory=dict)
    unmatched: int = 0
    unmatched_example: str = ""
    entries: dict = field(default_factory=dict, repr=False)


def read_image(path: Path) -> np.ndarray:
    import cv2

    if not path.is_file():
        raise FrameError(f"{path}: no such image")
    image = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if image is None:
        raise FrameError(f"{path}: not a readable image")
    return image[..., ::-1].astype(np.float32) / 255.0


def read_depth(folder: Path | DepthSource, frame_id: str) -> np.ndarray:
    """(H, W) float32, 0 where invalid, from the first of <id>.png / .npy / .npz that exists:
    metres for a metric source, the map's own relative units for an inverse-relative one."""
    import cv2

    source = folder if isinstance(folder, DepthSource) else DepthSource(Path(folder))
    for suffix in (".png", ".npy", ".npz"):
        path = source.folder / f"{frame_id}{suffix}"
        if path.is_file():
            break
    else:
        raise FrameError(f"{source.folder}: no depth map {frame_id}.png, .npy or .npz")
    try:
        if suffix == ".png":
            encoded = cv2.imread(str(path), cv2.IMREAD_ANYDEPTH | cv2.IMREAD_GRAYSCALE)
            if encoded is None:
                raise FrameError(f"{path}: not a readable PNG")
            if encoded.dtype != np.uint16:
                raise FrameError(f"{path}: depth PNGs are 16-bit (KITTI: metres x 256), got {encoded.dtype}")
            depth = encoded.astype(np.float32) * (source.scale if source.scale is not None else 1 / 256.0)
        else:
            if suffix == ".npy":
                raw = np.load(path, allow_pickle=False)
            else:
                with np.load(path, allow_pickle=False) as data:
                    if "depth" not in data:
                        raise FrameError(f"{path}: no array named 'depth' (has {', '.join(data.files) or 'none'})")
                    raw = data["depth"]
            if not (np.issubdtype(raw.dtype, np.floating) or np.issubdtype(raw.dtype, np.integer)):
                raise FrameError(f"{path}: depth must be a number array, got {raw.dtype}")
            if np.issubdtype(raw.dtype, np.integer) and source.scale is None:
                raise FrameError(
                    f"{path}: depth holds integers ({raw.dtype}), whose unit is unknown; "
                    "pass --depth-scale (e.g. 0.001 for millimetres)"
                )
            depth = raw.astype(np.float32) * (source.scale if source.scale is not None else 1.0)
    except (OSError, ValueError, EOFError) as error:
        if isinstance(error, FrameError):
            raise
        raise FrameError(f"{path}: not a readable depth file ({error})") from None
    except Exception as error:  # zipfile.BadZipFile and kin: a truncated .npz
        raise FrameError(f"{path}: not a readable depth file ({type(error).__name__}: {error})") from None
    if depth.ndim != 2:
        raise FrameError(f"{path}: depth must be (H, W), got {depth.shape}")
    if source.kind == "metric":
        depth = np.where(np.isfinite(depth) & (depth > 0), depth, 0.0).astype(np.float32)
        if not depth.any():
            raise FrameError(f"{path}: depth map has no valid (finite, positive) value")
    else:
        depth = np.where(np.isfinite(depth), depth, np.nan).astype(np.float32)
        if not np.isfinite(depth).any():
            raise FrameError(f"{path}: depth map has no finite value")
    return depth


def resolve_categories(names: list[str] | tuple[str, ...], table: dict[str, int] | None = None) -> tuple[int, ...]:
    """COCO category ids from names or ids; names through ``table`` (a file's own
    ``categories``), else COCO's ids.

    Example:
        >>> resolve_categories(["car", "8"])
        (3, 8)
    """
    lookup = {**COCO_IDS, **{k.lower(): v for k, v in (table or {}).items()}}
    ids = []
    for name in names:
        text = str(name).strip()
        if text.lstrip("-").isdigit():
            ids.append(int(text))
        elif text.lower() in lookup:
            ids.append(lookup[text.lower()])
        else:
            raise InputError(
                f"--categories: unknown category {text!r}; give an id or one of {', '.join(sorted(lookup))}"
            )
    return tuple(dict.fromkeys(ids))


def _frame_of(image_id, images: dict | None) -> str | None:
    """The six-digit frame id an ``image_id`` names, or None."""
    if images is not None and image_id in images:
        image_id = images[image_id]
    if isinstance(image_id, bool):
        return None
    if isinstance(image_id, int):
        return f"{image_id:06d}" if image_id >= 0 else None
    if isinstance(image_id, str):
        stem = Path(image_id).stem
        return stem.zfill(6) if stem.isdigit() else None
    return None


def _images_table(values, path: Path) -> dict:
    if not isinstance(values, list) or not all(isinstance(v, dict) and "id" in v and "file_name" in v for v in values):
        raise InputError(f"{path}: 'images' must be a list of {{id, file_name}}")
    return {v["id"]: v["file_name"] for v in values}


def _read_json(path: Path):
    try:
        return json.loads(Path(path).read_text())
    except (UnicodeDecodeError, json.JSONDecodeError) as error:
        raise InputError(f"{path}: not valid JSON ({error})") from None


def open_detections(path: Path, categories=("car",), images_table: Path | None = None) -> DetectionSource:
    """Open a COCO results JSON or a folder of ``<id>.npz`` (see the module docstring);
    ``InputError`` when the file's form is wrong or no frame can be matched."""
    path = Path(path)
    if path.is_dir():
        frames = frozenset(p.stem for p in path.glob("*.npz") if p.stem.isdigit())
        return DetectionSource(path, "npz", resolve_categories(categories), frames)
    document = _read_json(path)
    images = None
    names = None
    if isinstance(document, dict):
        if "annotations" not in document:
            raise InputError(
                f"{path}: a JSON object of detections needs 'annotations' (and 'images'); a COCO results file is a list"
            )
        if "images" in document:
            images = _images_table(document["images"], path)
        if isinstance(document.get("categories"), list):
            names = {
                c["name"]: c["id"] for c in document["categories"] if isinstance(c, dict) and {"name", "id"} <= set(c)
            }
        entries = document["annotations"]
    else:
        entries = document
    if not isinstance(entries, list):
        raise InputError(f"{path}: a COCO results file is a JSON list, got {type(entries).__name__}")
    if not entries:
        raise InputError(f"{path}: lists no detections")
    if images_table is not None:
        table = _read_json(images_table)
        images = _images_table(table.get("images") if isinstance(table, dict) else None, images_table)
    wanted = resolve_categories(categories, names)
    by_frame: dict = {}
    seen: Counter = Counter()
    unmatched, example = 0, ""
    for number, entry in enumerate(entries):
        if not isinstance(entry, dict) or not {"image_id", "bbox", "score", "segmentation"} <= set(entry):
            raise InputError(f"{path}: entry {number} lacks image_id / bbox / score / segmentation")
        category = entry.get("category_id", COCO_CAR)
        if isinstance(category, bool) or not isinstance(category, int):
            raise InputError(f"{path}: entry {number}: category_id must be an integer, got {category!r}")
        seen[category] += 1
        frame = _frame_of(entry["image_id"], images)
        if frame is None:
            unmatched += 1
            example = example or repr(entry["image_id"])
            continue
        if category in wanted:
            by_frame.setdefault(frame, []).append(entry)
    return DetectionSource(
        path, "coco", wanted, frozenset(by_frame), dict(sorted(seen.items())), unmatched, example, by_frame
    )


def _check_detections(where: str, boxes: np.ndarray, scores: np.ndarray, image_size: tuple[int, int]) -> None:
    """``FrameError`` for the first box or score that breaks the contract."""
    height, width = image_size
    for index, (box, score) in enumerate(zip(boxes, scores)):
        if not np.isfinite(box).all():
            raise FrameError(f"{where}: detection {index}: box {box.tolist()} is not finite")
        if not (box[2] > box[0] and box[3] > box[1]):
            raise FrameError(f"{where}: detection {index}: box {box.tolist()} has no positive width and height")
        if box[0] < -1 or box[1] < -1 or box[2] > width + 1 or box[3] > height + 1:
            raise FrameError(
                f"{where}: detection {index}: box {box.tolist()} lies outside the {width} x {height} image"
            )
        if not (np.isfinite(score) and 0 <= score <= 1):
            raise FrameError(f"{where}: detection {index}: score {float(score)!r} is not a probability in [0, 1]")


def read_coco_detections(source: DetectionSource, frame_id: str, image_size: tuple[int, int]) -> Detections:
    """The frame's detections of the source's categories (RLE masks decoded)."""
    from pycocotools import mask as mask_utils

    where = f"{source.path}: frame {frame_id}"
    entries = source.entries.get(frame_id, [])
    height, width = image_size
    if not entries:
        return Detections(np.zeros((0, height, width), bool), np.zeros((0, 4)), np.zeros(0))
    masks, boxes, scores = [], [], []
    for index, entry in enumerate(entries):
        segmentation = entry["segmentation"]
        try:
            rle = {
                "size": segmentation["size"],
                "counts": segmentation["counts"].encode("ascii")
                if isinstance(segmentation["counts"], str)
                else segmentation["counts"],
            }
            masks.append(mask_utils.decode(rle).astype(bool))
        except (KeyError, TypeError, ValueError, AttributeError) as error:
            raise FrameError(f"{where}: detection {index}: segmentation is not a COCO RLE ({error})") from None
        bbox = entry["bbox"]
        if (
            not isinstance(bbox, (list, tuple))
            or len(bbox) != 4
            or not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in bbox)
        ):
            raise FrameError(f"{where}: detection {index}: bbox must be 4 numbers [x, y, w, h], got {bbox!r}")
        x, y, w, h = (float(v) for v in bbox)
        boxes.append([x, y, x + w, y + h])
        score = entry["score"]
        if isinstance(score, bool) or not isinstance(score, (int, float)):
            raise FrameError(f"{where}: detection {index}: score must be a number, got {score!r}")
        scores.append(float(score))
    shapes = {m.shape for m in masks}
    if shapes != {(height, width)}:
        raise FrameError(f"{where}: masks are {sorted(shapes)} but the image is {(height, width)}")
    boxes_array, scores_array = np.asarray(boxes, dtype=np.float64), np.asarray(scores, dtype=np.float64)
    _check_detections(where, boxes_array, scores_array, image_size)
    return Detections(np.stack(masks), boxes_array, scores_array)


def read_npz_detections(folder: Path, frame_id: str, image_size: tuple[int, int]) -> Detections:
    path = Path(folder) / f"{frame_id}.npz"
    if not path.is_file():
        raise FrameError(f"{folder}: no detections file {frame_id}.npz")
    try:
        with np.load(path, allow_pickle=False) as data:
            missing = [k for k in ("masks", "boxes", "scores") if k not in data]
            if missing:
                raise FrameError(f"{path}: missing arrays {', '.join(missing)}")
            masks, boxes, scores = (
                data["masks"].astype(bool),
                data["boxes"].astype(np.float64),
                data["scores"].astype(np.float64),
            )
    except FrameError:
        raise
    except Exception as error:  # OSError, ValueError, zipfile.BadZipFile: not an npz we can read
        raise FrameError(f"{path}: not a readable npz ({type(error).__name__}: {error})") from None
    if masks.ndim != 3 or boxes.shape != (masks.shape[0], 4) or scores.shape != (masks.shape[0],):
        raise FrameError(
            f"{path}: need masks (N, H, W), boxes (N, 4), scores (N,), got {masks.shape}, {boxes.shape}, {scores.shape}"
        )
    if len(masks) and masks.shape[1:] != tuple(image_size):
        raise FrameError(f"{path}: masks are {masks.shape[1:]} but the image is {tuple(image_size)}")
    _check_detections(str(path), boxes, scores, image_size)
    if not len(masks):
        masks = np.zeros((0, *image_size), bool)
    return Detections(masks, boxes, scores)


@lru_cache(maxsize=4)
def _opened(path: str, mtime: float) -> DetectionSource:
    return open_detections(Path(path))


def load_frame(
    kitti_root: Path,
    frame_id: str,
    detections: Path | DetectionSource,
    depth: Path | DepthSource,
    camera_height: float = 1.65,
) -> FrameInputs:
    """Read and cross-check one frame (``FrameError`` naming the file on any problem).

    detections / depth: sources from ``open_detections`` / ``DepthSource``, or plain paths (COCO
    car detections, metric depth). camera_height: metres, for turning an inverse-relative depth
    map into metres against the road.
    """
    image = read_image(Path(kitti_root) / "image_2" / f"{frame_id}.png")
    calib_path = Path(kitti_root) / "calib" / f"{frame_id}.txt"
    if not calib_path.is_file():
        raise FrameError(f"{calib_path}: no such calibration file")
    try:
        calib = read_calibration(calib_path)
    except KittiFormatError as error:
        raise FrameError(str(error)) from None
    if not isinstance(detections, DetectionSource):
        detections = Path(detections)
        try:
            detections = (
                _opened(str(detections), detections.stat().st_mtime)
                if detections.is_file()
                else open_detections(detections)
            )
        except InputError as error:
            raise FrameError(str(error)) from None
    size = image.shape[:2]
    if detections.kind == "coco":
        found = read_coco_detections(detections, frame_id, size)
    else:
        found = read_npz_detections(detections.path, frame_id, size)
    source = depth if isinstance(depth, DepthSource) else DepthSource(Path(depth))
    values = read_depth(source, frame_id)
    if values.shape != size:
        raise FrameError(f"{source.folder}: depth map {frame_id} is {values.shape} but the image is {size}")
    if source.kind == "inverse-relative":
        from fit.evidence.relative_depth import RelativeDepthError, metric_from_inverse

        try:
            values = metric_from_inverse(values, found.masks, calib.P2, camera_height).depth
        except RelativeDepthError as error:
            raise FrameError(f"{source.folder}: depth map {frame_id}: {error}") from None
    return FrameInputs(frame_id, image, calib, found, values)


def usable_detections(
    detections: Detections, image_size: tuple[int, int], min_height: float, border: float
) -> np.ndarray:
    """Indices of detections at least ``min_height`` px tall and not within ``border`` px of the image edge."""
    height, width = image_size
    boxes = detections.boxes
    tall = (boxes[:, 3] - boxes[:, 1]) >= min_height
    inside = (
        (boxes[:, 0] > border)
        & (boxes[:, 1] > border)
        & (boxes[:, 2] < width - 1 - border)
        & (boxes[:, 3] < height - 1 - border)
    )
    return np.flatnonzero(tall & inside)


def dropped_detections(
    detections: Detections, image_size: tuple[int, int], min_height: float, border: float
) -> list[dict]:
    """``[{"detection": i, "reason": ...}]`` for each detection ``usable_detections`` leaves out.

    Example:
        >>> boxes = np.array([[10.0, 10, 50, 20], [0.0, 30, 40, 90]])
        >>> found = Detections(np.zeros((2, 100, 200), bool), boxes, np.array([0.9, 0.8]))
        >>> [d["reason"] for d in dropped_detections(found, (100, 200), 20.0, 1.0)]
        ['box 10.0 px tall, under min_height 20.0', 'box within 1.0 px of the image edge (a truncated car)']
    """
    keep = set(usable_detections(detections, image_size, min_height, border).tolist())
    out = []
    for index, box in enumerate(detections.boxes):
        if index in keep:
            continue
        tall = box[3] - box[1]
        reason = (
            f"box {tall:.1f} px tall, under min_height {min_height}"
            if tall < min_height
            else f"box within {border} px of the image edge (a truncated car)"
        )
        out.append({"detection": index, "reason": reason})
    return out
