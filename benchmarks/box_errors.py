"""Which part of a fitted box costs it its 3D IoU: each part put right in turn.

    .venv/bin/python benchmarks/box_errors.py --synth SET --fits RUN [RUN ...] [--max-depth 40]

SET is a synth-kitti set (``SET/training/label_2``), RUN a fit-kitti output folder of its
frames (``RUN/data/<id>.txt``, as ``bench_accuracy.py`` writes them under ``OUT/noise_<preset>``).
Every ground-truth car nearer than ``--max-depth`` is paired with the fitted car whose image
box overlaps its own most (one to one, 2D IoU at least 0.5), and each pair's 3D IoU with the
truth is measured as fitted and with one part of the fitted box put right:

- depth: the box slid along its bearing to the true distance, at its own height;
- heading: the true ``rotation_y``;
- length: the true length;
- heading + depth: both.

The table gives, a run a row, the pairs, the share of them at 3D IoU >= 0.5 each way, the
median relative depth error and the share within 5 % of the true depth. The part whose truth
lifts the share most is what the fit lacks; 3D AP cannot say which.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from fit.evaluation.box_errors import PARTS, run_table  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(
        description="The share of fitted cars at 3D IoU >= 0.5 as fitted and with each part of the box put right.",
        epilog="example: box_errors.py --synth outputs/accuracy/synth_default --fits outputs/accuracy/noise_default",
    )
    parser.add_argument("--synth", type=Path, required=True, help="the synth-kitti set the runs fitted")
    parser.add_argument("--fits", type=Path, nargs="+", required=True, help="fit-kitti output folders")
    parser.add_argument("--max-depth", type=float, default=40.0, help="only true cars nearer than this (metres)")
    args = parser.parse_args()
    if not (args.synth / "training" / "label_2").is_dir():
        parser.error(f"--synth {args.synth}: no training/label_2 folder")
    for fits in args.fits:
        if not (fits / "data").is_dir():
            parser.error(f"--fits {fits}: no data folder of fitted labels")
    print(f"{'run':34s} {'pairs':>5s} " + " ".join(f"{p:>15s}" for p in PARTS) + f" {'|dz| / z':>9s} {'<= 5 %':>7s}")
    for fits in args.fits:
        table = run_table(args.synth, fits, args.max_depth)
        cells = " ".join(f"{100 * share:14.0f}%" for share in table["share"])
        depth = f"{100 * table['depth_error']:8.1f}% {100 * table['depth_within_5']:6.0f}%"
        print(f"{str(fits)[-34:]:34s} {table['pairs']:5d} {cells} {depth}")


if __name__ == "__main__":
    main()
