"""How much front / back evidence the fit's loss holds: each car fitted from both of its sides.

3D IoU cannot see a car turned round, so a fit that turns cars round may still score well. This
asks whether the loss could tell the two sides apart at all. For every detected car of a
``synth-kitti`` set (matched to its label by 2D IoU >= 0.5, under ``--max-depth`` metres), three
fits of the same frame with the same config:

- as configured (the baseline: which side the fit picks on its own);
- started at the car's true allocentric angle, and started turned by pi, each with only the
  hypotheses that cannot turn a car round (``h``, ``h+15``, ``h-15``), so each fit stays on its side
  while the shape, texture, size and place adapt.

It prints, a row a loss term and for the total, the share of cars whose true-side fit ends
lower, and the same for the image terms (L_p + L_m + L_b) and for L_p + L_m + lambda_d L_d.
If the total prefers the true side for fewer cars than the configured fit already gets right,
no scorer of this loss can fix the flips: the evidence must come from elsewhere (the prior, the
inputs' resolution, another cue).

    PYOPENGL_PLATFORM=osmesa .venv/bin/python benchmarks/bench_heading_evidence.py --synth SYNTH_DIR \\
        [--frames 20] [--config configs/fit.yaml] [--threads 1]
"""

from __future__ import annotations

import argparse
import math
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from data_tools.kitti import read_frame_ids, read_labels  # noqa: E402
from fit.evaluation.box_overlap import image_overlap  # noqa: E402
from fit.evaluation.box_quality import heading_error  # noqa: E402
from fit.config import load_fit_config  # noqa: E402
from fit.fitter import FrameFitter  # noqa: E402
from fit.evidence.inputs import DepthSource, FrameError, load_frame  # noqa: E402
from fit.objective.losses import TERMS  # noqa: E402
from prior.weights import load_decoder  # noqa: E402

ONE_SIDE = ("h", "h+15", "h-15")  # hypotheses that cannot turn a car round
GROUPS = {"L_p + L_m + L_b (image)": ("pixel", "mask", "box"), "L_p + L_m + weighted L_d": ("pixel", "mask", "depth")}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--synth", type=Path, required=True, help="synth-kitti output folder")
    parser.add_argument("--frames", type=int, default=20)
    parser.add_argument("--config", type=Path, default=ROOT / "configs" / "fit.yaml")
    parser.add_argument("--max-depth", type=float, default=40.0, help="cars nearer than this (metres) count")
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args()
    if args.frames < 1:
        parser.error(f"--frames must be >= 1, got {args.frames}")
    torch.set_num_threads(args.threads)
    training = args.synth / "training"
    if not (training / "label_2").is_dir():
        parser.error(f"--synth {args.synth}: no training/label_2 (not a synth-kitti folder)")
    decoder = load_decoder()
    for p in decoder.parameters():
        p.requires_grad_(False)
    config = load_fit_config(args.config)
    one_side = replace(config, hypotheses=ONE_SIDE)
    weights = {name: getattr(config, f"{name}_weight") for name in TERMS}

    rows = []  # (configured fit right, {term: (true-side value, turned-side value)})
    for frame_id in read_frame_ids(args.synth / "ImageSets" / "val.txt")[: args.frames]:
        try:
            inputs = load_frame(training, frame_id, training / "detections.json", DepthSource(training / "depth"))
        except FrameError:
            continue
        labels = read_labels(training / "label_2" / f"{frame_id}.txt")
        cars = np.flatnonzero(labels.type == "Car")
        configured = FrameFitter(inputs, decoder, config)
        if not configured.num_cars or not cars.size:
            continue
        boxes = inputs.detections.boxes[configured.keep]
        overlap = image_overlap(boxes[:, None], labels.bbox[cars][None])
        truth = cars[overlap.argmax(axis=1)]
        counted = (overlap.max(axis=1) >= 0.5) & (labels.location[truth, 2] < args.max_depth)
        if not counted.any():
            continue
        fits = [configured.run()]
        for turn in (0.0, math.pi):
            fitter = FrameFitter(inputs, decoder, one_side)
            with torch.no_grad():
                fitter.set_alpha(torch.tensor(labels.alpha[truth] + turn, dtype=torch.float32))
            fits.append(fitter.run())
        for car in np.flatnonzero(counted):
            own, true_side, turned_side = (fit.cars[car] for fit in fits)
            right = heading_error(own.rotation_y, labels.rotation_y[truth[car]]) < math.pi / 2
            terms = {name: (true_side.losses[name], turned_side.losses[name]) for name in TERMS}
            rows.append((right, terms))
        print(f"frame {frame_id}: {len(rows)} cars so far", flush=True)
    if not rows:
        print("no cars matched")
        return
    right = np.array([r[0] for r in rows])

    def share(score) -> float:
        return float(np.mean([score(terms, 0) < score(terms, 1) for _, terms in rows]))

    print(f"\n{len(rows)} cars under {args.max_depth:g} m, {args.synth}, config {args.config.name}")
    print(f"the configured fit puts {100 * right.mean():.1f} % of them the right way round")
    print(f"\n{'the true side ends lower by':34s} {'share of cars':>13s}")
    print(f"{'total (weighted)':34s} {100 * share(lambda t, k: sum(weights[n] * t[n][k] for n in TERMS)):12.1f}%")
    for name, parts in GROUPS.items():
        print(f"{name:34s} {100 * share(lambda t, k, parts=parts: sum(weights[n] * t[n][k] for n in parts)):12.1f}%")
    for name in TERMS:
        if weights[name] > 0:
            print(f"{'L ' + name:34s} {100 * share(lambda t, k, name=name: t[name][k]):12.1f}%")


if __name__ == "__main__":
    main()
