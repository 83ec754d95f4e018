"""The heading cue on finished fits: flips and AOS without it and with it, on the same boxes.

The cue acts after the fit and changes only which way a box faces (``fit.cues.heading``), so a
``fit-kitti`` folder fitted with ``heading_cue: none`` holds everything needed to measure it:
this reruns the cue on each frame's fitted cars (``apply_heading_cue``, the code ``fit-kitti``
runs) and scores both versions with ``bench_accuracy.table``. Rows:

- ``fit alone``: the folder's boxes as they are (the baseline);
- ``fit + cue (t, k)``: turned by the rule at threshold t and margin weight k, the config's
  values first, then each ``--sweep`` pair (for tuning on a tuning set only);
- the cue's own front / back accuracy on the matched cars when told their true axis;
- with ``--sheet PNG``, a picture of the cars the config's rule turned: each crop's depth inside
  its mask, framed green where the turn made the heading right, red where it made it wrong.

    .venv/bin/python benchmarks/bench_heading_cue.py --fits OUT --synth SYNTH_DIR [--frames 100] \\
        [--config configs/fit.yaml] [--weights W.safetensors] [--sweep 0 0 1 0 1 20] [--sheet turned.png]
"""

from __future__ import annotations

import argparse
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
from fit.config import load_fit_config  # noqa: E402
from fit.records import FrameFit  # noqa: E402
from fit.cues.training import matched_car  # noqa: E402
from fit.cues.heading import apply_heading_cue, cue_crops, cue_net  # noqa: E402
from fit.evidence.inputs import DepthSource, load_frame  # noqa: E402
from fit.report.run_folder import read_frame_fit  # noqa: E402


def frames_of(fits: Path, synth: Path, frame_ids: list[str]):
    """(frame id, inputs, FrameFit rebuilt from the folder, truth) for each frame."""
    training = synth / "training"
    for frame in frame_ids:
        inputs = load_frame(training, frame, training / "detections", DepthSource(training / "depth"))
        truth = read_labels(training / "label_2" / f"{frame}.txt")
        yield frame, inputs, read_frame_fit(fits, frame), truth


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


def turned_tiles(inputs, result: FrameFit, truth, size: int) -> list[tuple[np.ndarray, bool | None]]:
    """(crop (S, S, 3), whether the turned heading is right, None without a matching label) of
    each car the cue turned."""
    from fit.evaluation.box_quality import heading_error

    tiles = []
    for car in result.cars:
        if not car.turned_by_cue:
            continue
        crop = cue_crops(inputs, [car.detection], size)[0].numpy()
        label = matched_car(inputs.detections.boxes[car.detection], truth)
        right = None if label is None else bool(heading_error(car.rotation_y, truth.rotation_y[label]) < math.pi / 2)
        tiles.append((crop, right))
    return tiles


def write_sheet(path: Path, tiles: list, columns: int = 12, limit: int = 96) -> None:
    """Each tile: the depth offset in grey inside the mask, framed green (right), red (wrong) or
    grey (no label)."""
    import cv2

    size = tiles[0][0].shape[0] if tiles else 64
    rows = max(1, math.ceil(min(len(tiles), limit) / columns))
    sheet = np.full((rows * (size + 4), columns * (size + 4), 3), 255, np.uint8)
    for k, (crop, right) in enumerate(tiles[:limit]):
        grey = np.clip(0.5 + crop[..., 1] / 3, 0, 1) * (crop[..., 0] > 0.5)
        tile = np.repeat((grey * 255).astype(np.uint8)[..., None], 3, axis=2)
        colour = (200, 200, 200) if right is None else ((0, 170, 0) if right else (0, 0, 220))
        r, c = divmod(k, columns)
        y, x = r * (size + 4), c * (size + 4)
        sheet[y : y + size + 4, x : x + size + 4] = colour
        sheet[y + 2 : y + 2 + size, x + 2 : x + 2 + size] = tile
    path.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(path), sheet)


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
    parser.add_argument("--sheet", type=Path, help="PNG: the crops of the cars the config's rule turned")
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
    tiles = []
    counts = dict.fromkeys(rules, 0)
    right = total = 0
    for frame, inputs, fit, truth in frames_of(args.fits, args.synth, frame_ids):
        if any(c.turned_by_cue is not None for c in fit.cars):
            parser.error(f"{args.fits}: fitted with a heading cue already; refit with --set heading_cue=none")
        for rule in rules:
            result = apply_heading_cue(fit, inputs, net, *rule)
            turned[rule][frame] = result.labels
            counts[rule] += sum(bool(c.turned_by_cue) for c in result.cars)
            if args.sheet and rule == rules[0]:
                tiles += turned_tiles(inputs, result, truth, net.config.crop_size)
        for index, box in enumerate(inputs.detections.boxes):
            label = matched_car(box, truth)
            if label is None or truth.location[label, 2] > 40:
                continue
            alpha = torch.tensor([truth.alpha[label]], dtype=torch.float32)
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
    if args.sheet:
        write_sheet(args.sheet, tiles)
        print(f"contact sheet of the cars the cue turned: {args.sheet} (green: now right, red: now wrong)")
    share = 100 * right / total if total else math.nan
    print(f"cue alone, told the true axis: the right front for {share:.1f} % of {total} detected cars under 40 m")


if __name__ == "__main__":
    main()
