"""Per-car tables of finished fits beside their KITTI AP: by truncation, occlusion and length.

    .venv/bin/python benchmarks/car_groups_table.py SYNTH RUN [RUN ...] [--frames N]

SYNTH: a synth-kitti set (``SYNTH/training/label_2``); each RUN: a fit-kitti or bench_accuracy
run folder (``RUN/data/<id>.txt``). Prints each run's 3D AP40 easy / moderate / hard at IoU 0.7
and 0.5, then the tables of ``fit.evaluation.car_groups`` over the first N frames (default: the
frames every run has). Runs compared here must cover the same frames.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from data_tools.kitti import read_labels  # noqa: E402
from fit.evaluation.car_groups import car_groups, print_groups  # noqa: E402
from fit.evaluation.kitti_eval import evaluate  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("synth", type=Path)
    parser.add_argument("runs", type=Path, nargs="+")
    parser.add_argument("--frames", type=int)
    args = parser.parse_args()
    done = [{p.stem for p in (run / "data").glob("*.txt")} for run in args.runs]
    frame_ids = sorted(set.intersection(*done))
    if args.frames:
        frame_ids = [f for f in frame_ids if int(f) < args.frames]
    truth = {f: read_labels(args.synth / "training" / "label_2" / f"{f}.txt") for f in frame_ids}
    print(f"{len(frame_ids)} frames")
    print(f"{'run':40s} {'3D AP40@0.7 e/m/h':>22s} {'3D AP40@0.5 e/m/h':>22s}")
    groups = {}
    for run in args.runs:
        fitted = {f: read_labels(run / "data" / f"{f}.txt") for f in frame_ids}
        ap = evaluate(truth, fitted, frame_ids, classes=["Car"], ious=[0.7, 0.5]).ap["Car"]["3d"]["R40"]
        cells = [" / ".join(f"{v:5.1f}" for v in ap[iou]) for iou in ("0.70", "0.50")]
        print(f"{str(run)[-40:]:40s} {cells[0]:>22s} {cells[1]:>22s}")
        groups[str(run)[-30:]] = car_groups(truth, fitted, frame_ids)
    print_groups(groups)


if __name__ == "__main__":
    main()
