"""Evaluator benchmark: a 3769-frame random split (about 6 cars a frame, noisy predictions and
false positives), bbox / BEV / 3D / AOS, easy / moderate / hard, IoU 0.7 / 0.5 / 0.3.

Baseline in the same run: the literal pure-Python transcription of the devkit loops used by the
tests (``fit/evaluation/reference.py``, shapely for rotated boxes), timed on a subset and
scaled to the full job (its cost is linear in frames and in metric x level x threshold runs).

    python benchmarks/bench_eval.py [--frames 3769] [--baseline-frames 40]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--frames", type=int, default=3769)
    parser.add_argument("--baseline-frames", type=int, default=40)
    args = parser.parse_args()
    from fit import evaluate
    from fit.evaluation.random_labels import random_split
    from fit.evaluation.reference import reference_ap

    gt, pred = random_split(args.frames, seed=0)
    evaluate(dict(list(gt.items())[:5]), pred, ious=(0.7,))  # numba compile / cache load
    start = time.perf_counter()
    result = evaluate(gt, pred, ious=(0.7, 0.5, 0.3))
    ours = time.perf_counter() - start

    ids = sorted(gt)[: args.baseline_frames]
    start = time.perf_counter()
    reference_ap([gt[f] for f in ids], [pred[f] for f in ids], "car", "3d", 1, 0.7)
    one_run = time.perf_counter() - start
    runs = 3 * 3 * 3 + 3 * 3  # (bbox, bev, 3d) x levels x ious, plus aos
    baseline = one_run * runs * args.frames / len(ids)

    objects = sum(len(g) for g in gt.values())
    detections = sum(len(p) for p in pred.values())
    print(f"\nEvaluator benchmark: {args.frames} frames, {objects} labelled objects, {detections} detections")
    print(f"{'method':<44}{'seconds':>10}{'vs monodr':>12}")
    print(f"{'monodr eval (numba), 4 metrics x 3 IoU':<44}{ours:>10.2f}{1.0:>11.1f}x")
    print(f"{f'literal Python devkit (scaled from {len(ids)} frames)':<44}{baseline:>10.1f}{baseline / ours:>11.0f}x")
    print()
    print(result.table())


if __name__ == "__main__":
    main()
