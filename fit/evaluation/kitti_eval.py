"""KITTI 3D object evaluation with the semantics of the official devkit (``evaluate_object.cpp``,
2019 version with 40 recall points).

For each class, difficulty and metric (2D box, BEV, 3D; AOS on the 2D boxes):

- Ground truth of the class that is out of the difficulty (occlusion above, truncation above or
  box height <= the level's minimum: a box exactly 25.00 px tall is *not* moderate), and the
  neighbouring class (Van for Car, Person_sitting for Pedestrian) are ignored: a detection
  matched to them is neither a true nor a false positive.
- Detections shorter than the level's minimum height are ignored, with the devkit's integer
  truncation of the height (``int(|y2 - y1|) < min_height``: 24.99 px is too short for
  moderate, 25.00 px is not).
- A match needs overlap strictly above the threshold. Unmatched detections that overlap a
  DontCare region by more than the threshold (intersection over the detection's own area, in the
  metric's own geometry) are not false positives.
- Recall thresholds come from the scores of the true positives (``getThresholds``), precision is
  computed at each (ties in score count together) and max-filtered; the 41-point curve gives
  AP|R40 (points 1..40) and AP|R11 (points 0, 4, ..., 40).

Ground-truth matching in the precision pass takes, for each ground truth in file order, the
unassigned non-ignored detection with the largest overlap (the first on ties), else the first
too-short detection; that is the devkit's loop, compiled with numba.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Mapping, Sequence

import numba
import numpy as np

from data_tools.kitti import Labels

from fit.evaluation.box_overlap import box3d_overlap, ground_overlap, image_overlap

METRICS = ("bbox", "bev", "3d")
DIFFICULTIES = ("easy", "moderate", "hard")
MIN_HEIGHT = (40.0, 25.0, 25.0)
MAX_OCCLUSION = (0, 1, 2)
MAX_TRUNCATION = (0.15, 0.3, 0.5)
NEIGHBOUR_CLASS = {"car": "van", "pedestrian": "person_sitting"}
NUM_SAMPLE_POINTS = 41
MEANINGFUL_GT = 40  # below this many objects, AP|R40's 40 recall points cannot all be reached


@dataclass(frozen=True)
class EvalResult:
    """ap[cls][metric][recall]["0.70"] = [easy, moderate, hard] in percent, metric in bbox / bev /
    3d / aos and recall in R11 / R40; curves[cls][metric]["0.70"] = three 41-point curves."""

    ap: dict
    curves: dict
    gt_counts: dict = field(default_factory=dict)  # gt_counts[cls] = [easy, moderate, hard] objects counted

    def to_json(self) -> dict:
        """The ``--json`` layout: one class gives its metrics at the top level; several, per class."""
        per_class = {cls: {**self.ap[cls], "P41": self.curves[cls]} for cls in self.ap}
        return next(iter(per_class.values())) if len(per_class) == 1 else per_class

    def small_levels(self, cls: str) -> list[str]:
        """The difficulty levels of ``cls`` with fewer than ``MEANINGFUL_GT`` ground-truth objects,
        where AP|R40's 40 recall points cannot all be reached."""
        return [name for name, count in zip(DIFFICULTIES, self.gt_counts.get(cls, [])) if count < MEANINGFUL_GT]

    def table(self) -> str:
        lines = []
        for cls, metrics in self.ap.items():
            lines.append(f"{cls}")
            lines.append(
                f"  {'metric':<6}{'IoU':>6}  {'AP|R40 easy / mod / hard':>27}  {'AP|R11 easy / mod / hard':>27}"
            )
            for metric in ("3d", "bev", "bbox", "aos"):
                for iou in metrics[metric]["R40"]:
                    r40 = " / ".join(f"{v:6.2f}" for v in metrics[metric]["R40"][iou])
                    r11 = " / ".join(f"{v:6.2f}" for v in metrics[metric]["R11"][iou])
                    lines.append(f"  {metric:<6}{iou:>6}  {r40:>27}  {r11:>27}")
            counts = self.gt_counts.get(cls)
            if counts:
                lines.append(f"  ground-truth objects easy / mod / hard: {' / '.join(str(c) for c in counts)}")
                few = self.small_levels(cls)
                if few:
                    lines.append(
                        f"  note: {', '.join(few)} ha{'s' if len(few) == 1 else 've'} fewer than {MEANINGFUL_GT} "
                        "ground-truth objects: AP|R40 samples recall at 40 points and is not meaningful there"
                    )
        return "\n".join(lines)


@numba.njit(cache=True)
def _get_thresholds(scores, num_gt):
    scores = np.sort(scores)[::-1]
    out = []
    current = 0.0
    for i in range(scores.shape[0]):
        left = (i + 1) / num_gt
        right = (i + 2) / num_gt if i < scores.shape[0] - 1 else left
        if (right - current) < (current - left) and i < scores.shape[0] - 1:
            continue
        out.append(scores[i])
        current += 1.0 / (NUM_SAMPLE_POINTS - 1.0)
    return np.array(out, dtype=np.float64)


@numba.njit(cache=True)
def _assign(overlap, ignored_gt, ignored_det, scores, threshold, min_overlap, compute_fp, assigned, matched_det):
    """One frame's computeStatistics: returns (tp, fn); fills assigned / matched_det (per gt)."""
    tp = 0
    fn = 0
    for i in range(ignored_gt.shape[0]):
        matched_det[i] = -1
        if ignored_gt[i] == -1:
            continue
        best = -1
        best_overlap = 0.0
        first_short = -1
        best_score = -1e7
        for j in range(ignored_det.shape[0]):
            if ignored_det[j] == -1 or assigned[j]:
                continue
            if compute_fp and scores[j] < threshold:
                continue
            o = overlap[i, j]
            if o <= min_overlap:
                continue
            if not compute_fp:
                if scores[j] > best_score:
                    best_score = scores[j]
                    best = j
            elif ignored_det[j] == 0:
                if o > best_overlap:
                    best_overlap = o
                    best = j
            elif first_short == -1:
                first_short = j
        if compute_fp and best == -1:
            best = first_short
        if best == -1:
            if ignored_gt[i] == 0:
                fn += 1
        elif ignored_gt[i] == 1 or ignored_det[best] == 1:
            assigned[best] = True
        else:
            tp += 1
            assigned[best] = True
            matched_det[i] = best
    return tp, fn


@numba.njit(cache=True)
def _evaluate(overlaps, dc_overlaps, ignored_gt, ignored_det, scores, gt_alpha, det_alpha, counts, min_overlap, num_gt):
    """Padded per-frame arrays -> (precision[41], aos[41]); counts: (frames, 3) gt / det / dc."""
    frames = counts.shape[0]
    tp_scores = []
    for f in range(frames):
        ng, nd = counts[f, 0], counts[f, 1]
        assigned = np.zeros(nd, dtype=np.bool_)
        matched = np.empty(ng, dtype=np.int64)
        _assign(
            overlaps[f, :ng, :nd],
            ignored_gt[f, :ng],
            ignored_det[f, :nd],
            scores[f, :nd],
            0.0,
            min_overlap,
            False,
            assigned,
            matched,
        )
        for i in range(ng):
            if matched[i] >= 0:
                tp_scores.append(scores[f, matched[i]])
    precision = np.zeros(NUM_SAMPLE_POINTS)
    aos = np.zeros(NUM_SAMPLE_POINTS)
    if num_gt == 0:
        return precision, aos
    thresholds = _get_thresholds(np.array(tp_scores, dtype=np.float64), num_gt)
    nt = thresholds.shape[0]
    tp = np.zeros(nt)
    fp = np.zeros(nt)
    fn = np.zeros(nt)
    similarity = np.zeros(nt)
    for f in range(frames):
        ng, nd, nc = counts[f, 0], counts[f, 1], counts[f, 2]
        assigned = np.zeros(nd, dtype=np.bool_)
        matched = np.empty(ng, dtype=np.int64)
        for t in range(nt):
            assigned[:] = False
            t_tp, t_fn = _assign(
                overlaps[f, :ng, :nd],
                ignored_gt[f, :ng],
                ignored_det[f, :nd],
                scores[f, :nd],
                thresholds[t],
                min_overlap,
                True,
                assigned,
                matched,
            )
            t_fp = 0
            for j in range(nd):
                if not (assigned[j] or ignored_det[f, j] != 0 or scores[f, j] < thresholds[t]):
                    t_fp += 1
            stuff = 0
            for c in range(nc):
                for j in range(nd):
                    if assigned[j] or ignored_det[f, j] != 0 or scores[f, j] < thresholds[t]:
                        continue
                    if dc_overlaps[f, c, j] > min_overlap:
                        assigned[j] = True
                        stuff += 1
            t_fp -= stuff
            sim = 0.0
            for i in range(ng):
                if matched[i] >= 0:
                    sim += (1.0 + np.cos(gt_alpha[f, i] - det_alpha[f, matched[i]])) / 2.0
            tp[t] += t_tp
            fp[t] += t_fp
            fn[t] += t_fn
            if t_tp > 0 or t_fp > 0:
                similarity[t] += sim
    for t in range(nt):
        precision[t] = tp[t] / (tp[t] + fp[t])
        aos[t] = similarity[t] / (tp[t] + fp[t])
    for t in range(nt):
        precision[t] = precision[t:nt].max()
        aos[t] = aos[t:nt].max()
    return precision, aos


def _pad(frames: Sequence[Labels], getter, width: int, fill: float, dtype=np.float64, tail=()) -> np.ndarray:
    out = np.full((len(frames), width, *tail), fill, dtype=dtype)
    for i, labels in enumerate(frames):
        values = getter(labels)
        out[i, : len(values)] = values
    return out


def _lower(types: np.ndarray) -> np.ndarray:
    return np.array([str(t).lower() for t in types], dtype=object)


def evaluate(
    ground_truth: Mapping[str, Labels],
    predictions: Mapping[str, Labels],
    frame_ids: Sequence[str] | None = None,
    classes: Sequence[str] = ("Car",),
    ious: Sequence[float] = (0.7, 0.5, 0.3),
) -> EvalResult:
    """Evaluate parsed labels in memory.

    ground_truth: {frame_id: Labels} (label_2 contents); predictions: {frame_id: Labels} with
    scores; a frame missing from ``predictions`` has no detections. frame_ids: the frames to
    evaluate (default: every ground-truth frame, sorted).

    Example (40 frames whose labels, given scores, are found exactly; the devkit's threshold
    sampling, which this evaluator reproduces, reads 97.5 for such a perfect detector):
        >>> from data_tools.kitti import parse_labels
        >>> row = "Car 0.00 0 -1.58 587.0 153.3 654.1 220.1 1.65 1.67 3.64 -0.65 1.71 16.7 -1.59"
        >>> ids = [f"{i:06d}" for i in range(40)]
        >>> truth = {i: parse_labels(row) for i in ids}
        >>> found = {i: parse_labels(f"{row} {0.99 - k / 100:.2f}") for k, i in enumerate(ids)}
        >>> evaluate(truth, found, ious=[0.7]).ap["Car"]["3d"]["R40"]["0.70"]
        [97.5, 97.5, 97.5]
    """
    if frame_ids is None:
        frame_ids = sorted(ground_truth)
    missing = [f for f in frame_ids if f not in ground_truth]
    if missing:
        raise ValueError(f"frame_ids name {len(missing)} frames without ground truth, e.g. {missing[0]!r}")
    for cls in classes:
        if cls.lower() not in ("car", "pedestrian", "cyclist"):
            raise ValueError(f"classes must be Car, Pedestrian or Cyclist, got {cls!r}")
    for iou in ious:
        if not 0 < iou < 1:
            raise ValueError(f"ious must be in (0, 1), got {iou}")
    gts = [ground_truth[f] for f in frame_ids]
    dets = [predictions.get(f, Labels()) for f in frame_ids]
    for frame, det in zip(frame_ids, dets):
        if len(det) and np.isnan(det.score).any():
            raise ValueError(f"predictions for frame {frame} need a score column")
    dcs = [g.select(_lower(g.type) == "dontcare") for g in gts]
    max_gt = max([len(g) for g in gts] + [1])
    max_det = max([len(d) for d in dets] + [1])
    max_dc = max([len(d) for d in dcs] + [1])
    counts = np.array([[len(g), len(d), len(c)] for g, d, c in zip(gts, dets, dcs)], dtype=np.int64).reshape(-1, 3)

    overlaps = {m: np.zeros((len(gts), max_gt, max_det)) for m in METRICS}
    dc_overlaps = {m: np.zeros((len(gts), max_dc, max_det)) for m in METRICS}
    for f, (g, d, c) in enumerate(zip(gts, dets, dcs)):
        if len(g) and len(d):
            overlaps["bbox"][f, : len(g), : len(d)] = image_overlap(d.bbox[None], g.bbox[:, None])
            overlaps["bev"][f, : len(g), : len(d)] = ground_overlap(
                g.location, g.dimensions, g.rotation_y, d.location, d.dimensions, d.rotation_y
            )
            overlaps["3d"][f, : len(g), : len(d)] = box3d_overlap(
                g.location, g.dimensions, g.rotation_y, d.location, d.dimensions, d.rotation_y
            )
        if len(c) and len(d):
            dc_overlaps["bbox"][f, : len(c), : len(d)] = image_overlap(d.bbox[None], c.bbox[:, None], criterion=0)
            dc_overlaps["bev"][f, : len(c), : len(d)] = ground_overlap(
                d.location, d.dimensions, d.rotation_y, c.location, c.dimensions, c.rotation_y, 0
            ).T
            dc_overlaps["3d"][f, : len(c), : len(d)] = box3d_overlap(
                d.location, d.dimensions, d.rotation_y, c.location, c.dimensions, c.rotation_y, 0
            ).T

    scores = _pad(dets, lambda d: d.score, max_det, -np.inf)
    gt_alpha = _pad(gts, lambda g: g.alpha, max_gt, 0.0)
    det_alpha = _pad(dets, lambda d: d.alpha, max_det, 0.0)
    gt_types = [_lower(g.type) for g in gts]
    det_types = [_lower(d.type) for d in dets]
    gt_height = _pad(gts, lambda g: g.bbox[:, 3] - g.bbox[:, 1], max_gt, 0.0)
    # The devkit stores a detection's height in an int32: truncation, not rounding.
    det_height = _pad(dets, lambda d: np.trunc(np.abs(d.bbox[:, 3] - d.bbox[:, 1])), max_det, 0.0)
    occlusion = _pad(gts, lambda g: g.occluded, max_gt, 0, np.int64)
    truncation = _pad(gts, lambda g: g.truncated, max_gt, 0.0)

    ap: dict = {}
    curves: dict = {}
    gt_counts: dict = {}
    for cls in classes:
        name = cls.lower()
        neighbour = NEIGHBOUR_CLASS.get(name, "")
        is_class = _pad(gt_types, lambda t: t == name, max_gt, False, np.bool_)
        is_neighbour = _pad(gt_types, lambda t: t == neighbour, max_gt, False, np.bool_)
        det_is_class = _pad(det_types, lambda t: t == name, max_det, False, np.bool_)
        ap[cls] = {m: {"R11": {}, "R40": {}} for m in (*METRICS, "aos")}
        curves[cls] = {m: {} for m in (*METRICS, "aos")}
        for level in range(3):
            ignore = (
                (occlusion > MAX_OCCLUSION[level])
                | (truncation > MAX_TRUNCATION[level])
                | (gt_height <= MIN_HEIGHT[level])
            )
            ignored_gt = np.where(is_class & ~ignore, 0, np.where(is_neighbour | (is_class & ignore), 1, -1)).astype(
                np.int64
            )
            ignored_det = np.where(det_height < MIN_HEIGHT[level], 1, np.where(det_is_class, 0, -1)).astype(np.int64)
            ignored_det[scores == -np.inf] = -1  # padding
            for i, (g, d, c) in enumerate(zip(gts, dets, dcs)):
                ignored_gt[i, len(g) :] = -1
            num_gt = int((ignored_gt == 0).sum())
            gt_counts.setdefault(cls, [0, 0, 0])[level] = num_gt
            for iou in ious:
                key = f"{iou:.2f}"
                for metric in METRICS:
                    precision, aos = _evaluate(
                        overlaps[metric],
                        dc_overlaps[metric],
                        ignored_gt,
                        ignored_det,
                        scores,
                        gt_alpha,
                        det_alpha,
                        counts,
                        float(iou),
                        num_gt,
                    )
                    outputs = [(metric, precision)] + ([("aos", aos)] if metric == "bbox" else [])
                    for name_out, curve in outputs:
                        curves[cls][name_out].setdefault(key, [None, None, None])[level] = [
                            round(float(v), 6) for v in curve
                        ]
                        ap[cls][name_out]["R40"].setdefault(key, [0.0, 0.0, 0.0])[level] = float(
                            curve[1:].sum() / 40 * 100
                        )
                        ap[cls][name_out]["R11"].setdefault(key, [0.0, 0.0, 0.0])[level] = float(
                            curve[::4].sum() / 11 * 100
                        )
    return EvalResult(ap=ap, curves=curves, gt_counts=gt_counts)
