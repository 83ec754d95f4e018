"""A literal, slow transcription of the devkit's evaluation loops (pure Python, shapely for BEV).

Used by the tests to check the fast evaluator on random data, and by the benchmark as baseline.
"""

from __future__ import annotations

import math

import numpy as np
from shapely.geometry import Polygon

from data_tools.kitti import box_corners

MIN_HEIGHT = (40, 25, 25)
MAX_OCC = (0, 1, 2)
MAX_TRUNC = (0.15, 0.3, 0.5)
N_SAMPLE = 41


def _poly(labels, i):
    c = box_corners(labels.dimensions[i : i + 1], labels.location[i : i + 1], labels.rotation_y[i : i + 1])[0, :4]
    return Polygon(c[:, [0, 2]])


def overlap(metric, a, i, b, j, criterion=-1):
    if metric == "bbox":
        x1, y1 = max(a.bbox[i, 0], b.bbox[j, 0]), max(a.bbox[i, 1], b.bbox[j, 1])
        x2, y2 = min(a.bbox[i, 2], b.bbox[j, 2]), min(a.bbox[i, 3], b.bbox[j, 3])
        w, h = x2 - x1, y2 - y1
        if w <= 0 or h <= 0:
            return 0.0
        inter = w * h
        area_a = (a.bbox[i, 2] - a.bbox[i, 0]) * (a.bbox[i, 3] - a.bbox[i, 1])
        area_b = (b.bbox[j, 2] - b.bbox[j, 0]) * (b.bbox[j, 3] - b.bbox[j, 1])
        return inter / (area_a + area_b - inter) if criterion == -1 else inter / area_a
    if (a.dimensions[i] <= 0).any() or (b.dimensions[j] <= 0).any():
        return 0.0
    pa, pb = _poly(a, i), _poly(b, j)
    inter = pa.intersection(pb).area
    size_a, size_b = pa.area, pb.area
    if metric == "3d":
        top = min(a.location[i, 1], b.location[j, 1])
        bottom = max(a.location[i, 1] - a.dimensions[i, 0], b.location[j, 1] - b.dimensions[j, 0])
        inter *= max(0.0, top - bottom)
        size_a *= a.dimensions[i, 0]
        size_b *= b.dimensions[j, 0]
    if inter <= 0:
        return 0.0
    return inter / (size_a + size_b - inter) if criterion == -1 else inter / size_a


def clean(gt, det, cls, level):
    ignored_gt, ignored_det, dc = [], [], []
    n_gt = 0
    for i in range(len(gt)):
        kind = str(gt.type[i]).lower()
        height = gt.bbox[i, 3] - gt.bbox[i, 1]
        valid = 1 if kind == cls else (0 if (cls, kind) in (("pedestrian", "person_sitting"), ("car", "van")) else -1)
        ignore = gt.occluded[i] > MAX_OCC[level] or gt.truncated[i] > MAX_TRUNC[level] or height <= MIN_HEIGHT[level]
        if valid == 1 and not ignore:
            ignored_gt.append(0)
            n_gt += 1
        elif valid == 0 or (ignore and valid == 1):
            ignored_gt.append(1)
        else:
            ignored_gt.append(-1)
        if kind == "dontcare":
            dc.append(i)
    for j in range(len(det)):
        valid = 1 if str(det.type[j]).lower() == cls else -1
        height = int(abs(det.bbox[j, 1] - det.bbox[j, 3]))
        ignored_det.append(1 if height < MIN_HEIGHT[level] else (0 if valid == 1 else -1))
    return ignored_gt, ignored_det, dc, n_gt


def statistics(metric, gt, det, dc, ignored_gt, ignored_det, compute_fp, min_overlap, thresh=0.0):
    no_detection = -10000000
    assigned = [False] * len(det)
    ignored_threshold = [compute_fp and det.score[j] < thresh for j in range(len(det))]
    tp = fp = fn = 0
    scores, delta = [], []
    for i in range(len(gt)):
        if ignored_gt[i] == -1:
            continue
        det_idx, valid_detection, max_iou, assigned_ignored = -1, no_detection, 0.0, False
        for j in range(len(det)):
            if ignored_det[j] == -1 or assigned[j] or ignored_threshold[j]:
                continue
            o = overlap(metric, det, j, gt, i)
            if not compute_fp and o > min_overlap and det.score[j] > valid_detection:
                det_idx, valid_detection = j, det.score[j]
            elif compute_fp and o > min_overlap and (o > max_iou or assigned_ignored) and ignored_det[j] == 0:
                max_iou, det_idx, valid_detection, assigned_ignored = o, j, 1, False
            elif compute_fp and o > min_overlap and valid_detection == no_detection and ignored_det[j] == 1:
                det_idx, valid_detection, assigned_ignored = j, 1, True
        if valid_detection == no_detection and ignored_gt[i] == 0:
            fn += 1
        elif valid_detection != no_detection and (ignored_gt[i] == 1 or ignored_det[det_idx] == 1):
            assigned[det_idx] = True
        elif valid_detection != no_detection:
            tp += 1
            scores.append(det.score[det_idx])
            delta.append(gt.alpha[i] - det.alpha[det_idx])
            assigned[det_idx] = True
    similarity = -1
    if compute_fp:
        for j in range(len(det)):
            if not (assigned[j] or ignored_det[j] == -1 or ignored_det[j] == 1 or ignored_threshold[j]):
                fp += 1
        stuff = 0
        for i in dc:
            for j in range(len(det)):
                if assigned[j] or ignored_det[j] in (-1, 1) or ignored_threshold[j]:
                    continue
                if overlap(metric, det, j, gt, i, criterion=0) > min_overlap:
                    assigned[j] = True
                    stuff += 1
        fp -= stuff
        if tp > 0 or fp > 0:
            similarity = sum((1 + math.cos(d)) / 2 for d in delta)
    return tp, fp, fn, scores, similarity


def thresholds_for(v, n_gt):
    v = sorted(v, reverse=True)
    out, current = [], 0.0
    for i in range(len(v)):
        left = (i + 1) / n_gt
        right = (i + 2) / n_gt if i < len(v) - 1 else left
        if (right - current) < (current - left) and i < len(v) - 1:
            continue
        out.append(v[i])
        current += 1 / (N_SAMPLE - 1)
    return out


def reference_ap(gts, dets, cls, metric, level, min_overlap, aos=False):
    """Returns (AP|R40, AP|R11) in percent for one class / metric / difficulty / threshold."""
    cls = cls.lower()
    cleaned = [clean(g, d, cls, level) for g, d in zip(gts, dets)]
    n_gt = sum(c[3] for c in cleaned)
    v = []
    for (g, d), (ig, idt, dc, _) in zip(zip(gts, dets), cleaned):
        v += statistics(metric, g, d, dc, ig, idt, False, min_overlap)[3]
    if n_gt == 0:
        return 0.0, 0.0
    thresholds = thresholds_for(v, n_gt)
    tp = [0] * len(thresholds)
    fp = [0] * len(thresholds)
    sim = [0.0] * len(thresholds)
    for (g, d), (ig, idt, dc, _) in zip(zip(gts, dets), cleaned):
        for t, thresh in enumerate(thresholds):
            a, b, _, _, s = statistics(metric, g, d, dc, ig, idt, True, min_overlap, thresh)
            tp[t] += a
            fp[t] += b
            if s != -1:
                sim[t] += s
    curve = np.zeros(N_SAMPLE)
    for t in range(len(thresholds)):
        curve[t] = (sim[t] if aos else tp[t]) / (tp[t] + fp[t])
    for t in range(len(thresholds)):
        curve[t] = curve[t : len(thresholds)].max()
    return curve[1:].sum() / 40 * 100, curve[::4].sum() / 11 * 100
