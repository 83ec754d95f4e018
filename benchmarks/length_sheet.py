"""Fitted against true car lengths, one panel a fit folder: where the lengths cluster, which a
median error hides.

Each panel plots every matched car under 40 m (BEV IoU >= 0.5, ``fit.evaluation.box_quality``) of one
fit folder against its ground truth, with the line fitted = true, the prior's mean length and
the panel's median error, r and pinned share in its title.

    .venv/bin/python benchmarks/length_sheet.py --run "fit alone" FITS SYNTH --run "with the cue" FITS2 SYNTH \\
        --frames 100 --out lengths.png

FITS: a ``fit-kitti`` / ``bench_accuracy.py`` output folder (``data/``, ``frames/``); SYNTH:
the ``synth-kitti`` folder it was fitted on.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from data_tools.kitti import read_labels  # noqa: E402
from fit.evaluation.box_quality import collect_matches, quality_table  # noqa: E402
from fit.config import FitConfig  # noqa: E402


def lengths(fits: Path, synth: Path, frames: int) -> tuple[np.ndarray, np.ndarray, dict]:
    """(true, fitted) lengths (N,) metres of the matched cars and their ``quality_table``."""
    ids = [f"{i:06d}" for i in range(frames)]
    missing = [f for f in ids if not (fits / "data" / f"{f}.txt").is_file()]
    if missing:
        raise SystemExit(f"{fits}: frame {missing[0]} is not fitted ({len(missing)} of {frames} missing)")
    truth = {f: read_labels(synth / "training" / "label_2" / f"{f}.txt") for f in ids}
    fitted = {f: read_labels(fits / "data" / f"{f}.txt") for f in ids}
    matches = collect_matches(truth, fitted, ids, 0.5, max_depth=40.0)
    return matches.true_dims[:, 2], matches.fit_dims[:, 2], quality_table(matches)


def pyplot():
    """matplotlib's pyplot on the Agg backend (no display needed)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def save_sheet(figure, out: Path) -> None:
    """Write ``figure`` to ``out`` (its folder made if needed) and close it."""
    figure.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    figure.savefig(out, dpi=90, bbox_inches="tight")
    pyplot().close(figure)


def draw(panels: list[tuple[str, np.ndarray, np.ndarray, dict]], out: Path) -> None:
    plt = pyplot()
    mean = FitConfig().mean_dims[2]
    every = np.concatenate([np.concatenate([t, f]) for _, t, f, _ in panels])
    low, high = float(every.min()) - 0.1, float(every.max()) + 0.1
    figure, axes = plt.subplots(1, len(panels), figsize=(4.2 * len(panels), 5.0), squeeze=False)
    for axis, (name, true, fit, quality) in zip(axes[0], panels):
        length = quality["length"]
        axis.plot([low, high], [low, high], color="0.6", lw=1)
        axis.axhline(mean, color="tab:red", lw=0.8, ls="--")
        axis.scatter(true, fit, s=8, alpha=0.6)
        axis.set_xlim(low, high)
        axis.set_ylim(low, high)
        axis.set_aspect("equal")
        axis.set_xlabel("true length (m)")
        axis.set_title(
            f"{name}\nmedian |error| {100 * length['median_rel_error']:.1f} %, r {length['pearson']:.2f}, "
            f"pinned {100 * length['pinned']:.0f} %\n{len(true)} cars; dashed: the prior's mean",
            fontsize=9,
        )
    axes[0][0].set_ylabel("fitted length (m)")
    save_sheet(figure, out)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument(
        "--run", nargs=3, action="append", required=True, metavar=("NAME", "FITS", "SYNTH"), help="one panel"
    )
    parser.add_argument("--frames", type=int, default=100)
    parser.add_argument("--out", type=Path, required=True, help="the sheet to write (.png)")
    args = parser.parse_args()
    panels = []
    for name, fits, synth in args.run:
        true, fit, quality = lengths(Path(fits), Path(synth), args.frames)
        length = quality["length"]
        print(
            f"{name:28s} {len(true):5d} cars  median |error| {100 * length['median_rel_error']:5.2f} %  "
            f"r {length['pearson']:.2f}  pinned {100 * length['pinned']:.0f} %"
        )
        panels.append((name, true, fit, quality))
    draw(panels, args.out)
    print(f"sheet: {args.out}")


if __name__ == "__main__":
    main()
