"""The lifter's training examples, read from ``fit-kitti`` runs: the fitted boxes are the labels.

A run folder says what it was made from (``manifest.json``: the KITTI root, split, detections,
depth maps, their kind and scale, the fit config); each fitted frame's ``frames/<id>.json``
holds its cars with their detection index, box and confidence. An example is one finite fitted
car: the net's inputs cut from the run's own inputs exactly as ``lift-kitti`` cuts them
(``fit.lifter.lift.frame_inputs``), and the fitted box as targets in the net's units
(``fit.lifter.net``). Nothing here reads ``label_2``: the labels are the fit's.

Each car's weight is its fit's confidence, ``score_3d`` (``weighting: confidence``), 1
(``none``) or 1 above ``min_confidence`` and 0 under (``filter``): a fit that its own terms
doubt teaches the net less. ``jitters`` > 1 adds crops of the box moved by N(0, 4 %) of its side
and scaled by U(0.92, 1.08), with targets taken from that box, so the net does not learn one
detector's exact framing.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from data_tools.kitti import read_frame_ids
from fit.evidence.inputs import DepthSource, FrameError, FrameInputs, cut_edges, load_frame, open_detections
from fit.lifter.lift import car_road_ratios
from fit.lifter.net import CHANNELS, MEAN_SIZE, SCALARS, crop_and_scalars

WEIGHTINGS = ("confidence", "none", "filter")


@dataclass(frozen=True)
class Target:
    """One car's box as a label: detection index into the frame's detections, location (3,)
    bottom centre, camera frame, metres; dims (3,) h w l metres; alpha radians; confidence in
    [0, 1] (the fit's ``score_3d``)."""

    detection: int
    location: tuple[float, float, float]
    dims: tuple[float, float, float]
    alpha: float
    confidence: float


@dataclass(frozen=True)
class Examples:
    """N examples. crops: (N, S, S, 6) float16; scalars: (N, 11) float32; regressed: (N, 6)
    float32 targets offset u, v, log z / z_ref, log h, w, l / MEAN_SIZE; alpha: (N,) float32
    radians; weight: (N,) float32; frame: (N,) int64, an index a frame (the held-out split
    keeps frames whole); truncated: (N,) bool."""

    crops: np.ndarray
    scalars: np.ndarray
    regressed: np.ndarray
    alpha: np.ndarray
    weight: np.ndarray
    frame: np.ndarray
    truncated: np.ndarray

    def __len__(self) -> int:
        return len(self.alpha)

    def take(self, rows: np.ndarray) -> "Examples":
        return Examples(**{name: getattr(self, name)[rows] for name in self.__dataclass_fields__})

    @staticmethod
    def empty(size: int) -> "Examples":
        return Examples(
            np.zeros((0, size, size, CHANNELS), np.float16),
            np.zeros((0, SCALARS), np.float32),
            np.zeros((0, 6), np.float32),
            np.zeros(0, np.float32),
            np.zeros(0, np.float32),
            np.zeros(0, np.int64),
            np.zeros(0, bool),
        )

    @staticmethod
    def joined(parts: list["Examples"], size: int) -> "Examples":
        """One ``Examples`` of ``parts`` in order, frames numbered apart."""
        parts = [p for p in parts if len(p)]
        if not parts:
            return Examples.empty(size)
        shift, frames = 0, []
        for part in parts:
            frames.append(part.frame + shift)
            shift += int(part.frame.max()) + 1
        values = {name: np.concatenate([getattr(p, name) for p in parts]) for name in Examples.__dataclass_fields__}
        return Examples(**{**values, "frame": np.concatenate(frames)})

    def save(self, path: Path) -> None:
        from data_tools.command_line import atomic_write

        atomic_write(path, lambda handle: np.savez(handle, **{n: getattr(self, n) for n in self.__dataclass_fields__}))

    @staticmethod
    def load(path: Path) -> "Examples":
        with np.load(path) as stored:
            return Examples(**{name: stored[name] for name in Examples.__dataclass_fields__})


@dataclass(frozen=True)
class RunInputs:
    """What a ``fit-kitti`` run was made from, read from its ``manifest.json``."""

    run: Path
    kitti_root: Path
    frame_ids: list[str]
    detections: object  # fit.evidence.inputs.DetectionSource
    depth: DepthSource
    camera_height: float
    border: float


def run_inputs(run: Path) -> RunInputs:
    """The inputs of the run folder ``run``; ``ValueError`` (one line, naming the file) where it is
    not a fit-kitti run or its inputs have gone."""
    run = Path(run)
    path = run / "manifest.json"
    if not path.is_file():
        raise ValueError(f"{run}: not a fit-kitti run folder (no manifest.json)")
    try:
        manifest = json.loads(path.read_text())
        inputs, options, config = manifest["inputs"], manifest["options"], manifest["config"]
        paths = {flag: Path(inputs[flag]["path"]) for flag in ("--kitti-root", "--split", "--detections", "--depth")}
    except (json.JSONDecodeError, KeyError, TypeError) as error:
        raise ValueError(f"{path}: not a fit-kitti manifest ({type(error).__name__}: {error})") from None
    for flag, where in paths.items():
        if not where.exists():
            raise ValueError(f"{path}: its {flag} {where} does not exist any more")
    images = Path(inputs["--images"]["path"]) if "--images" in inputs else None
    return RunInputs(
        run=run,
        kitti_root=paths["--kitti-root"],
        frame_ids=read_frame_ids(paths["--split"]),
        detections=open_detections(paths["--detections"], options.get("categories", ["car"]), images),
        depth=DepthSource(paths["--depth"], options.get("depth_kind", "metric"), options.get("depth_scale")),
        camera_height=float(config.get("camera_height", 1.65)),
        border=float(config.get("border", 1.0)),
    )


def fitted_targets(run: Path, frame_id: str) -> list[Target] | None:
    """The finite fitted cars of one frame of a run as ``Target``s; None where the frame is not done."""
    from fit.report.run_folder import frame_done, read_record

    if not frame_done(run, frame_id):
        return None
    record = read_record(run, frame_id)
    return [
        Target(car.detection, car.location, car.dimensions, car.alpha, car.score_3d)
        for car in record["cars"]
        if car.finite
    ]


def reference_offset(location: np.ndarray, box: np.ndarray, P2: np.ndarray) -> np.ndarray:
    """(2,) the offset (half box sizes) of the pixel ``P2`` (3, 4) projects the bottom centre
    ``location`` (3,) to, from the detection ``box``'s reference point
    (``fit.parameters.reference_pixel``'s inverse).

    >>> P2 = np.array([[100.0, 0, 50, 0], [0, 100, 50, 0], [0, 0, 1, 0]])
    >>> reference_offset(np.array([0.0, 1.0, 10.0]), np.array([40.0, 40, 60, 60]), P2).tolist()
    [0.0, 0.5]
    """
    u, v, w = P2 @ np.append(np.asarray(location, np.float64), 1.0)
    cx, cy = (box[0] + box[2]) / 2, (box[1] + box[3]) / 2
    half_w, half_h = (box[2] - box[0]) / 2, (box[3] - box[1]) / 2
    return np.array([(u / w - cx) / half_w, (v / w - cy - 0.5 * half_h) / half_h])


def frame_examples(
    inputs: FrameInputs,
    targets: list[Target],
    border: float,
    size: int,
    jitters: int,
    rng: np.random.Generator,
    camera_height: float = 1.65,
) -> Examples:
    """The examples of one frame's ``targets`` (frame index 0), ``jitters`` crops a car; the
    road ratios are read under each detection's own box (as ``lift-kitti`` reads them)."""
    crops, scalars, regressed, alpha, weight, truncated = [], [], [], [], [], []
    height, width = inputs.image.shape[:2]
    ratios = car_road_ratios(inputs, inputs.detections.boxes[[t.detection for t in targets]], camera_height)
    for target, ratio in zip(targets, ratios):
        box0 = np.asarray(inputs.detections.boxes[target.detection], np.float64)
        cut = cut_edges(box0[None], (height, width), border)[0]
        for copy in range(jitters):
            box = box0
            if copy:
                side = max(box0[2] - box0[0], box0[3] - box0[1])
                centre = (box0[:2] + box0[2:]) / 2 + rng.normal(0, 0.04, 2) * side
                half = (box0[2:] - box0[:2]) / 2 * rng.uniform(0.92, 1.08)
                box = np.concatenate([centre - half, centre + half])
            mask = inputs.detections.masks[target.detection]
            crop, values, z_ref = crop_and_scalars(
                inputs.image, inputs.depth, mask, box, inputs.calib.P2, cut, size, float(ratio)
            )
            offset = reference_offset(np.array(target.location), box, inputs.calib.P2)
            dims = np.log(np.maximum(np.array(target.dims), 0.1) / np.array(MEAN_SIZE))
            crops.append(crop.astype(np.float16))
            scalars.append(values)
            regressed.append([*offset, math.log(max(target.location[2], 0.5) / z_ref), *dims])
            alpha.append(target.alpha)
            weight.append(target.confidence)
            truncated.append(bool(cut.any()))
    if not crops:
        return Examples.empty(size)
    return Examples(
        np.stack(crops),
        np.stack(scalars).astype(np.float32),
        np.array(regressed, np.float32),
        np.array(alpha, np.float32),
        np.array(weight, np.float32),
        np.zeros(len(crops), np.int64),
        np.array(truncated),
    )


def weigh(confidence: np.ndarray, weighting: str, min_confidence: float) -> np.ndarray:
    """(N,) float32 each example's weight from its fit's confidence (module docstring).

    >>> weigh(np.array([0.2, 0.8]), "filter", 0.5).tolist(), weigh(np.array([0.2, 0.8]), "none", 0.5).tolist()
    ([0.0, 1.0], [1.0, 1.0])
    """
    if weighting not in WEIGHTINGS:
        raise ValueError(f"weighting must be one of {', '.join(WEIGHTINGS)}, got {weighting!r}")
    confidence = np.nan_to_num(np.asarray(confidence, np.float32), nan=0.0)
    if weighting == "confidence":
        return np.clip(confidence, 0.0, 1.0)
    if weighting == "filter":
        return (confidence >= min_confidence).astype(np.float32)
    return np.ones_like(confidence)


def run_examples(
    runs: list[Path], size: int, jitters: int, seed: int = 0, progress: bool = False, targets_of=fitted_targets
) -> Examples:
    """The examples of every done frame of every run, in run and split order; weights are the
    fits' raw confidences (``weigh`` turns them into weights). ``targets_of(run, frame id)``
    gives a frame's ``Target``s (None: skip the frame); the default reads the fitted cars."""
    from tqdm import tqdm

    parts = []
    for number, run in enumerate(runs):
        given = run_inputs(run)
        rng = np.random.default_rng([seed, number])
        frames = tqdm(given.frame_ids, desc=f"examples of {run}", unit="frame", disable=not progress)
        for frame_id in frames:
            targets = targets_of(given.run, frame_id)
            if not targets:
                continue
            try:
                inputs = load_frame(given.kitti_root, frame_id, given.detections, given.depth, given.camera_height)
            except FrameError:
                continue  # the fit met the same frame; it has no cars to learn from
            parts.append(frame_examples(inputs, targets, given.border, size, jitters, rng, given.camera_height))
    return Examples.joined(parts, size)
