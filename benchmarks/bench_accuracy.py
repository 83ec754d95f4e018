"""fit-kitti accuracy on synth-kitti frames made with cars the prior never saw.

    PYOPENGL_PLATFORM=osmesa .venv/bin/python benchmarks/bench_accuracy.py --frames 200 --out outputs/accuracy \\
        [--noise none default harsh] [--ablations [NAME ...]] [--ablation-frames 50] [--shard I/N] [--weights W]

Makes (once) a synth-kitti set per noise preset from ``make-cars --seed 424242`` (a seed the
bundled prior's training cars do not use), fits it with ``fit-kitti`` semantics in this process
(resumable: frames already in OUT/<run>/data are kept), evaluates, and prints the paper's
tables: AP|R40, then AP|R11, at IoU 0.7 and 0.5, 3D and BEV, easy / moderate / hard. With
``--ablations`` the paper's switches run side by side under ``default`` on the first
``--ablation-frames`` frames (all of them, or only those named). Sharding splits the frames of
every run, so two processes (``--shard 0/2``, ``--shard 1/2``) use both cores, after one
``--make-sets-only`` run makes the frames; run once more without --shard to print.

``--cars DIR`` places other car models (a folder of ShapeNet-layout or Gazebo models, as
``synth-kitti --cars`` takes) instead, e.g. ``../shared/meshes/gazebo_cars``: real CAD cars of other makers than the
project's generator; give each car set its own ``--out``. Sets made by synth-kitti list each
label's car model (``training/label_models.json``), and the quality tables end with one row a
model: matched cars, flips, and each dimension's error beside its fitted median.

``--depth-kinds metric inverse-relative`` adds, under ``default`` noise, a run whose depth maps
are the same noisy metres turned into affine-invariant inverse depth, ``r = a / w + b`` with
a random a in [0.1, 100] (log-uniform) and b in [-0.02, 0.2] a per frame (written once as
``synth_default/training/depth_inverse/<id>.npy``), read back by fit-kitti's own
``--depth-kind inverse-relative`` path (``fit.evidence.inputs.load_frame``); pixels without depth (the
sky) get r = b, as if infinitely far. A frame that path refuses (too little road) keeps no
labels and counts as missed.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from data_tools.kitti import read_labels  # noqa: E402
from fit.config import FitConfig  # noqa: E402
from fit.report.run_folder import frame_done, write_frame  # noqa: E402
from fit.report.run_folder import heading_margins, read_record  # noqa: E402
from fit.fitter import fit_frame  # noqa: E402
from fit.evidence.inputs import DepthSource, FrameError, load_frame, read_depth  # noqa: E402
from fit.evaluation.box_quality import VIEWS  # noqa: E402
from fit.evaluation.kitti_eval import evaluate  # noqa: E402
from prior import keep_freed_memory  # noqa: E402
from prior.weights import load_decoder  # noqa: E402

ABLATIONS = {
    "full": {},
    "without depth loss": {"depth_weight": 0.0},
    "depth loss only": {
        "pixel_weight": 0.0,
        "box_weight": 0.0,
        "mask_weight": 0.0,
        "dimension_weight": 0.0,
        "ground_weight": 0.0,
    },
    "ground loss off (paper)": {"ground_weight": 0.0},
    "random shapes": {"shapes": "random"},
    "cuboids": {"shapes": "cuboid"},
    "confidence off": {"confidence": "none"},
    "depth init mean (paper)": {"depth_init": "mean"},
    "depth calibration off (paper)": {"depth_calibration": "none"},
    "scorer ssim": {"scorer": "ssim"},
    "hypotheses without h+180 (paper)": {"hypotheses": ["h", "h+15", "h-15", "-h", "random"]},
    "dimension prior L1 (paper)": {"dimension_prior": "l1", "dimension_weight": 0.1},
    "hypotheses scored at full size": {"hypothesis_scale": 1.0},
}


def make_set(
    out: Path, noise: str, frames: int, cars: Path | None = None, scene: str | None = None, seed: int = 11
) -> Path:
    """OUT/synth_<noise>, made once: ``frames`` synth-kitti frames (``seed``) of ``cars`` (a folder
    of ShapeNet-layout or Gazebo models; default: 60 ``make-cars --seed 424242`` cars made in OUT/cars),
    in synth-kitti's scenes or those of the shipped synth config ``scene`` (e.g. ``near``)."""
    synth = out / f"synth_{noise}"
    if (synth / "ImageSets" / "val.txt").is_file() and len(
        (synth / "ImageSets" / "val.txt").read_text().split()
    ) >= frames:
        return synth
    if cars is None:
        cars = out / "cars"
    if cars == out / "cars" and not (cars / "02958343").is_dir():
        subprocess.run(
            [
                sys.executable,
                "-m",
                "data_tools.make_cars_cli",
                "--out",
                str(cars),
                "--count",
                "60",
                "--seed",
                "424242",
                "--sheet",
                "24",
            ],
            check=True,
            cwd=ROOT,
        )
    subprocess.run(
        [
            sys.executable,
            "-m",
            "data_tools.synth_kitti_cli",
            "--out",
            str(synth),
            "--frames",
            str(frames),
            "--seed",
            str(seed),
            "--cars",
            str(cars),
            "--noise",
            noise,
            *(["--config", scene] if scene else []),
        ],
        check=True,
        cwd=ROOT,
    )
    return synth


def inverse_depth_set(synth: Path, frame_ids: list[str]) -> Path:
    """The set's noisy metric maps as inverse-relative ones under a random scale and shift a frame."""
    import numpy as np

    folder = synth / "training" / "depth_inverse"
    folder.mkdir(exist_ok=True)
    for frame_id in frame_ids:
        target = folder / f"{frame_id}.npy"
        if target.is_file():
            continue
        metres = read_depth(synth / "training" / "depth", frame_id)
        rng = np.random.default_rng([29, int(frame_id)])
        scale = 10 ** rng.uniform(-1, 2)
        shift = scale * rng.uniform(-0.02, 0.2)
        inverse = np.where(metres > 0, scale / np.where(metres > 0, metres, 1.0) + shift, shift).astype(np.float32)
        np.save(folder.with_name(f".{target.name}"), inverse)
        folder.with_name(f".{target.name}").replace(target)
    return folder


def run(
    decoder,
    synth: Path,
    out: Path,
    config: FitConfig,
    frame_ids: list[str],
    shard: tuple[int, int],
    depth_kind: str = "metric",
) -> None:
    from data_tools.kitti import Labels

    from fit.records import FrameFit

    training = synth / "training"
    (out / "data").mkdir(parents=True, exist_ok=True)
    (out / "frames").mkdir(exist_ok=True)
    depth = (
        DepthSource(training / "depth")
        if depth_kind == "metric"
        else DepthSource(inverse_depth_set(synth, frame_ids), depth_kind)
    )
    for frame_id in frame_ids[shard[0] :: shard[1]]:
        if frame_done(out, frame_id):
            continue
        try:
            inputs = load_frame(training, frame_id, training / "detections.json", depth, config.camera_height)
        except FrameError as error:  # refused: no labels, every car of the frame missed
            write_frame(out, FrameFit(frame_id, Labels(), [], {"refused": str(error)}), 0.0)
            continue
        fit = fit_frame(inputs, decoder, config)
        write_frame(out, fit, fit.timings.get("total", 0.0))


def table(synth: Path, out: Path, frame_ids: list[str]) -> dict | None:
    """The run's KITTI AP table, plus (under "quality") the flip rate and dimension errors of
    cars under 40 m matched at BEV IoU 0.5 (``fit.evaluation.box_quality``); None until every frame is fitted."""
    from fit.evaluation.box_quality import collect_matches, quality_table
    from fit.evaluation.car_groups import car_groups

    if not all(frame_done(out, f) for f in frame_ids):
        return None
    gt = {f: read_labels(synth / "training" / "label_2" / f"{f}.txt") for f in frame_ids}
    pred = {f: read_labels(out / "data" / f"{f}.txt") for f in frame_ids}
    margins = {f: heading_margins(read_record(out, f)["cars"]) for f in frame_ids}
    result = evaluate(gt, pred, frame_ids, classes=["Car"], ious=[0.7, 0.5])
    matches = collect_matches(gt, pred, frame_ids, 0.5, max_depth=40.0, margins=margins)
    return {
        **result.ap["Car"],
        "quality": quality_table(matches),
        "by_model": by_model(synth, gt, pred, frame_ids, margins),
        "groups": car_groups(gt, pred, frame_ids),
    }


def by_model(synth: Path, gt: dict, pred: dict, frame_ids: list[str], margins: dict) -> dict:
    """``{model id: quality table + "label_dims" and "fitted_dims" (h, w, l medians)}`` of the
    true cars of each car model (synth-kitti's ``label_models.json``; empty for a set without
    it). A model's labels share one size, so its Pearson r says nothing; the fitted median does."""
    from fit.evaluation.box_quality import collect_matches, quality_table

    path = synth / "training" / "label_models.json"
    if not path.is_file():
        return {}
    models = json.loads(path.read_text())
    tables = {}
    for model in sorted({m for f in frame_ids for m in models.get(f, []) if m is not None}):
        only = {f: gt[f].select(np.array([m == model for m in models[f]], dtype=bool)) for f in frame_ids}
        dims = np.concatenate([only[f].dimensions for f in frame_ids])
        matches = collect_matches(only, pred, frame_ids, 0.5, max_depth=40.0, margins=margins)
        fitted = np.median(matches.fit_dims, axis=0).round(2).tolist() if len(matches) else None
        tables[model] = {
            **quality_table(matches),
            "label_dims": np.median(dims, axis=0).round(2).tolist(),
            "fitted_dims": fitted,
        }
    return tables


def print_quality(results: dict) -> None:
    """What AP cannot see, a row a run: matched cars, AOS, flips, size errors; then flips and size
    errors by view, and flips by heading margin."""
    print(
        f"\n{'run (cars < 40 m, BEV IoU >= 0.5)':34s} {'matched':>7s} {'AOS@0.7 m':>9s} {'flipped':>7s} "
        f"{'yaw med':>7s} " + " ".join(f"{d + ' err/r/pin':>22s}" for d in ("h", "w", "l"))
    )
    for name, ap in results.items():
        if ap is None:
            continue
        quality = ap["quality"]
        if not quality["matched"]:
            print(f"{name:34s} {0:7d}")
            continue
        cells = [
            f"{100 * quality[d]['median_rel_error']:4.1f}% / {quality[d]['pearson']:5.2f} / "
            f"{100 * quality[d]['pinned']:3.0f}%"
            for d in ("height", "width", "length")
        ]
        print(
            f"{name:34s} {quality['matched']:7d} {ap['aos']['R40']['0.70'][1]:9.1f} {100 * quality['flip_rate']:6.1f}% "
            f"{quality['median_heading_deg']:6.1f}d " + " ".join(f"{c:>22s}" for c in cells)
        )
    print(f"\n{'flipped by view (cars matched)':34s} " + " ".join(f"{v:>16s}" for v in VIEWS))
    for name, ap in results.items():
        if ap is None or not ap["quality"]["matched"]:
            continue
        views = ap["quality"]["flip_by_view"]
        cells = [
            f"{100 * views[v]['flip_rate']:5.1f}% ({views[v]['matched']:4d})" if views[v]["matched"] else "-"
            for v in VIEWS
        ]
        print(f"{name:34s} " + " ".join(f"{c:>16s}" for c in cells))
    print(f"\n{'size error by view (h / w / l, cars)':34s} " + " ".join(f"{v:>24s}" for v in VIEWS))
    for name, ap in results.items():
        views = ap["quality"].get("size_by_view") if ap is not None and ap["quality"]["matched"] else None
        if views:
            cells = [
                "/".join(f"{100 * views[v][d]:.1f}" for d in ("height", "width", "length"))
                + f" % ({views[v]['matched']:4d})"
                if views[v]["matched"]
                else "-"
                for v in VIEWS
            ]
            print(f"{name:34s} " + " ".join(f"{c:>24s}" for c in cells))
    quarters = ("least sure", "2nd", "3rd", "surest")
    print(f"\n{'flipped by heading margin (quarters)':34s} " + " ".join(f"{q:>16s}" for q in quarters))
    for name, ap in results.items():
        groups = ap["quality"].get("flip_by_margin") if ap is not None and ap["quality"]["matched"] else None
        if groups:
            cells = [f"{100 * g['flip_rate']:5.1f}% ({g['matched']:4d})" for g in groups]
            print(f"{name:34s} " + " ".join(f"{c:>16s}" for c in cells))
    if any(ap is not None and ap.get("by_model") for ap in results.values()):
        print(
            f"\n{'by car model (label h, w, l m)':56s} {'matched':>7s} {'flipped':>7s}   h, w, l: err / fitted median"
        )
        for name, ap in results.items():
            for model, quality in (ap or {}).get("by_model", {}).items():
                row = f"{name[:24]} {model} {quality['label_dims']}"
                if not quality["matched"]:
                    print(f"{row:56s} {0:7d}")
                    continue
                cells = [
                    f"{100 * quality[d]['median_rel_error']:4.1f}% / {fitted:4.2f}"
                    for d, fitted in zip(("height", "width", "length"), quality["fitted_dims"])
                ]
                print(f"{row:56s} {quality['matched']:7d} {100 * quality['flip_rate']:6.1f}%   " + "   ".join(cells))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--frames", type=int, default=200)
    parser.add_argument("--out", type=Path, default=ROOT / "outputs" / "accuracy")
    parser.add_argument(
        "--noise",
        nargs="+",
        default=["none", "default", "harsh"],
        help="synth-kitti noise presets, one run each; 'family' stands for the whole depth-robustness family "
        "(data_tools.noise.DEPTH_FAMILY: other depth error structures at about default's abs-rel)",
    )
    parser.add_argument(
        "--ablations",
        nargs="*",
        metavar="NAME",
        help="run the paper's switches under default noise: all of them, or only those named "
        "(e.g. 'random shapes' cuboids)",
    )
    parser.add_argument("--ablation-frames", type=int, default=50)
    parser.add_argument(
        "--depth-kinds",
        nargs="+",
        default=["metric"],
        choices=["metric", "inverse-relative"],
        help="depth inputs under default noise: metric (the preset run) and/or inverse-relative (see above)",
    )
    parser.add_argument("--weights", type=Path)
    parser.add_argument(
        "--cars",
        type=Path,
        help="car models to place (ShapeNet-layout or Gazebo models, e.g. ../shared/meshes/gazebo_cars; "
        "default: 60 make-cars --seed 424242 cars, made in OUT/cars)",
    )
    parser.add_argument(
        "--config",
        type=Path,
        default=ROOT / "configs" / "fit.yaml",
        help="fit config, read as fit-kitti --config reads it: the keys it leaves out keep "
        "configs/fit.yaml's values (default: configs/fit.yaml)",
    )
    parser.add_argument(
        "--scene",
        help="a shipped synth-kitti config by name for the scenes (e.g. near: configs/synth_near.yaml, a street "
        "of near parked cars, many cut by the image edge); give it its own --out",
    )
    parser.add_argument(
        "--seed",
        type=int,
        default=11,
        help="synth-kitti's seed for the frames (11: the held-out rows of benchmarks/RESULTS.md; another seed "
        "makes a tuning set apart from them; give it its own --out)",
    )
    parser.add_argument("--shard", default="0/1")
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument(
        "--make-sets-only",
        action="store_true",
        help="only make the synth-kitti sets (run this once before starting shards)",
    )
    args = parser.parse_args()
    from fit.config import load_fit_config

    torch.set_num_threads(args.threads)
    keep_freed_memory()
    shard = tuple(int(v) for v in args.shard.split("/"))
    decoder = load_decoder(args.weights)
    for p in decoder.parameters():
        p.requires_grad_(False)
    base = load_fit_config(args.config)
    from data_tools.noise import DEPTH_FAMILY

    args.noise = [name for entry in args.noise for name in (DEPTH_FAMILY if entry == "family" else [entry])]
    runs = [(f"noise {n}", n, base, args.frames, "metric") for n in args.noise]
    runs += [
        (f"depth {kind} (default noise)", "default", base, args.frames, kind)
        for kind in args.depth_kinds
        if kind != "metric"
    ]
    if args.ablations is not None:
        unknown = sorted(set(args.ablations) - set(ABLATIONS))
        if unknown:
            parser.error(
                f"--ablations: unknown {', '.join(map(repr, unknown))}; known: {', '.join(map(repr, ABLATIONS))}"
            )
        runs += [
            (f"ablation: {name}", "default", replace(base, **changes), args.ablation_frames, "metric")
            for name, changes in ABLATIONS.items()
            if not args.ablations or name in args.ablations
        ]
    if args.make_sets_only:
        for noise in sorted({r[1] for r in runs}):
            make_set(args.out, noise, args.frames, args.cars, args.scene, args.seed)
        if "inverse-relative" in args.depth_kinds:
            inverse_depth_set(
                make_set(args.out, "default", args.frames, args.cars, args.scene, args.seed),
                [f"{i:06d}" for i in range(args.frames)],
            )
        return
    results = {}
    for name, noise, config, frames, depth_kind in runs:
        synth = make_set(args.out, noise, args.frames, args.cars, args.scene, args.seed)
        frame_ids = [f"{i:06d}" for i in range(frames)]
        folder = args.out / name.replace(":", "").replace(" ", "_").replace("+", "plus")
        if (
            config == base
            and noise == "default"
            and depth_kind == "metric"
            and "default" in args.noise
            and frames <= args.frames
        ):
            folder = args.out / "noise_default"  # the full method under default noise: the preset run's first frames
        run(decoder, synth, folder, config, frame_ids, shard, depth_kind)
        results[name] = table(synth, folder, frame_ids)
        refused = [
            f
            for f in frame_ids
            if frame_done(folder, f)
            and "refused" in json.loads((folder / "frames" / f"{f}.json").read_text())["timings"]
        ]
        if refused:
            print(f"{name}: {len(refused)} of {len(frame_ids)} frames refused (e.g. {refused[0]})")
    for metric in ("R40", "R11"):
        heads = [f"{box} AP{metric[1:]}@{iou} e/m/h" for box in ("3D", "BEV") for iou in ("0.7", "0.5")]
        print(f"\n{'run':34s} " + " ".join(f"{h:>22s}" for h in heads))
        for name, ap in results.items():
            if ap is None:
                print(f"{name:34s} (not all frames fitted yet)")
                continue
            cells = [ap[box][metric][iou] for box in ("3d", "bev") for iou in ("0.70", "0.50")]
            print(f"{name:34s} " + " ".join(f"{' / '.join(f'{v:5.1f}' for v in cell):>22s}" for cell in cells))
    print_quality(results)
    from fit.evaluation.car_groups import print_groups

    print_groups({name: ap["groups"] for name, ap in results.items() if ap is not None})
    (args.out / "results.json").write_text(json.dumps(results, indent=1))


if __name__ == "__main__":
    main()
