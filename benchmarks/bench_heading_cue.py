"""The heading cue on finished fits: flips and AOS without it and with it, on the same boxes.

The cue acts after the fit and changes only which way a box faces (``fit.heading_cue``), so a
``fit-kitti`` folder fitted with ``heading_cue: none`` holds everything needed to measure it:
this reruns the cue on each frame's fitted cars (``apply_heading_cue``, the code ``fit-kitti``
runs) and scores both versions with ``bench_accuracy.table``. Rows:

- ``fit alone``: the folder's boxes as they are (the baseline);
- ``fit + cue (t, k)``: turned by the rule at threshold t and margin weight k, the config's
  values first, then each ``--sweep`` pair (for tuning on a tuning set only);
- the cue's own front / back accuracy on the matched cars when told their true axis.

    .venv/bin/python benchmarks/bench_heading_cue.py --fits OUT --synth SYNTH_DIR [--frames 100] \\
        [--config configs/fit.yaml] [--weights W.safetensors] [--sweep 0 0 1 0 1 20]
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import tempfile
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from bench_accuracy import table  # noqa: E402
from data_tools.kitti import format_labels, read_frame_ids, read_labels  # noqa: E402
from fit.box_overlap import image_overlap  # noqa: E402
from fit.config import load_fit_config  # noqa: E402
from fit.fitter import FrameFit  # noqa: E402
from fit.heading_cue import apply_heading_cue, cue_crops, cue_net  # noqa: E402
from fit.inputs import DepthSource, load_frame  # noqa: E402


def frames_of(fits: Path, synth: Path, frame_ids: list[str]):
    """(frame id, inputs, FrameFit rebuilt from the folder, truth) for each frame."""
    training = synth / "training"
    for frame in frame_ids:
        record = json.loads((fits / "frames" / f"{frame}.json").read_text())
        labels = read_labels(fits / "data" / f"{frame}.txt")
        inputs = load_frame(training, frame, training / "detections", DepthSource(training / "depth"))
        truth = read_labels(training / "label_2" / f"{frame}.txt")
        yield frame, inputs, FrameFit(frame, labels, record["cars"], {}), truth


def score(fits: Path, synth: Path, frame_ids: list[str], turned: dict | None) -> dict:
    """bench_accuracy's table of the folder's boxes, or of ``turned`` ({frame: Labels})."""
    if turned is None:
        return table(synth, fits, frame_ids)
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp)
        (out / "data").mkdir()
        (out / "frames").symlink_to((fits / "frames").resolve())
        for frame, labels in turned.items():
            (out / "data" / f"{frame}.txt").write_text(format_labels(labels))
        return table(synth, out, frame_ids)


def row(name: str, result: dict, turned: int | None) -> str:
    quality = result["quality"]
    return (
        f"{name:28s} {turned if turned is not None else '':>7} {100 * quality['flip_rate']:6.1f} % "
        f"{quality['matched']:7d} {result['aos']['R40']['0.70'][1]:8.1f} {result['3d']['R40']['0.50'][1]:9.1f}"
    )


def percent(quality: dict) -> str:
    rate = quality.get("flip_rate")
    return f"{100 * rate:5.1f} %" if rate is not None else "    - "


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--fits", type=Path, required=True, help="fit-kitti output folder (heading_cue: none)")
    parser.add_argument("--synth", type=Path, required=True, help="the synth-kitti folder it was fitted on")
    parser.add_argument("--frames", type=int, default=100)
    parser.add_argument("--config", type=Path, default=ROOT / "configs" / "fit.yaml", help="its rule and its cue")
    parser.add_argument("--weights", type=str, help="a train-heading .safetensors instead of the config's cue")
    parser.add_argument("--sweep", type=float, nargs="*", default=[], help="further (threshold, margin weight) pairs")
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args()
    if len(args.sweep) % 2:
        parser.error("--sweep takes pairs: threshold margin_weight ...")
    torch.set_num_threads(args.threads)
    config = load_fit_config(args.config)
    net = cue_net(args.weights or config.heading_cue, "cpu")
    if net is None:
        parser.error("the config's heading_cue is none: pass --weights or a config with a cue")
    frame_ids = read_frame_ids(args.synth / "ImageSets" / "val.txt")[: args.frames]
    rules = [(config.heading_cue_threshold, config.heading_cue_margin_weight)]
    rules += list(zip(args.sweep[::2], args.sweep[1::2]))
    turned = {rule: {} for rule in rules}
    counts = dict.fromkeys(rules, 0)
    right = total = 0
    for frame, inputs, fit, truth in frames_of(args.fits, args.synth, frame_ids):
        if any(c.get("turned_by_cue") is not None for c in fit.cars):
            parser.error(f"{args.fits}: fitted with a heading cue already; refit with --set heading_cue=none")
        for rule in rules:
            result = apply_heading_cue(fit, inputs, net, *rule)
            turned[rule][frame] = result.labels
            counts[rule] += sum(c.get("turned_by_cue", False) for c in result.cars)
        cars = np.flatnonzero(truth.type == "Car")
        for index, box in enumerate(inputs.detections.boxes):
            overlap = image_overlap(np.asarray(box)[None], truth.bbox[cars]) if len(cars) else np.zeros(0)
            if not len(overlap) or overlap.max() < 0.5 or truth.location[cars[overlap.argmax()], 2] > 40:
                continue
            alpha = torch.tensor([truth.alpha[cars[overlap.argmax()]]], dtype=torch.float32)
            right += int(net.turn_probability(cue_crops(inputs, [index], net.config.crop_size), alpha)[0] < 0.5)
            total += 1
    print(f"{args.fits} on {args.synth.name}, {len(frame_ids)} frames; cars under 40 m matched at BEV IoU 0.5")
    print(f"{'':28s} {'turned':>7} {'flipped':>8} {'matched':>7} {'AOS@0.7':>8} {'3D@0.5 m':>9}")
    alone = score(args.fits, args.synth, frame_ids, None)
    print(row("fit alone", alone, None))
    results = {rule: score(args.fits, args.synth, frame_ids, turned[rule]) for rule in rules}
    for rule, result in results.items():
        print(row(f"fit + cue (t {rule[0]:g}, k {rule[1]:g})", result, counts[rule]))
    print("by view (flipped: fit alone -> fit + cue at the config's rule):")
    for view, quality in alone["quality"]["flip_by_view"].items():
        after = results[rules[0]]["quality"]["flip_by_view"][view]
        if quality["matched"]:
            print(f"  {view:36s} {quality['matched']:4d} cars {percent(quality)} -> {percent(after)}")
    with_cue = results[rules[0]]["by_model"]
    if with_cue:
        print("by car model (flipped: fit alone -> fit + cue at the config's rule):")
        for model, quality in alone["by_model"].items():
            after = with_cue[model]
            print(f"  {model:36s} {quality['matched']:4d} cars {percent(quality)} -> {percent(after)}")
    share = 100 * right / total if total else math.nan
    print(f"cue alone, told the true axis: the right front for {share:.1f} % of {total} detected cars under 40 m")


if __name__ == "__main__":
    main()
