"""One frame's inputs to the fitter: image, calibration, 2D detections and a depth map.

The input contract (``fit-kitti --help`` and ``docs/inputs.md`` say the same):

- image ``KITTI_ROOT/image_2/<id>.png`` (or ``.jpg``, ``.jpeg``); calibration
  ``KITTI_ROOT/calib/<id>.txt`` (KITTI's ``P2`` is used). ``<id>`` is the split file's id as
  given: KITTI's six digits, KITTI raw's ten, or any name of letters, digits, ``_-.``.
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
says which and why): boxes under ``min_height`` pixels tall, and boxes the image edge cuts
(within ``border`` px, ``cut_edges``) with too little of the car in view (``cut_extent`` under
``min_cut_extent``); other cut cars are fitted, their cut edges charged nothing.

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

from data_tools.kitti import Calibration, KittiFormatError, frame_key, read_calibration

COCO_CAR = 3
# COCO's ids of the classes a user might count as cars (any id may be given as a number).
COCO_IDS = {"person": 1, "bicycle": 2, "car": 3, "motorcycle": 4, "bus": 6, "train": 7, "truck": 8}
DEPTH_KINDS = ("metric", "inverse-relative")


class FrameError(ValueError):
    """A frame that cannot be fitted; the message is one line."""


class InputError(ValueError):
    """Inputs that no frame of a run can use (a detections file of the wrong form, an unknown
    category, depth maps in another unit); the message is one line."""


# A metric map in another unit reads off by its factor everywhere: millimetres in a 16-bit PNG
# read as KITTI's metres x 256 read 3.9 x, centimetres 0.39 x, millimetres as metres 1000 x. A
# frame's map is taken to be in another unit where its road (``map_scale``) reads off by more
# than MAX_MAP_SCALE and its cars (``car_scale``) by more than MAX_CAR_SCALE the same way, or,
# with no road to read, its cars alone by more than MAX_CARS_ALONE (a frame without a car to
# read is not judged). Synthetic maps of every
# noise preset and real LiDAR maps read 0.86-1.19 on the road and 0.36-2.7 at a frame's cars
# (benchmarks/RESULTS.md).
MAX_MAP_SCALE = 2.0
MAX_CAR_SCALE = 1.6
MAX_CARS_ALONE = 3.0
# Stored units a depth map is written in, metres per unit.
UNITS = {1.0: "metres", 0.1: "decimetres", 0.01: "centimetres", 0.001: "millimetres", 1 / 256: "KITTI's metres x 256"}
CAR_HEIGHT = 1.53  # metres, KITTI's mean: a box h pixels tall is about fy * 1.53 / h away


def car_scale(inputs: "FrameInputs", min_height: float = 20.0) -> float | None:
    """The median over the frame's plausible detections (``usable_detections`` at the image
    edge too, at least ``min_height`` px tall, 20 map pixels in the mask) of the map's median
    depth in the mask over the depth a car of KITTI's mean height would stand at,
    ``fy * CAR_HEIGHT / box height``; None without such a detection."""
    fy = float(inputs.calib.P2[1, 1])
    ratios = []
    for index in usable_detections(inputs.detections, inputs.image.shape[:2], min_height, -np.inf):
        mask, box = inputs.detections.masks[index], inputs.detections.boxes[index]
        valid = mask & (inputs.depth > 0)
        tall = box[3] - box[1]
        if valid.sum() >= 20:
            ratios.append(float(np.median(inputs.depth[valid])) / (fy * CAR_HEIGHT / tall))
    return float(np.median(ratios)) if ratios else None


def check_depth_unit(inputs: "FrameInputs", source: "DepthSource", camera_height: float) -> None:
    """``InputError`` with the fix where the frame's metric map is in another unit (see
    ``MAX_MAP_SCALE``): a run with such maps would be wrong at every car."""
    from fit.evidence.road import map_scale

    road = map_scale(inputs.depth, inputs.detections.masks, inputs.calib.P2, camera_height)
    cars = car_scale(inputs)

    def off(value: float | None, factor: float) -> bool:
        return value is not None and not 1 / factor <= value <= factor

    if cars is None:  # nothing to confirm the road by: a road reading alone can be a wall or a hill
        return
    if road is not None:
        wrong = off(road, MAX_MAP_SCALE) and off(cars, MAX_CAR_SCALE) and (cars > 1) == (road > 1)
    else:
        wrong = off(cars, MAX_CARS_ALONE)
    if not wrong:
        return
    scale = road if road is not None else cars
    hint = "" if source.scale is None else f" (now --depth-scale {source.scale:g})"
    unit = source.scale
    if unit is None:
        unit = 1 / 256 if _depth_path(source, inputs.frame_id).suffix == ".png" else 1.0
    where = "on the road" if road is not None else "at the cars"
    # The stored unit nearest to what the map reads: a scale error of a few tens of per cent is
    # the map's own, not its unit's.
    suggested = min(UNITS, key=lambda u: abs(math.log(scale * u / unit)))
    raise InputError(
        f"{source.folder}: frame {inputs.frame_id}: the depth map reads {scale:.3g} x the depth {where}{hint}: "
        f"its unit is not metres; pass --depth-scale {suggested:g} ({UNITS[suggested]}; metres per stored unit)"
    )


def _depth_path(source: "DepthSource", frame_id: str) -> Path:
    for suffix in (".png", ".npy", ".npz"):
        path = source.folder / f"{frame_id}{suffix}"
        if path.is_file():
            return path
    raise FrameError(f"{source.folder}: no depth map {frame_id}.png, .npy or .npz")


@dataclass(frozen=True)
class Detections:
    """2D detections of one frame. masks: (N, H, W) bool; boxes: (N, 4) float64 x1 y1 x2 y2
    pixels; scores: (N,) float64 in [0, 1]; merged: how many exact duplicates (same box, score
    and mask as an earlier detection) were merged away when the frame was read."""

    masks: np.ndarray
    boxes: np.ndarray
    scores: np.ndarray
    merged: int = 0

    def __len__(self) -> int:
        return int(self.scores.shape[0])

    def select(self, keep: np.ndarray) -> "Detections":
        return Detections(self.masks[keep], self.boxes[keep], self.scores[keep], self.merged)


def merge_duplicates(detections: Detections) -> Detections:
    """``detections`` with every exact repeat of an earlier detection (box, score and mask alike)
    left out, in order, and ``merged`` counting them: a detector's output written twice would
    otherwise fit and label each car twice.

    Example:
        >>> masks = np.zeros((3, 8, 8), bool); masks[:, 2:5, 2:6] = True
        >>> found = Detections(masks, np.array([[2.0, 2, 6, 5]] * 3), np.array([0.9, 0.9, 0.8]))
        >>> merged = merge_duplicates(found)
        >>> len(merged), merged.merged, merged.scores.tolist()
        (2, 1, [0.9, 0.8])
    """
    seen, keep = set(), []
    for index in range(len(detections)):
        key = (
            detections.boxes[index].tobytes(),
            float(detections.scores[index]),
            np.packbits(detections.masks[index]).tobytes(),
        )
        if key not in seen:
            seen.add(key)
            keep.append(index)
    if len(keep) == len(detections):
        return detections
    kept = detections.select(np.array(keep, dtype=np.int64))
    return Detections(kept.masks, kept.boxes, kept.scores, detections.merged + len(detections) - len(keep))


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

    def covers(self, frame_ids: list[str]) -> bool:
        """Whether any of ``frame_ids`` has detections here (coco: by ``frame_key``)."""
        keys = set(frame_ids) if self.kind == "npz" else {frame_key(f) for f in frame_ids}
        return bool(keys & self.frames)


IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg")


def image_path(kitti_root: Path, frame_id: str) -> Path:
    """``KITTI_ROOT/image_2/<id>`` with the first of ``IMAGE_SUFFIXES`` that exists."""
    folder = Path(kitti_root) / "image_2"
    for suffix in IMAGE_SUFFIXES:
        if (folder / f"{frame_id}{suffix}").is_file():
            return folder / f"{frame_id}{suffix}"
    raise FrameError(f"{folder}: no image {frame_id}.png, .jpg or .jpeg")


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
    path = _depth_path(source, frame_id)
    suffix = path.suffix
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
    """The ``frame_key`` an ``image_id`` names (a frame number, or a file name whose stem is the
    frame id), or None."""
    if images is not None and image_id in images:
        image_id = images[image_id]
    if isinstance(image_id, bool):
        return None
    if isinstance(image_id, int):
        return str(image_id) if image_id >= 0 else None
    if isinstance(image_id, str) and image_id.strip():
        return frame_key(Path(image_id).stem)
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
        frames = frozenset(p.stem for p in path.glob("*.npz"))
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


def detection_boxes(source: DetectionSource, frame_id: str) -> tuple[np.ndarray, np.ndarray]:
    """(N, 4) float64 x1 y1 x2 y2 boxes and (N,) scores of the frame's detections, read without
    decoding a mask (for scoring the detector's own 2D boxes); entries whose box or score is not
    numbers are left out."""
    if source.kind == "npz":
        path = Path(source.path) / f"{frame_id}.npz"
        if not path.is_file():
            return np.zeros((0, 4)), np.zeros(0)
        with np.load(path, allow_pickle=False) as data:
            return data["boxes"].astype(np.float64).reshape(-1, 4), data["scores"].astype(np.float64).reshape(-1)
    boxes, scores = [], []
    for entry in source.entries.get(frame_key(frame_id), []):
        bbox, score = entry.get("bbox"), entry.get("score")
        numbers = isinstance(bbox, (list, tuple)) and len(bbox) == 4 and all(isinstance(v, (int, float)) for v in bbox)
        if numbers and isinstance(score, (int, float)) and not isinstance(score, bool):
            x, y, w, h = (float(v) for v in bbox)
            boxes.append([x, y, x + w, y + h])
            scores.append(float(score))
    return np.array(boxes, dtype=np.float64).reshape(-1, 4), np.array(scores, dtype=np.float64)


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
    entries = source.entries.get(frame_key(frame_id), [])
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


def _check_camera(path: Path, P2: np.ndarray) -> None:
    """``FrameError`` unless P2 is a finite 3 x 4 projection with positive focal lengths and a
    last row (0, 0, 1, t): every projection and back-projection of the fit divides by them."""
    P2 = np.asarray(P2, dtype=np.float64)
    if P2.shape != (3, 4) or not np.isfinite(P2).all():
        raise FrameError(f"{path}: P2 must be 3 x 4 finite numbers, got {P2.tolist()}")
    if not (P2[0, 0] > 0 and P2[1, 1] > 0):
        raise FrameError(f"{path}: P2's focal lengths must be positive, got fx = {P2[0, 0]:g}, fy = {P2[1, 1]:g}")
    if not np.allclose(P2[2, :3], (0.0, 0.0, 1.0)):
        raise FrameError(f"{path}: P2's last row must be (0, 0, 1, t) as KITTI's, got {P2[2].tolist()}")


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
    image = read_image(image_path(kitti_root, frame_id))
    calib_path = Path(kitti_root) / "calib" / f"{frame_id}.txt"
    if not calib_path.is_file():
        raise FrameError(f"{calib_path}: no such calibration file")
    try:
        calib = read_calibration(calib_path)
    except KittiFormatError as error:
        raise FrameError(str(error)) from None
    _check_camera(calib_path, calib.P2)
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
    found = merge_duplicates(found)
    if len(found) and not found.masks.any():
        raise FrameError(
            f"{detections.path}: frame {frame_id}: every one of its {len(found)} detections has an empty mask"
        )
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


# A mask must cover at least this share of its box and lie at most this share outside it (the
# box grown by a pixel), or the mask and the box describe different things (a mask decoded
# from cut RLE counts, masks of another frame or image size, boxes in another convention); the
# detection is then dropped with the reason. benchmarks/RESULTS.md has the measured shares.
MIN_MASK_FILL = 0.05
MAX_MASK_OUTSIDE = 0.5


def mask_fit(detections: Detections) -> tuple[np.ndarray, np.ndarray]:
    """(N,) float64 each mask's share of its box covered, and (N,) its share lying outside the box
    grown by a pixel (0 for an empty mask).

    Example:
        >>> masks = np.zeros((2, 40, 60), bool); masks[0, 10:20, 10:30] = True; masks[1, 0:5, 50:60] = True
        >>> boxes = np.array([[9.5, 9.5, 29.5, 19.5], [9.5, 9.5, 29.5, 19.5]])
        >>> fill, outside = mask_fit(Detections(masks, boxes, np.array([0.9, 0.9])))
        >>> fill.round(2).tolist(), outside.round(2).tolist()
        ([1.0, 0.0], [0.0, 1.0])
    """
    count, height, width = detections.masks.shape
    fill, outside = np.zeros(count), np.zeros(count)
    for index, (mask, box) in enumerate(zip(detections.masks, detections.boxes)):
        x0, y0 = max(0, int(np.floor(box[0] + 0.5))), max(0, int(np.floor(box[1] + 0.5)))
        x1, y1 = min(width, int(np.ceil(box[2] + 0.5))), min(height, int(np.ceil(box[3] + 0.5)))
        total = int(mask.sum())
        inside = int(mask[y0:y1, x0:x1].sum())
        fill[index] = inside / max(1, (x1 - x0) * (y1 - y0))
        grown = int(mask[max(0, y0 - 1) : y1 + 1, max(0, x0 - 1) : x1 + 1].sum())
        outside[index] = (total - grown) / total if total else 0.0
    return fill, outside


EDGES = ("left", "top", "right", "bottom")


def cut_edges(boxes: np.ndarray, image_size: tuple[int, int], border: float) -> np.ndarray:
    """(N, 4) bool: which image edge (``EDGES`` order) each box ``boxes (N, 4)`` x1 y1 x2 y2
    touches, within ``border`` px: there the image cuts the car, and the box is the image's edge,
    not the car's.

    Example:
        >>> cut_edges(np.array([[0.0, 50, 90, 90], [300.0, 40, 380, 99.5]]), (100, 400), 1.0).tolist()
        [[True, False, False, False], [False, False, False, True]]
    """
    height, width = image_size
    boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 4)
    return np.stack(
        [
            boxes[:, 0] <= border,
            boxes[:, 1] <= border,
            boxes[:, 2] >= width - 1 - border,
            boxes[:, 3] >= height - 1 - border,
        ],
        axis=1,
    )


def cut_extent(boxes: np.ndarray, cut: np.ndarray) -> np.ndarray:
    """(N,) float64: each cut box's size across its cut edges over its size along them (width over
    height for a car cut at the left or right, height over width at the top or bottom, the
    smaller where both); inf for a box that is not cut. A car of which little is in view has a
    thin box across its cut.

    >>> cut_extent(np.array([[0.0, 50, 30, 110], [10.0, 10, 50, 30]]), np.array([[1, 0, 0, 0], [0, 0, 0, 0]], bool))
    array([0.5, inf])
    """
    boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 4)
    width, height = boxes[:, 2] - boxes[:, 0], boxes[:, 3] - boxes[:, 1]
    sideways = np.where(cut[:, 0] | cut[:, 2], width / np.maximum(height, 1e-6), np.inf)
    upright = np.where(cut[:, 1] | cut[:, 3], height / np.maximum(width, 1e-6), np.inf)
    return np.minimum(sideways, upright)


def _reasons(
    detections: Detections,
    image_size: tuple[int, int],
    min_height: float,
    border: float,
    min_score: float,
    min_cut_extent: float,
) -> list:
    """For each detection the reason the fitter does not take it, or None where it does."""
    fill, outside = mask_fit(detections)
    extent = cut_extent(detections.boxes, cut_edges(detections.boxes, image_size, border))
    reasons = []
    for index, box in enumerate(detections.boxes):
        tall = box[3] - box[1]
        if detections.scores[index] < min_score:
            reason = f"score {detections.scores[index]:.2f} under min_score {min_score}"
        elif not detections.masks[index].any():
            reason = "its mask is empty"
        elif tall < min_height:
            reason = f"box {tall:.1f} px tall, under min_height {min_height}"
        elif extent[index] < min_cut_extent:
            reason = (
                f"cut by the image edge with {extent[index]:.2f} of its box across the cut, under "
                f"min_cut_extent {min_cut_extent} (too little of the car in view)"
            )
        elif outside[index] > MAX_MASK_OUTSIDE:
            reason = f"{100 * outside[index]:.0f} % of its mask lies outside its box (the mask is not this box's)"
        elif fill[index] < MIN_MASK_FILL:
            reason = f"its mask covers {100 * fill[index]:.1f} % of its box, under {100 * MIN_MASK_FILL:.0f} %"
        else:
            reason = None
        reasons.append(reason)
    return reasons


def usable_detections(
    detections: Detections,
    image_size: tuple[int, int],
    min_height: float,
    border: float,
    min_score: float = 0.0,
    min_cut_extent: float = 0.0,
) -> np.ndarray:
    """Indices of the detections the fitter takes: a score of at least ``min_score``, a mask that
    belongs to its box (``mask_fit``), a box at least ``min_height`` px tall and, where the image
    edge cuts it (within ``border`` px, ``cut_edges``), at least ``min_cut_extent`` across the
    cut (``cut_extent``)."""
    reasons = _reasons(detections, image_size, min_height, border, min_score, min_cut_extent)
    return np.array([i for i, r in enumerate(reasons) if r is None], dtype=np.int64)


def dropped_detections(
    detections: Detections,
    image_size: tuple[int, int],
    min_height: float,
    border: float,
    min_score: float = 0.0,
    min_cut_extent: float = 0.0,
) -> list[dict]:
    """``[{"detection": i, "reason": ...}]`` for each detection ``usable_detections`` leaves out.

    Example:
        >>> boxes = np.array([[10.0, 10, 50, 20], [0.0, 30, 40, 90], [0.0, 30, 10, 90]])
        >>> masks = np.zeros((3, 100, 200), bool); masks[0, 10:20, 10:50] = True; masks[1:, 30:90, 0:10] = True
        >>> found = Detections(masks, boxes, np.array([0.9, 0.8, 0.8]))
        >>> for d in dropped_detections(found, (100, 200), 20.0, 1.0, min_cut_extent=0.3):
        ...     print(d["detection"], d["reason"][:60])
        0 box 10.0 px tall, under min_height 20.0
        2 cut by the image edge with 0.17 of its box across the cut, u
    """
    reasons = _reasons(detections, image_size, min_height, border, min_score, min_cut_extent)
    return [{"detection": i, "reason": r} for i, r in enumerate(reasons) if r is not None]
