"""``fit-kitti``: 3D car labels from image, calibration, 2D detections and a depth map.

Example (a synth-kitti set; a KITTI training folder works the same way):
  fit-kitti --kitti-root synth/training --split synth/ImageSets/val.txt \\
      --detections synth/training/detections.json --depth synth/training/depth --out fits --viz

Config: the defaults are the best measured (configs/fit.yaml lists and documents every key);
--config NAME or FILE changes the keys the config lists (shipped by name from any folder:
paper, configs/fit_paper.yaml, the paper's settings; kitti, configs/fit_kitti.yaml, real KITTI
frames, the road plane fitted per frame), and
--set key=value changes single keys after it, e.g. --set steps=100 scorer=image.

Inputs:
  --kitti-root   image_2/<id>.png (or .jpg) and calib/<id>.txt (KITTI's P2 is used)
  --split        frame ids, one a line, used as given: 000123 (KITTI), 0000000123 (KITTI raw) or
                 any name of letters, digits, _ - . (an id listed twice is an error)
  --detections   a COCO results JSON: [{image_id, category_id, bbox [x, y, w, h], score,
                 segmentation {size, counts}}], RLE masks, as detectron2 and pycocotools write
                 them. image_id: the frame number (123 or "000123"), a file name
                 ("000123.png"), or an id of an images table [{id, file_name}] (a JSON object
                 {"images": [...], "annotations": [...]}, or --images DATASET.json), matched by
                 the file name's stem. Only --categories count (default: COCO car, id 3).
                 Or a folder of <id>.npz: masks (N, H, W) bool, boxes (N, 4) x1 y1 x2 y2,
                 scores (N,).
                 Scores must lie in [0, 1] and boxes be 4 finite numbers of positive size
                 inside the image: a frame breaking this is refused and recorded, not fitted.
                 Usable but dropped (listed in frames/<id>.json "dropped"): boxes under the
                 config's min_height (20 px). Boxes touching the image border are cars the
                 image cuts: fitted, their records say truncated and cut_edges.
  --depth        <id>.png: 16-bit, metres x 256, 0 = invalid (KITTI depth, lidar-depth maps);
                 <id>.npy / .npz (key "depth"): float metres, <= 0 or NaN = invalid. Anything
                 else needs --depth-scale (metres per stored unit, e.g. 0.001 for integer
                 millimetres; an integer array without it is refused). --depth-kind
                 inverse-relative reads affine-invariant inverse depth (MiDaS, Depth Anything's
                 relative models): each frame's scale and shift are fitted on the road below
                 the cars; a frame with too little road in view is refused with that reason.

Writes into OUT:
  manifest.json      what the results were made from (config, weights digest, inputs); a
                     rerun with other inputs stops and names the difference, unless --overwrite
  data/<id>.txt      KITTI labels with scores (eval-ready); empty when no usable detection;
  frames/<id>.json   every fitted variable, the final losses, the confidence terms, the
                     heading_margin per car (small: the car might face the other way; no IoU
                     can tell) and the pixels its mask was moved by onto the image's edges
                     (mask_offset_px), and the dropped detections with their reasons;
  errors.jsonl       one {"frame", "error"} line per frame that could not be fitted (all shards);
  summary.json       frames, cars, seconds per frame, failures, how many cars' masks moved
                     by each offset onto the image's edges (every frame under OUT);
  report.html        the run for a person: failures, pictures, every car in a sortable table, and
                     with KITTI_ROOT/label_2 the KITTI table, flips and size errors (fit-report
                     rebuilds it);
  viz/<id>.png, viz/<id>_bev.png, viz/<id>.glb (with --viz): renders over the image, a
                     bird's-eye view, and the frame's fitted cars posed in metres in one glTF
                     scene (camera frame turned y-up); a rerun with --viz draws what is missing.

Timing: a process first pays a one-time start-up (imports, the decoder's weights, the
compiled kernels of the renderer and the hypothesis scorer: compiled once after an install,
then loaded from numba's cache),
before its first frame; summary.json and the last line report it (start_up_seconds) apart
from the seconds a frame. benchmarks/RESULTS.md has both measured.

Runs are resumable: a frame whose outputs exist is skipped, and every file is written
atomically, so a killed run loses only the frame in flight. Each car's random numbers come
from (seed, frame id, its detection), so a resumed or sharded run gives the same labels as one
straight run.

Processes: by default (--workers auto) one single-thread worker process a core fits its share
of the frames, all in one progress bar; on a busy machine this keeps its speed where threads
that wait for cores would stall. Sharding: --shard I/N takes every N-th frame of the split
starting at I. Under torchrun (RANK
and WORLD_SIZE set) each process takes its share by rank, e.g. on two machines with 8 each:
  torchrun --nnodes=2 --node_rank=R --master_addr=HOST --nproc_per_node=8 -m fit.commands.fit_kitti \\
      --kitti-root ... --split ... --detections ... --depth ... --out OUT
(OUT must be one shared folder.)
"""

from __future__ import annotations

import argparse
import os
import sys
import time
import traceback
from pathlib import Path

from data_tools.command_line import (
    add_config_options,
    CommandParser,
    CommandError,
    check_output_folder,
    command,
    config_file,
    existing_file,
    existing_folder,
)

from fit.report.run_folder import read_frame_fit, write_frame


def add_input_options(parser: argparse.ArgumentParser, what: str = "fitting") -> None:
    """The inputs, outputs and run options that fit-kitti and lift-kitti share (one input contract)."""
    parser.add_argument(
        "--kitti-root", type=Path, required=True, help="folder with image_2/ and calib/ (e.g. KITTI's training/)"
    )
    parser.add_argument("--split", type=Path, required=True, help="text file of frame ids, one a line (e.g. 000123)")
    parser.add_argument(
        "--detections", type=Path, required=True, help="COCO results JSON (RLE masks) or a folder of <id>.npz"
    )
    parser.add_argument(
        "--images", type=Path, help="COCO dataset JSON whose 'images' table maps the detections' image_id to file names"
    )
    parser.add_argument(
        "--categories",
        nargs="+",
        default=["car"],
        metavar="NAME_OR_ID",
        help="detection categories that are cars: COCO names or ids (default: car, id 3), e.g. --categories car truck",
    )
    parser.add_argument(
        "--depth", type=Path, required=True, help="folder of depth maps <id>.png (KITTI uint16), .npy or .npz"
    )
    parser.add_argument(
        "--depth-kind",
        choices=["metric", "inverse-relative"],
        default="metric",
        help="metric (default): metres; inverse-relative: affine-invariant inverse depth, fitted to the road per frame",
    )
    parser.add_argument(
        "--depth-scale", type=float, help="multiply stored depth values by this (metres per unit; e.g. 0.001 for mm)"
    )
    parser.add_argument("--out", type=Path, required=True, help="output folder")
    add_config_options(
        parser,
        "configs/fit.yaml, the best measured",
        "kitti (configs/fit_kitti.yaml, real KITTI frames), paper (the paper's settings) or my.yaml",
        "steps=100 scorer=image",
    )
    parser.add_argument(
        "--min-score",
        type=float,
        help=f"drop detections scored under this before {what}, each listed in frames/<id>.json with the reason "
        "(default: the config's min_score, the best measured; e.g. --min-score 0.5)",
    )
    parser.add_argument("--device", default="cpu", help="cpu or cuda (default cpu)")
    parser.add_argument("--shard", default=None, help="I/N: take only every N-th frame starting at I (0 <= I < N)")
    parser.add_argument(
        "--max-frames", type=int, help="take at most this many frames of this shard now (a rerun takes the rest)"
    )
    parser.add_argument(
        "--overwrite",
        action="store_true",
        help="replace results in OUT made from other inputs (default: stop and say what differs)",
    )
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def add_process_options(parser: argparse.ArgumentParser, verb: str = "fit") -> None:
    """--workers and --threads: how fit-kitti and lift-kitti use the cores."""
    parser.add_argument(
        "--workers",
        default="auto",
        help=f"processes that {verb} frames side by side, one thread each, their progress in one bar (default "
        "auto: one a core, at most one a frame; 1 with --shard, --max-frames, --device cuda or under torchrun). "
        "One thread a process keeps its speed on a busy machine, where a thread that waits for a core stalls the "
        "rest",
    )
    parser.add_argument(
        "--threads",
        type=int,
        help="threads of each process, for torch's operators and the compiled kernels alike (default 1; "
        f"cores / LOCAL_WORLD_SIZE under torchrun); --threads without --workers {verb}s in this one process",
    )
    parser.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)  # a child of --workers


def _parser() -> argparse.ArgumentParser:
    parser = CommandParser(prog="fit-kitti", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_input_options(parser)
    parser.add_argument(
        "--weights", type=Path, help="decoder weights (.safetensors with its .json; default: the bundled prior)"
    )
    parser.add_argument(
        "--lifter",
        help="start each car at a lifter's box (train-lifter's lifter.safetensors, or bundled); the config key "
        "lifter, e.g. --lifter bundled (default: the config's, the best measured)",
    )
    add_process_options(parser)
    parser.add_argument(
        "--viz",
        action="store_true",
        help="also write overlays, bird's-eye views and a GLB scene per frame under OUT/viz",
    )
    return parser


def parse_shard(text: str | None) -> tuple[int, int]:
    if text is None:
        rank, world = int(os.environ.get("RANK", "0")), int(os.environ.get("WORLD_SIZE", "1"))
        return rank, world
    try:
        index, count = (int(v) for v in text.split("/"))
    except ValueError:
        raise CommandError(f"--shard must be I/N with integers, got {text!r}") from None
    if count < 1 or not 0 <= index < count:
        raise CommandError(f"--shard I/N needs 0 <= I < N, got {text!r}")
    return index, count


def _check_matches(source, frame_ids: list[str]) -> None:
    """A run whose detections match no frame of the split is a mistake, never an empty result."""
    if source.covers(frame_ids):
        return
    if source.kind == "npz":
        raise CommandError(
            f"--detections {source.path}: no <id>.npz for any frame of the split (e.g. {frame_ids[0]}.npz)"
        )
    if source.frames or not source.seen or source.unmatched == sum(source.seen.values()):
        hint = (
            f"its detections name frames such as {min(source.frames)}; if its image_ids are ids of a COCO "
            "images table, pass --images"
            if source.frames
            else f"no image_id names a KITTI frame (e.g. {source.unmatched_example}; "
            "pass --images with the dataset's images table)"
        )
        raise CommandError(f"--detections {source.path}: no detection matches a frame of the split ({hint})")
    found = ", ".join(f"{k} ({v} detections)" for k, v in source.seen.items())
    raise CommandError(
        f"--detections {source.path}: no detection of --categories {list(source.categories)} in the split's frames; "
        f"the file has categories {found}"
    )


def _stamps(args) -> dict:
    from fit.report.run_folder import input_stamp

    stamps = {
        "--kitti-root": input_stamp(args.kitti_root, ("image_2/*", "calib/*")),
        "--split": input_stamp(args.split),
        "--detections": input_stamp(args.detections, ("*.npz",)),
        "--depth": input_stamp(args.depth),
    }
    if args.images:
        stamps["--images"] = input_stamp(args.images)
    return stamps


def _version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("monodr")
    except PackageNotFoundError:
        return "unknown (not installed)"


def viz_done(out: Path, frame_id: str) -> bool:
    return all((out / "viz" / f"{frame_id}{suffix}").is_file() for suffix in (".png", "_bev.png", ".glb"))


def check_inputs(args) -> tuple[int, int]:
    """Every check of ``add_input_options``' arguments that needs no import of torch; returns
    the shard (index, count)."""
    existing_folder(args.kitti_root, "--kitti-root")
    existing_file(args.split, "--split")
    if not args.detections.exists():
        raise CommandError(f"--detections {args.detections}: no such file or folder")
    if args.images:
        existing_file(args.images, "--images")
    existing_folder(args.depth, "--depth")
    if args.config is not None:
        args.config = config_file(args.config, "fit")
    if args.max_frames is not None and args.max_frames < 1:
        raise CommandError(f"--max-frames must be >= 1, got {args.max_frames}")
    if args.depth_scale is not None and not args.depth_scale > 0:
        raise CommandError(f"--depth-scale must be a positive number, got {args.depth_scale}")
    shard = parse_shard(args.shard)
    check_output_folder(args.out, "--out")
    if args.device not in ("cpu", "cuda") and not args.device.startswith("cuda:"):
        raise CommandError(f"--device must be cpu or cuda, got {args.device!r}")
    return shard


def _check_arguments(args) -> tuple[int, int]:
    """Every check that needs no import of torch; returns the shard (index, count)."""
    shard = check_inputs(args)
    check_process_options(args)
    return shard


def check_process_options(args) -> None:
    """``CommandError`` for a bad --threads or --workers."""
    if args.threads is not None and args.threads < 1:
        raise CommandError(f"--threads must be >= 1, got {args.threads}")
    if args.workers != "auto" and not (args.workers.isdigit() and int(args.workers) >= 1):
        raise CommandError(f"--workers must be auto or a count >= 1, got {args.workers!r}")


def open_sources(args, overrides: dict | None = None, load=None):
    """(config, frame ids, detections source, depth source, what ``load(config)`` gives) of
    ``add_input_options``' arguments, or one-line ``CommandError``. ``overrides``: config keys
    set by the command's own flags; ``load``: what else must load before frame 1 (weights)."""
    import torch

    from data_tools.config_file import parse_overrides
    from data_tools.kitti import KittiFormatError, read_frame_ids
    from prior.weights import WeightsError

    from fit.config import load_fit_config
    from fit.evidence.inputs import DepthSource, open_detections

    if args.device.startswith("cuda") and not torch.cuda.is_available():
        raise CommandError("--device cuda: no CUDA device is available to this torch")
    try:
        settings = {**parse_overrides(args.overrides), **(overrides or {})}
        if args.min_score is not None:
            settings["min_score"] = args.min_score
        config = load_fit_config(args.config, settings)
        frame_ids = read_frame_ids(args.split)
        if not frame_ids:
            raise CommandError(f"--split {args.split}: lists no frames")
        loaded = load(config) if load is not None else None
        detections = open_detections(args.detections, args.categories, args.images)
        depth = DepthSource(args.depth, args.depth_kind, args.depth_scale)
    except (ValueError, KittiFormatError, WeightsError) as error:
        raise CommandError(str(error)) from None
    _check_matches(detections, frame_ids)
    if detections.unmatched:
        print(
            f"note: {detections.unmatched} detections name no KITTI frame (e.g. image_id "
            f"{detections.unmatched_example}) and are ignored"
        )
    return config, frame_ids, detections, depth, loaded


def _open_inputs(args):
    """(config, frame ids, decoder, detections source, depth source), or one-line ``CommandError``."""
    from prior.weights import load_decoder

    from fit.cues.heading import cue_net
    from fit.cues.size import size_net
    from fit.lifter.lift import lifter_net

    def load(config):
        cue_net(config.heading_cue, args.device)  # a bad cue file stops the run here, not at frame 1
        size_net(config.size_cue, args.device)
        lifter_net(config.lifter, args.device)
        return load_decoder(args.weights, device=args.device)

    overrides = {} if args.lifter is None else {"lifter": args.lifter}
    config, frame_ids, detections, depth, decoder = open_sources(args, overrides, load)
    return config, frame_ids, decoder, detections, depth


def _fit_one(args, out: Path, frame_id: str, refit: bool, config, decoder, detections, depth) -> None:
    """Fit (or, when not ``refit``, only redraw) one frame; raises what the frame met."""
    from fit.fitter import fit_frame
    from fit.evidence.inputs import check_depth_unit, dropped_detections, load_frame

    inputs = load_frame(args.kitti_root, frame_id, detections, depth, config.camera_height)
    if depth.kind == "metric":
        check_depth_unit(inputs, depth, config.camera_height)  # a map in another unit stops the run
    if refit:
        start = time.perf_counter()
        fit = fit_frame(inputs, decoder, config, args.device)
        size = inputs.image.shape[:2]
        dropped = dropped_detections(
            inputs.detections, size, config.min_height, config.border, config.min_score, config.min_cut_extent
        )
        write_frame(out, fit, time.perf_counter() - start, dropped, inputs.detections.merged)
    else:
        fit = read_frame_fit(out, frame_id)
    if args.viz:
        from fit.report.pictures import write_visuals

        write_visuals(out / "viz", inputs, fit, decoder, config, args.kitti_root)


def _fit_or_record(args, out: Path, frame_id: str, refit: bool, config, decoder, detections, depth) -> int:
    """``_fit_one`` through ``recorded``."""
    return recorded(out, frame_id, lambda: _fit_one(args, out, frame_id, refit, config, decoder, detections, depth))


def recorded(out: Path, frame_id: str, work) -> int:
    """``work()`` for one frame, with what the frame meets recorded under OUT/errors (1) instead
    of raised; a problem of every frame (``InputError``) stops the run as a ``CommandError``."""
    from fit.evidence.inputs import FrameError, InputError
    from fit.report.run_folder import record_error

    try:
        work()
    except InputError as error:  # wrong for every frame: stop, with the fix
        raise CommandError(str(error)) from None
    except FrameError as error:
        record_error(out, frame_id, str(error).splitlines()[0])
        return 1
    except (KeyboardInterrupt, MemoryError):
        raise
    except Exception as error:  # a bug met by one frame must not cost the other 3768
        first_line = str(error).splitlines()[0] if str(error) else ""
        reason = f"internal error, please report it: {type(error).__name__}: {first_line}"
        record_error(out, frame_id, reason, traceback.format_exc())
        return 1
    return 0


def worker_count(args, frames: int, shard_count: int) -> int:
    """How many one-thread processes take this run's ``frames`` (see ``--workers``)."""
    if args.worker or shard_count > 1 or args.max_frames is not None or args.device != "cpu":
        return 1
    if args.workers == "auto":
        return 1 if args.threads is not None else max(1, min(os.cpu_count() or 1, frames))
    return max(1, min(int(args.workers), frames))


def run_workers(
    argv: list[str] | None, out: Path, todo: set, workers: int, quiet: bool, prog: str = "fit-kitti"
) -> int:
    """Run the command ``prog`` (fit-kitti or lift-kitti) in ``workers`` child processes
    (``--shard k/N --threads 1``), one bar for all of them; returns how many of them met failed
    frames. A child's run-level error stops the others and is raised as this run's ``CommandError``."""
    import subprocess
    import tempfile

    from tqdm import tqdm

    # The parent has claimed OUT already: a child must not --overwrite what another just wrote.
    base = [a for a in (sys.argv[1:] if argv is None else argv) if a != "--overwrite"]
    threads = [] if "--threads" in base else ["--threads", "1"]
    children, logs = [], []
    for k in range(workers):
        log = tempfile.TemporaryFile(mode="w+")
        command = [sys.executable, "-m", f"fit.commands.{prog.replace('-', '_')}", *base, *threads]
        command += ["--shard", f"{k}/{workers}", "--workers", "1", "--worker", "--no-progress"]
        children.append(subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=log))
        logs.append(log)
    bar = tqdm(total=len(todo), desc=f"{prog} ({workers} workers)", unit="frame", disable=quiet)
    try:
        while any(child.poll() is None for child in children):
            time.sleep(0.5)
            done = len(todo & {e.name[:-4] for e in os.scandir(out / "data") if e.name.endswith(".txt")})
            bar.update(done - bar.n)
            if any(child.returncode == 2 for child in children):
                break
    except KeyboardInterrupt:
        for child in children:
            child.terminate()
        raise
    finally:
        bar.close()
    for child, log in zip(children, logs):
        if child.poll() is None and any(c.returncode == 2 for c in children):
            child.terminate()
        child.wait()
        log.seek(0)
        lines = [line for line in log.read().splitlines() if line.startswith(f"{prog}: error: ")]
        if child.returncode == 2 and lines:
            raise CommandError(lines[-1][len(f"{prog}: error: ") :])
        if child.returncode not in (0, 1):
            raise CommandError(f"a worker process ended with status {child.returncode}; rerun to resume")
    return sum(child.returncode == 1 for child in children)


def summarises(args, shard_index: int, shard_count: int) -> bool:
    """Whether this process writes the run's summary and report once its frames are done: under
    torchrun only rank 0, after every rank is done; never a child of --workers (its parent does)."""
    if shard_count > 1 and "WORLD_SIZE" in os.environ and args.shard is None:
        import torch.distributed as dist

        if not dist.is_initialized():
            dist.init_process_group(backend="gloo")
        dist.barrier()
        if shard_index != 0:
            return False
    return not args.worker


def finish(
    args, out: Path, frame_ids: list[str], failed: int, start_up: float, mask_reach: int = 0, prog: str = "fit-kitti"
) -> int:
    """The summary and report over every shard's frames; the exit status."""
    from fit.report.page import build_report
    from fit.report.run_folder import mask_offset_line, write_summary

    run = {"device": args.device, "version": _version(), "start_up_seconds": round(start_up, 2)}
    summary = write_summary(out, frame_ids, run)
    truth = args.kitti_root / "label_2"
    print(
        f"{summary['frames']} of {summary['frames_in_split']} frames {'fitted' if prog == 'fit-kitti' else 'lifted'} "
        f"in {out} (all shards), "
        f"{summary['cars']} cars, {summary['seconds_per_frame'] or 0:.1f} s a frame after "
        f"{start_up:.1f} s of start-up, {summary['failures']} failed; "
        f"labels in {out / 'data'}"
    )
    moved = mask_offset_line(summary["mask_offsets"], mask_reach)
    if moved:
        print(moved)
    try:
        print(f"report: {build_report(out, truth if truth.is_dir() else None)}")
    except Exception as error:  # the labels are written; a report that fails must not hide them
        print(
            f"{prog}: warning: no report ({type(error).__name__}: {error}); please report it. fit-report {out} retries",
            file=sys.stderr,
        )
    if failed or summary["failures"]:
        print(f"failed frames are listed in {out / 'errors.jsonl'}", file=sys.stderr)
        return 1
    return 0


@command("fit-kitti")
def main(argv: list[str] | None = None) -> int:
    process_started = time.perf_counter()
    args = _parser().parse_args(argv)
    shard_index, shard_count = _check_arguments(args)
    import torch
    from tqdm import tqdm

    from prior import keep_freed_memory
    from prior.weights import BUNDLED

    from fit.cues.heading import cue_weights
    from fit.cues.size import size_weights
    from fit.lifter.lift import lifter_weights
    from fit.report.run_folder import ManifestMismatch, claim, file_digest, make_manifest

    threads = args.threads or 1
    if args.threads is None and "LOCAL_WORLD_SIZE" in os.environ:
        threads = max(1, (os.cpu_count() or 1) // int(os.environ["LOCAL_WORLD_SIZE"]))
    torch.set_num_threads(threads)
    config, frame_ids, decoder, detections, depth = _open_inputs(args)
    cue, sizes, lifter = cue_weights(config.heading_cue), size_weights(config.size_cue), lifter_weights(config.lifter)
    options = {
        "categories": list(detections.categories),
        "depth_kind": depth.kind,
        "depth_scale": depth.scale,
        "heading_cue_sha256": None if cue is None else file_digest(cue),
        "size_cue_sha256": None if sizes is None else file_digest(sizes),
        "lifter_sha256": None if lifter is None else file_digest(lifter),
    }
    manifest = make_manifest(config.to_dict(), args.weights or BUNDLED, _stamps(args), options)
    out = args.out
    try:
        claim(out, manifest, args.overwrite)
    except ManifestMismatch as error:
        raise CommandError(str(error)) from None
    keep_freed_memory()
    mine = frame_ids[shard_index::shard_count]
    from fit.report.run_folder import run_records

    done, unreadable = run_records(out)
    for frame_id in sorted(set(unreadable) & set(mine)):
        print(f"note: {out / 'frames' / f'{frame_id}.json'} is cut short or not a frame record: refitting {frame_id}")
    remaining = [f for f in mine if f not in done]
    todo = remaining if args.max_frames is None else remaining[: args.max_frames]
    later = f", {len(remaining) - len(todo)} left for a later run" if len(todo) < len(remaining) else ""
    print(
        f"{len(frame_ids)} frames in the split, {len(mine)} in this shard: {len(mine) - len(remaining)} already done, "
        f"{len(todo)} to fit now{later}"
    )
    to_fit = set(remaining)
    redraw = [f for f in mine if f not in to_fit and not viz_done(out, f)] if args.viz else []
    workers = worker_count(args, len(todo) + len(redraw), shard_count)
    if workers > 1:
        start_up = time.perf_counter() - process_started
        failed = run_workers(argv, out, set(todo), workers, args.no_progress)
        return finish(args, out, frame_ids, failed, start_up, config.mask_snap_px)
    failed = 0
    from fit.fitter import warm_up

    warm_up(args.device)
    start_up = time.perf_counter() - process_started
    bar = tqdm(redraw + todo, desc="fit-kitti", unit="frame", disable=args.no_progress)
    started = time.perf_counter()
    for count, frame_id in enumerate(bar, start=1):
        try:
            failed += _fit_or_record(args, out, frame_id, frame_id in to_fit, config, decoder, detections, depth)
        except CommandError:
            bar.close()
            raise
        bar.set_postfix(frames_per_min=f"{60 * count / max(time.perf_counter() - started, 1e-9):.1f}", failed=failed)
    bar.close()
    if not summarises(args, shard_index, shard_count):
        return 1 if failed else 0
    return finish(args, out, frame_ids, failed, start_up, config.mask_snap_px)


if __name__ == "__main__":
    sys.exit(main())
