"""The ``fit-kitti`` command line the benchmarks run on a synth-kitti set, in one place."""

from __future__ import annotations

import sys
from pathlib import Path


def fit_kitti_command(training: Path, split: Path, out: Path, *extra: str) -> list[str]:
    """``fit-kitti`` (this interpreter's ``fit.commands.fit_kitti``) on the frames of ``split`` in
    the synth-kitti folder ``training`` (its COCO detections and depth maps) into ``out``, no
    progress bar, then ``extra``."""
    return [
        sys.executable,
        "-m",
        "fit.commands.fit_kitti",
        "--kitti-root",
        str(training),
        "--split",
        str(split),
        "--detections",
        str(training / "detections.json"),
        "--depth",
        str(training / "depth"),
        "--out",
        str(out),
        "--no-progress",
        *extra,
    ]
