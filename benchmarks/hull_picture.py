"""Bird's-eye panels of single cars: the mask pixels the depth map lifts (``fit.objective.hull``), the true
box and the boxes two runs fitted, so that a box too short or too narrow for what the map shows
of the car can be seen rather than read from a median.

    .venv/bin/python benchmarks/hull_picture.py --synth GAZ/synth_none --run "hull off" OFF \\
        --run "hull on" ON --models pickup suv prius_hybrid --out docs/hull_boxes.png

SYNTH: a synth-kitti set (its ``label_models.json`` names each car's model); each run a
``bench_accuracy.py`` output folder of fits of it (``data/<id>.txt``). A panel a car: the first
cars under 40 m, in frame order, of each model listed, that every run fitted (BEV IoU >= 0.5).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from data_tools.kitti import box_corners, read_calibration, read_labels  # noqa: E402
from fit.evaluation.box_overlap import image_overlap  # noqa: E402
from fit.evaluation.box_quality import match_cars  # noqa: E402
from fit.evidence.lifted_points import hull_points  # noqa: E402
from fit.evidence.inputs import read_depth, read_npz_detections  # noqa: E402
from length_sheet import pyplot, save_sheet  # noqa: E402

COLOURS = ("tab:red", "tab:blue", "tab:orange", "tab:purple")


def footprint(labels, index: int) -> np.ndarray:
    """(5, 2) x, z of a label's box bottom, closed."""
    corners = box_corners(
        labels.dimensions[index : index + 1], labels.location[index : index + 1], labels.rotation_y[index : index + 1]
    )[0, :4][:, [0, 2]]
    return np.vstack([corners, corners[:1]])


def panels(synth: Path, runs: list[tuple[str, Path]], models: list[str], per_model: int) -> list[dict]:
    root = synth / "training"
    names = json.loads((root / "label_models.json").read_text())
    found, counts = [], {m: 0 for m in models}
    for frame in (synth / "ImageSets" / "val.txt").read_text().split():
        truth = read_labels(root / "label_2" / f"{frame}.txt")
        fits = [read_labels(folder / "data" / f"{frame}.txt") for _, folder in runs]
        pairs = [{i: j for i, j, _ in match_cars(truth, fit, 0.5, 40.0)} for fit in fits]
        for i, model in enumerate(names.get(frame, [])):
            if model not in counts or counts[model] >= per_model or not all(i in p for p in pairs):
                continue
            calib = read_calibration(root / "calib" / f"{frame}.txt")
            depth = read_depth(root / "depth_gt", frame)
            detections = read_npz_detections(root / "detections", frame, depth.shape)
            overlap = image_overlap(truth.bbox[i][None], detections.boxes)
            hull = hull_points(
                depth,
                detections.masks,
                np.array([int(np.argmax(overlap))]),
                calib.P2,
                np.ones(1),
                np.ones(1),
                count=4096,
            )
            points = hull.points[0][hull.valid[0] > 0].numpy()[:, [0, 2]]
            found.append(
                {
                    "title": f"{model}, frame {frame}",
                    "points": points,
                    "truth": footprint(truth, i),
                    "length": truth.dimensions[i, 2],
                    "fits": [(footprint(fit, p[i]), fit.dimensions[p[i], 2]) for fit, p in zip(fits, pairs)],
                }
            )
            counts[model] += 1
    return found


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--synth", type=Path, required=True)
    parser.add_argument("--run", nargs=2, action="append", metavar=("NAME", "FOLDER"), required=True)
    parser.add_argument("--models", nargs="+", default=["pickup", "suv", "prius_hybrid"])
    parser.add_argument("--per-model", type=int, default=2)
    parser.add_argument("--out", type=Path, default=ROOT / "docs" / "hull_boxes.png")
    args = parser.parse_args()
    runs = [(name, Path(folder)) for name, folder in args.run]
    found = panels(args.synth, runs, args.models, args.per_model)
    if not found:
        raise SystemExit("no car of those models was fitted by every run")
    plt = pyplot()
    columns = min(3, len(found))
    rows = -(-len(found) // columns)
    figure, axes = plt.subplots(rows, columns, figsize=(4.2 * columns, 4.2 * rows), squeeze=False)
    for axis, panel in zip(axes.flat, found):
        axis.scatter(*panel["points"].T, s=2, c="0.5", label="mask pixels, lifted")
        axis.plot(*panel["truth"].T, c="tab:green", lw=2, label=f"truth, l {panel['length']:.2f} m")
        for (name, _), (box, length), colour in zip(runs, panel["fits"], COLOURS):
            axis.plot(*box.T, c=colour, lw=1.5, label=f"{name}, l {length:.2f} m")
        axis.set_title(panel["title"], fontsize=9)
        axis.set_xlabel("x (m)")
        axis.set_ylabel("z (m, away from the camera)")
        axis.set_aspect("equal", adjustable="datalim")
        axis.legend(fontsize=7, loc="best")
    for axis in list(axes.flat)[len(found) :]:
        axis.axis("off")
    save_sheet(figure, args.out)
    print(f"{len(found)} cars -> {args.out}")


if __name__ == "__main__":
    main()
