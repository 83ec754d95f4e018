"""``eval-kitti``: KITTI object evaluation with the official devkit's semantics."""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from data_tools.command_line import (
    CommandParser,
    CommandError,
    command,
    existing_file,
    existing_folder,
    writable_folder,
)
from data_tools.kitti import KittiFormatError, label_files, read_frame_ids, read_labels

from fit.evaluation.curves import plot_curves
from fit.evaluation.kitti_eval import evaluate


def _parser() -> argparse.ArgumentParser:
    parser = CommandParser(
        prog="eval-kitti",
        description="Evaluate KITTI-format detections (2D box, BEV, 3D, AOS; easy / moderate / hard; AP|R40 and "
        "AP|R11) exactly like the official devkit (evaluate_object.cpp, 2019).",
        epilog="--json writes {metric: {R11|R40: {iou: [easy, moderate, hard]}}, P41: {metric: {iou: [3 curves]}}} "
        "in percent (curves in [0, 1]); with several --classes, one such object per class.",
    )
    parser.add_argument("--gt", required=True, type=Path, help="folder of ground-truth label_2 files (<id>.txt)")
    parser.add_argument(
        "--pred",
        required=True,
        type=Path,
        help="folder of prediction files named like the ground truth (<id>.txt): label_2 format plus a score column; "
        "a missing file means no detections in that frame, but at least one must match",
    )
    parser.add_argument(
        "--split", type=Path, help="text file of frame ids to evaluate (default: every ground-truth file)"
    )
    parser.add_argument(
        "--classes", nargs="+", default=["Car"], choices=["Car", "Pedestrian", "Cyclist"], help="classes (default: Car)"
    )
    parser.add_argument(
        "--iou",
        nargs="+",
        type=float,
        default=[0.7, 0.5, 0.3],
        help="overlap thresholds, each applied to bbox, BEV and 3D (default: 0.7 0.5 0.3)",
    )
    parser.add_argument(
        "--detections",
        type=Path,
        help="the 2D detections the predictions were fitted from (fit-kitti's --detections: COCO results JSON or a "
        "folder of <id>.npz): their own 2D box AP is printed beside, the ceiling a fitter cannot pass",
    )
    parser.add_argument("--json", type=Path, help="write the results as JSON here")
    parser.add_argument("--plot", type=Path, help="write precision-recall curves as PNG into this folder")
    parser.add_argument(
        "--lenient", action="store_true", help="skip malformed label lines with a warning instead of stopping"
    )
    return parser


def _detections_as_labels(path: Path, frame_ids: list[str]) -> dict:
    """The detections' 2D boxes as ``Labels`` rows (type Car, no 3D box), one a detection."""
    import numpy as np

    from data_tools.kitti import Labels
    from fit.evidence.inputs import InputError, detection_boxes, open_detections

    try:
        source = open_detections(path)
    except InputError as error:
        raise CommandError(f"--detections {error}") from None
    out = {}
    for frame in frame_ids:
        boxes, scores = detection_boxes(source, frame)
        n = len(scores)
        out[frame] = Labels(
            type=np.array(["Car"] * n, dtype=object),
            truncated=np.zeros(n),
            occluded=np.zeros(n, dtype=np.int64),
            alpha=np.zeros(n),
            bbox=boxes,
            dimensions=np.ones((n, 3)),
            location=np.tile([0.0, 0.0, -100.0], (n, 1)),  # no 3D box: only the 2D AP is read
            rotation_y=np.zeros(n),
            score=scores,
        )
    return out


def _print_context(args, ground_truth: dict, predictions: dict, frame_ids: list[str]) -> None:
    """What the table's numbers mean: the boxes' nearness, and the detections' own 2D ceiling."""
    from fit.evaluation.box_quality import centre_errors

    errors = centre_errors(ground_truth, predictions, frame_ids)
    if len(errors):
        print(
            f"{len(errors)} true cars paired with a prediction by 2D box (IoU >= 0.5): centres within 1 m of the truth "
            f"{100 * (errors <= 1.0).mean():.0f} %, within 2 m {100 * (errors <= 2.0).mean():.0f} % "
            f"(median {float(sorted(errors)[len(errors) // 2]):.2f} m)"
        )
    if args.detections is not None and "Car" in args.classes:
        own = evaluate(ground_truth, _detections_as_labels(args.detections, frame_ids), frame_ids, ious=args.iou)
        cells = ", ".join(f"@{iou} {own.ap['Car']['bbox']['R40'][iou][1]:.1f}" for iou in own.ap["Car"]["bbox"]["R40"])
        print(f"the detections' own 2D boxes, AP|R40 bbox moderate: {cells} (the ceiling of the fits' bbox AP)")
    print(
        "3D AP counts a box right only above the IoU: at 0.7 a 5 % depth error at 30 m already fails, so read it "
        "beside @0.5 and the centre errors; on few frames (under 40 cars a level) AP moves by many points a car."
    )


@command("eval-kitti")
def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    existing_folder(args.gt, "--gt")
    existing_folder(args.pred, "--pred")
    if args.split:
        existing_file(args.split, "--split")
    if args.detections is not None and not args.detections.exists():
        raise CommandError(f"--detections {args.detections}: no such file or folder")
    # Check the output places before the (possibly long) evaluation, so nothing is printed first.
    if args.json:
        writable_folder(args.json.parent, "--json")
        if args.json.is_dir():
            raise CommandError(f"--json {args.json}: is a folder, expected a file path")
    if args.plot:
        writable_folder(args.plot, "--plot")
    try:
        gt_files = label_files(args.gt)
        frame_ids = read_frame_ids(args.split) if args.split else sorted(gt_files)
        missing = [f for f in frame_ids if f not in gt_files]
        if missing:
            raise CommandError(
                f"--gt {args.gt}: no label file for {len(missing)} frames of the split, e.g. {missing[0]}.txt"
            )
        if not frame_ids:
            raise CommandError(f"--gt {args.gt}: no frames to evaluate")
        pred_files = label_files(args.pred)
        wanted = set(frame_ids)
        if not wanted & set(pred_files):
            found = f"it holds {min(pred_files)}.txt" if pred_files else "it holds no .txt files"
            raise CommandError(
                f"--pred {args.pred}: no prediction file matches a frame to evaluate ({found}; expected names like "
                f"{frame_ids[0]}.txt)"
            )
        extra = [f for f in pred_files if f not in wanted]
        if extra:
            print(
                f"eval-kitti: note: ignoring {len(extra)} prediction files not among the frames evaluated (e.g. "
                f"{extra[0]}.txt)",
                file=sys.stderr,
            )
        start = time.perf_counter()
        ground_truth = {f: read_labels(gt_files[f], lenient=args.lenient) for f in frame_ids}
        predictions = {f: read_labels(pred_files[f], lenient=args.lenient) for f in frame_ids if f in pred_files}
        for frame, labels in predictions.items():
            if len(labels) and labels.score.size and (labels.score != labels.score).any():
                raise CommandError(f"{pred_files[frame]}: predictions need a 16th (score) column")
        result = evaluate(ground_truth, predictions, frame_ids, classes=args.classes, ious=args.iou)
        elapsed = time.perf_counter() - start
    except (KittiFormatError, ValueError) as error:
        raise CommandError(str(error)) from None
    print(
        f"{len(frame_ids)} frames, {sum(len(p) for p in predictions.values())} detections, evaluated in {elapsed:.1f} s"
    )
    print(result.table())
    _print_context(args, ground_truth, predictions, frame_ids)
    if args.json:
        args.json.write_text(json.dumps(result.to_json(), indent=1))
        print(f"json: {args.json}")
    if args.plot:
        for path in plot_curves(result, args.plot):
            print(f"plot: {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
