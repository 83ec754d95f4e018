"""3D AP40 moderate of every depth-family member, one bar a run: where a change helps and
where a member stays short, which one table row a member makes hard to see.

One panel at IoU 0.5 (with issue 19's 55 line) and one at 0.7; each member
(``data_tools.noise.DEPTH_FAMILY``) has a bar for each run, left to right in the order given.

    .venv/bin/python benchmarks/family_chart.py --run road FAM --run road+contact FAM2 \\
        --frames 50 --out docs/depth_family.png

FAM: a ``bench_accuracy.py --noise family`` output folder: ``noise_<member>/`` fitted on
``synth_<member>/`` (a member's frames come from the folder's own ``synth_<member>``).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from bench_accuracy import table  # noqa: E402
from data_tools.noise import DEPTH_FAMILY  # noqa: E402
from length_sheet import pyplot, save_sheet  # noqa: E402

TARGET = 55.0  # issue 19: 3D AP40 moderate @0.5 on every member


def family_ap(folder: Path, frames: int) -> dict[str, tuple[float, float]]:
    """``{member: (AP @0.5, AP @0.7)}``, 3D AP40 moderate, of one family folder's runs."""
    ids = [f"{i:06d}" for i in range(frames)]
    out = {}
    for member in DEPTH_FAMILY:
        result = table(folder / f"synth_{member}", folder / f"noise_{member}", ids)
        if result is None:
            raise SystemExit(f"{folder / f'noise_{member}'}: not every one of the {frames} frames is fitted")
        out[member] = (result["3d"]["R40"]["0.50"][1], result["3d"]["R40"]["0.70"][1])
    return out


def draw(runs: list[tuple[str, dict]], out: Path) -> None:
    members = list(DEPTH_FAMILY)
    width = 0.8 / len(runs)
    figure, axes = pyplot().subplots(1, 2, figsize=(13.0, 4.2), sharey=True)
    for panel, (axis, iou) in enumerate(zip(axes, ("0.5", "0.7"))):
        for index, (name, aps) in enumerate(runs):
            heights = [aps[m][panel] for m in members]
            bars = axis.bar(np.arange(len(members)) + (index - (len(runs) - 1) / 2) * width, heights, width, label=name)
            axis.bar_label(bars, fmt="%.0f", fontsize=7)
        if iou == "0.5":
            axis.axhline(TARGET, color="tab:red", lw=0.8, ls="--")
        axis.set_xticks(np.arange(len(members)), [m.removeprefix("depth-") for m in members], rotation=30, fontsize=8)
        axis.set_title(f"3D AP40 moderate @{iou}" + ("  (dashed: issue 19's 55)" if iou == "0.5" else ""), fontsize=9)
        axis.set_ylim(0, 100)
    axes[0].legend(fontsize=8, loc="upper left")
    save_sheet(figure, out)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--run", nargs=2, action="append", required=True, metavar=("NAME", "FAM"), help="one run")
    parser.add_argument("--frames", type=int, default=50)
    parser.add_argument("--out", type=Path, required=True, help="the chart to write (.png)")
    args = parser.parse_args()
    runs = []
    for name, folder in args.run:
        aps = family_ap(Path(folder), args.frames)
        print(f"{name:16s} " + "  ".join(f"{m.removeprefix('depth-')} {a:.1f}/{b:.1f}" for m, (a, b) in aps.items()))
        runs.append((name, aps))
    draw(runs, args.out)
    print(f"chart: {args.out}")


if __name__ == "__main__":
    main()
