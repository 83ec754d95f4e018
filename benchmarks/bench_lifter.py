"""The lifter against its teacher: trained on fit-kitti's boxes of N frames (auto-labels) or on
the true labels of the same N frames (the upper bound), measured on held-out frames.

    PYOPENGL_PLATFORM=osmesa .venv/bin/python benchmarks/bench_lifter.py \\
        --fits outputs/lift/fit_A outputs/lift/fit_B --frames 100 300 1000 \\
        --eval-set outputs/acc/synth_default --teacher outputs/acc/noise_default --out outputs/lifter_bench \\
        [--labels fitted true] [--set weighting=none] [--speed]

``--fits``: fit-kitti runs of frames with cars the evaluation never shows (here: ``make-cars --seed
515151`` cars in synth-kitti seeds 12 and 13); the first N frames with fitted cars of them, in
run and split order, are the training frames. ``--labels true`` trains the same lifter on the
set's ``label_2`` boxes matched to the same detections (2D IoU >= 0.5): only this benchmark reads
label_2, never train-lifter. ``--eval-set``: a synth-kitti set (its first ``--eval-frames``
frames) lifted by each lifter with ``lift-kitti``; ``--teacher``: fit-kitti's run on it.

Prints, a row a lifter and one for the teacher: 3D AP40 @0.7 / @0.5 (moderate), BEV AP40 @0.5,
AOS, flips, size errors (cars < 40 m matched at BEV IoU 0.5), training seconds (``--epochs``
passes over the examples, at least 500 steps and at most the config's max_steps); then the
calibration of the largest fitted-label lifter (its predicted sigma of log z against its
actual error, by quartile of the sigma); with ``--family DIR``, the largest fitted-label
lifter on every depth-family set under DIR; with ``--speed``, lift-kitti's frames a second and
peak memory beside fit-kitti's seconds a frame on the same frames (in turn, default flags).
Each lifter is trained once into OUT (rerun to print; delete a folder to retrain it).
"""

from __future__ import annotations

import argparse
import json
import math
import resource
import shutil
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from bench_accuracy import table  # noqa: E402
from data_tools.kitti import read_labels  # noqa: E402
from data_tools.config_file import parse_overrides  # noqa: E402
from fit.cues.training import matched_car  # noqa: E402
from fit.evidence.inputs import detection_boxes  # noqa: E402
from fit.lifter.examples import Examples, Target, run_examples, run_inputs  # noqa: E402
from fit.lifter.training import load_config, train  # noqa: E402


def truth_targets(run: Path, frame_id: str) -> list[Target] | None:
    """The frame's true ``Car`` labels matched to its detections, confidence 1 (the upper bound)."""
    given = _inputs(run)
    labels = read_labels(given.kitti_root / "label_2" / f"{frame_id}.txt")
    boxes, _ = detection_boxes(given.detections, frame_id)
    targets = []
    for index, box in enumerate(boxes):
        row = matched_car(box, labels)
        if row is not None:
            location = tuple(float(v) for v in labels.location[row])
            dims = tuple(float(v) for v in labels.dimensions[row])
            targets.append(Target(index, location, dims, float(labels.alpha[row]), 1.0))
    return targets


_RUNS: dict = {}
LIFT_SET: list[str] = []  # lift-kitti --set keys of this run (--lift-set)


def _inputs(run: Path):
    if run not in _RUNS:
        _RUNS[run] = run_inputs(run)
    return _RUNS[run]


def examples_of(kind: str, runs: list[Path], out: Path, config) -> Examples:
    """Every frame's examples of ``kind`` (fitted / true), cut once and kept in OUT."""
    done = sum(len(list((Path(run) / "data").glob("*.txt"))) for run in runs)  # a run fitted further: cut again
    path = out / f"examples_{kind}_{config.crop_size}_{config.jitters}_{done}.npz"
    if path.is_file():
        return Examples.load(path)
    from fit.lifter.examples import fitted_targets

    targets_of = fitted_targets if kind == "fitted" else truth_targets
    examples = run_examples(runs, config.crop_size, config.jitters, config.seed, True, targets_of)
    out.mkdir(parents=True, exist_ok=True)
    examples.save(path)
    return examples


def lift(weights: Path, eval_set: Path, frames: int, out: Path) -> Path:
    """lift-kitti of the eval set's first ``frames`` frames with ``weights`` into ``out`` (once)."""
    from fit.commands.lift_kitti import main as lift_kitti

    split = out.parent / f"eval_split_{frames}.txt"
    text = "".join(f"{i:06d}\n" for i in range(frames))
    if not split.is_file() or split.read_text() != text:  # rewritten, it would not match the runs made from it
        split.write_text(text)
    training = eval_set / "training"
    argv = ["--kitti-root", str(training), "--split", str(split), "--detections", str(training / "detections.json")]
    argv += ["--depth", str(training / "depth"), "--out", str(out), "--weights", str(weights), "--no-progress"]
    argv += ["--set", *LIFT_SET] if LIFT_SET else []
    if lift_kitti(argv) not in (0, 1):
        raise SystemExit(f"lift-kitti failed into {out}")
    return out


def row(name: str, result: dict | None, seconds: float | None) -> str:
    if result is None:
        return f"{name:34s} (not all frames done)"
    quality = result["quality"]
    size = " ".join(f"{100 * quality[d]['median_rel_error']:4.1f}%" for d in ("height", "width", "length"))
    cells = [
        result["3d"]["R40"]["0.70"][1],
        result["3d"]["R40"]["0.50"][1],
        result["bev"]["R40"]["0.50"][1],
        result["aos"]["R40"]["0.70"][1],
    ]
    trained = f"{seconds:8.0f}" if seconds is not None else f"{'-':>8s}"
    return (
        f"{name:34s} " + " ".join(f"{v:8.1f}" for v in cells)
        + f" {100 * quality['flip_rate']:6.1f}% {quality['matched']:7d}  {size:>20s} {trained}"
    )  # fmt: skip


def calibration(lifted: Path, eval_set: Path, frames: int) -> None:
    """The lifter's sigma of log z against its actual |log z error|, by quartile of the sigma."""
    sigma, error = [], []
    for i in range(frames):
        frame = f"{i:06d}"
        record = json.loads((lifted / "frames" / f"{frame}.json").read_text())
        labels = read_labels(eval_set / "training" / "label_2" / f"{frame}.txt")
        boxes, _ = detection_boxes(_detections(eval_set), frame)
        for car in record["cars"]:
            row_ = matched_car(boxes[car["detection"]], labels)
            if row_ is None or not car["finite"]:
                continue
            sigma.append(car["lifter"]["sigma"]["log_z"])
            error.append(abs(math.log(car["location"][2] / labels.location[row_][2])))
    sigma, error = np.array(sigma), np.array(error)
    edges = np.quantile(sigma, [0, 0.25, 0.5, 0.75, 1.0])
    print(f"\ncalibration ({lifted.name}, {len(sigma)} cars matched at 2D IoU 0.5): sigma of log z vs |log z error|")
    print(f"{'quartile':>10s} {'median sigma':>13s} {'median error':>13s} {'share err < sigma':>18s}")
    for q in range(4):
        pick = (sigma >= edges[q]) & (sigma <= edges[q + 1])
        inside = float((error[pick] < sigma[pick]).mean())
        print(f"{q + 1:>10d} {np.median(sigma[pick]):13.3f} {np.median(error[pick]):13.3f} {100 * inside:17.0f}%")
    print(f"{'r':>10s} {np.corrcoef(sigma, error)[0, 1]:13.2f}  (Pearson r of sigma and error)")


_DETECTIONS: dict = {}


def _detections(eval_set: Path):
    from fit.evidence.inputs import open_detections

    if eval_set not in _DETECTIONS:
        _DETECTIONS[eval_set] = open_detections(eval_set / "training" / "detections.json")
    return _DETECTIONS[eval_set]


def speed(weights: Path, eval_set: Path, frames: int, out: Path, fit_frames: int) -> None:
    """lift-kitti's frames a second (after start-up: from the first label file to the last) and
    peak memory, then fit-kitti's on its first ``fit_frames`` frames, both with default flags."""
    training = eval_set / "training"
    rates = {}
    for command, count, extra in (
        ("lift-kitti", frames, ["--weights", str(weights)]),
        ("fit-kitti", fit_frames, []),
    ):
        target = out / f"speed_{command}"
        if target.exists():
            shutil.rmtree(target)
        split = out / f"speed_split_{count}.txt"
        split.write_text("".join(f"{i:06d}\n" for i in range(count)))
        argv = [str(ROOT / ".venv" / "bin" / command), "--kitti-root", str(training), "--split", str(split)]
        argv += ["--detections", str(training / "detections.json"), "--depth", str(training / "depth")]
        argv += ["--out", str(target), "--no-progress", *extra]
        started = time.perf_counter()
        subprocess.run(argv, check=True, capture_output=True)
        wall = time.perf_counter() - started
        times = sorted(p.stat().st_mtime for p in (target / "data").glob("*.txt"))
        rates[command] = (len(times) - 1) / max(times[-1] - times[0], 1e-9)
        peak = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024
        summary = json.loads((target / "summary.json").read_text())
        print(
            f"{command:12s} {count:4d} frames: {rates[command]:7.2f} frames/s after "
            f"{summary['start_up_seconds']:.1f} s start-up, {wall:.1f} s wall in all; "
            f"peak memory of a process so far {peak:.0f} MiB"
        )
    print(f"lift-kitti gives {rates['lift-kitti'] / rates['fit-kitti']:.0f}x fit-kitti's frames a second")


def family(weights: Path, folder: Path, args) -> None:
    """The lifter on every depth-family set under ``folder`` (``synth_<member>``, made by
    ``bench_accuracy.py --make-sets-only --noise family --out FOLDER``), beside fit-kitti's run of
    the member (``noise_<member>``) where it is complete."""
    from data_tools.noise import DEPTH_FAMILY

    eval_ids = [f"{i:06d}" for i in range(args.eval_frames)]
    print(f"\n{'depth family (' + weights.parent.name + ')':34s} {'3D@0.7':>8s} {'3D@0.5':>8s} {'BEV@0.5':>8s} "
          f"{'AOS@0.7':>8s} {'flips':>7s} {'matched':>7s}  {'h / w / l err':>20s}")  # fmt: skip
    for member in DEPTH_FAMILY:
        synth = folder / f"synth_{member}"
        if not (synth / "ImageSets" / "val.txt").is_file():
            print(f"{member:34s} (no set: {synth})")
            continue
        teacher = folder / f"noise_{member}"
        if (teacher / "data").is_dir():
            print(row(f"{member}: fit-kitti", table(synth, teacher, eval_ids), None))
        lifted = lift(weights, synth, args.eval_frames, args.out / f"family_{weights.parent.name}_{member}")
        print(row(f"{member}: lifter", table(synth, lifted, eval_ids), None))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--fits", type=Path, nargs="+", required=True)
    parser.add_argument("--frames", type=int, nargs="+", default=[100, 300, 1000])
    parser.add_argument("--labels", nargs="+", default=["fitted", "true"], choices=["fitted", "true"])
    parser.add_argument("--eval-set", type=Path, default=ROOT / "outputs" / "acc" / "synth_default")
    parser.add_argument("--eval-frames", type=int, default=100)
    parser.add_argument("--teacher", type=Path, default=ROOT / "outputs" / "acc" / "noise_default")
    parser.add_argument("--out", type=Path, default=ROOT / "outputs" / "lifter_bench")
    parser.add_argument("--set", nargs="*", default=[], help="train-lifter config keys, e.g. weighting=none")
    parser.add_argument("--lift-set", nargs="*", default=[], help="lift-kitti --set keys, e.g. heading_cue=none")
    parser.add_argument("--tag", default="", help="a name for this --set's lifters (their folders and rows)")
    parser.add_argument(
        "--epochs", type=float, default=40, help="steps: this many passes over the examples, 500 to max_steps"
    )
    parser.add_argument("--family", type=Path, help="a folder of depth-family sets to lift with the largest lifter")
    parser.add_argument("--speed", action="store_true")
    parser.add_argument("--threads", type=int, default=2)
    args = parser.parse_args()
    import torch

    torch.set_num_threads(args.threads)
    LIFT_SET.extend(args.lift_set)
    lift_tag = "_" + "_".join(v.replace("=", "-") for v in args.lift_set) if args.lift_set else ""
    config = load_config(None, parse_overrides(args.set))
    eval_ids = [f"{i:06d}" for i in range(args.eval_frames)]
    header = (
        f"{'lifter (eval: ' + str(args.eval_frames) + ' frames)':34s} {'3D@0.7':>8s} {'3D@0.5':>8s} {'BEV@0.5':>8s} "
        f"{'AOS@0.7':>8s} {'flips':>7s} {'matched':>7s}  {'h / w / l err':>20s} {'train s':>8s}"
    )
    rows = [row("fit-kitti (the teacher)", table(args.eval_set, args.teacher, eval_ids), None)]
    largest = None
    for kind in args.labels:
        examples = examples_of(kind, args.fits, args.out, config)
        for frames in args.frames:
            name = f"{kind}_{frames}{'_' + args.tag if args.tag else ''}"
            model = args.out / f"lifter_{name}"
            about = model / "bench.json"
            if not about.is_file():
                subset = examples.take(np.flatnonzero(examples.frame < frames))
                steps = int(np.clip(args.epochs * len(subset) / config.batch, 500, config.max_steps))
                run_config = replace(config, max_steps=steps, decay_steps=steps // 2)
                started = time.perf_counter()
                train(run_config, args.fits, model, device="cpu", progress=True, examples=subset, log=None)
                seconds = time.perf_counter() - started
                about.write_text(
                    json.dumps({"seconds": seconds, "examples": len(subset), "config": run_config.to_dict()})
                )
            seconds = json.loads(about.read_text())["seconds"]
            weights, folder = model / "lifter.safetensors", args.out / f"lifted_{name}{lift_tag}"
            lifted = lift(weights, args.eval_set, args.eval_frames, folder)
            label = f"lifter, {kind} labels of {frames} frames{' ' + args.tag if args.tag else ''}{lift_tag}"
            rows.append(row(label, table(args.eval_set, lifted, eval_ids), seconds))
            if kind == "fitted":
                largest = lifted
    print(header)
    print("\n".join(rows))
    if largest is not None:
        calibration(largest, args.eval_set, args.eval_frames)
    if args.family is not None and largest is not None:
        family(Path(str(largest).replace("lifted_", "lifter_")) / "lifter.safetensors", args.family, args)
    if args.speed and largest is not None:
        print()
        weights = Path(str(largest).replace("lifted_", "lifter_")) / "lifter.safetensors"
        speed(weights, args.eval_set, args.eval_frames, args.out, 6)


if __name__ == "__main__":
    main()
