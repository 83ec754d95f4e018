"""``fit-kitti``: 3D car labels from image, calibration, 2D detections and a depth map.

Writes into OUT:
  data/<id>.txt      KITTI labels with scores (eval-ready); an empty file when a frame has no
                     usable detection;
  frames/<id>.json   every fitted variable, the final losses and the confidence terms per car;
  errors.jsonl       one {"frame", "error"} line per frame that could not be fitted;
  summary.json       frames, cars, seconds per frame, failures;
  viz/<id>.png, viz/<id>_bev.png (with --viz): renders over the image and a bird's-eye view.

Runs are resumable: a frame whose outputs exist is skipped, and every file is written
atomically, so a killed run loses only the frame in flight. Each frame's random numbers come
from (seed, frame id), so a resumed or sharded run gives the same labels as one straight run.

Sharding: --shard I/N takes every N-th frame of the split starting at I. Under torchrun (RANK
and WORLD_SIZE set) each process takes its share by rank, and rank 0 writes the summary once
every rank is done, e.g. on two machines with 8 processes each:
  torchrun --nnodes=2 --node_rank=R --master_addr=HOST --nproc_per_node=8 -m fit.fit_cli \\
      --kitti-root ... --split ... --detections ... --depth ... --out OUT
(OUT must be one shared folder.)
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time
import traceback
from pathlib import Path

from data_tools.command_line import CommandParser, CommandError, atomic_write_text, command, existing_file, existing_folder, writable_folder

DEFAULT_CONFIG = Path(__file__).resolve().parents[1] / "configs" / "fit_paper.yaml"


def _parser() -> argparse.ArgumentParser:
    parser = CommandParser(prog="fit-kitti", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--kitti-root", type=Path, required=True, help="folder with image_2/ and calib/ (e.g. KITTI's training/)")
    parser.add_argument("--split", type=Path, required=True, help="text file of frame ids (one six-digit id a line)")
    parser.add_argument("--detections", type=Path, required=True, help="COCO results JSON (RLE masks) or a folder of <id>.npz")
    parser.add_argument("--depth", type=Path, required=True, help="folder of depth maps <id>.png (KITTI uint16), .npy or .npz")
    parser.add_argument("--out", type=Path, required=True, help="output folder")
    parser.add_argument("--weights", type=Path, help="decoder weights (.safetensors with its .json; default: the bundled prior)")
    parser.add_argument("--config", type=Path, default=DEFAULT_CONFIG, help="YAML fit config (default: configs/fit_paper.yaml)")
    parser.add_argument("--device", default="cpu", help="cpu or cuda (default cpu)")
    parser.add_argument("--shard", default=None, help="I/N: fit only every N-th frame starting at I (0 <= I < N)")
    parser.add_argument("--max-frames", type=int, help="fit at most this many frames of this shard")
    parser.add_argument("--viz", action="store_true", help="also write overlays, bird's-eye views and GLB meshes under OUT/viz")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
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


def frame_done(out: Path, frame_id: str) -> bool:
    return (out / "data" / f"{frame_id}.txt").is_file() and (out / "frames" / f"{frame_id}.json").is_file()


def write_frame(out: Path, fit, seconds: float) -> None:
    from data_tools.kitti import write_labels

    # The JSON goes first: a frame counts as done only once its label file exists too.
    atomic_write_text(out / "frames" / f"{fit.frame_id}.json", json.dumps({"frame": fit.frame_id, "seconds": seconds, "cars": fit.cars,
                                                                           "timings": fit.timings}, indent=1))
    write_labels(out / "data" / f"{fit.frame_id}.txt", fit.labels)


def append_error(out: Path, frame_id: str, message: str, rank: int, details: str | None = None) -> None:
    record = {"frame": frame_id, "error": message}
    if details:
        record["traceback"] = details
    line = json.dumps(record) + "\n"
    name = "errors.jsonl" if rank == 0 else f"errors.rank{rank}.jsonl"
    with open(out / name, "a") as handle:
        handle.write(line)
        handle.flush()
        os.fsync(handle.fileno())


def write_summary(out: Path, frame_ids: list[str]) -> dict:
    frames = [json.loads((out / "frames" / f"{f}.json").read_text()) for f in frame_ids if (out / "frames" / f"{f}.json").is_file()]
    failures = {}
    for path in sorted(out.glob("errors*.jsonl")):
        for line in path.read_text().splitlines():
            if line.strip():
                entry = json.loads(line)
                if not frame_done(out, entry["frame"]):
                    failures[entry["frame"]] = entry["error"]
    seconds = [f["seconds"] for f in frames]
    summary = {"frames": len(frames), "frames_in_split": len(frame_ids), "cars": sum(len(f["cars"]) for f in frames),
               "seconds_per_frame": sum(seconds) / len(seconds) if seconds else None, "failures": len(failures), "failed_frames": failures}
    atomic_write_text(out / "summary.json", json.dumps(summary, indent=1))
    return summary


@command("fit-kitti")
def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    existing_folder(args.kitti_root, "--kitti-root")
    existing_file(args.split, "--split")
    if not args.detections.exists():
        raise CommandError(f"--detections {args.detections}: no such file or folder")
    existing_folder(args.depth, "--depth")
    existing_file(args.config, "--config")
    if args.max_frames is not None and args.max_frames < 1:
        raise CommandError(f"--max-frames must be >= 1, got {args.max_frames}")
    shard_index, shard_count = parse_shard(args.shard)
    import torch
    from tqdm import tqdm

    from data_tools.kitti import KittiFormatError, read_frame_ids
    from prior import keep_freed_memory
    from prior.weights import WeightsError, load_decoder

    from .config import load_fit_config
    from .fitter import fit_frame
    from .inputs import FrameError, load_frame

    if args.device not in ("cpu", "cuda") and not args.device.startswith("cuda:"):
        raise CommandError(f"--device must be cpu or cuda, got {args.device!r}")
    if args.device.startswith("cuda") and not torch.cuda.is_available():
        raise CommandError("--device cuda: no CUDA device is available to this torch")
    try:
        config = load_fit_config(args.config)
        frame_ids = read_frame_ids(args.split)
        decoder = load_decoder(args.weights, device=args.device)
    except (ValueError, KittiFormatError, WeightsError) as error:
        raise CommandError(str(error)) from None
    if not frame_ids:
        raise CommandError(f"--split {args.split}: lists no frames")
    out = writable_folder(args.out, "--out")
    for sub in ("data", "frames"):
        (out / sub).mkdir(exist_ok=True)
    keep_freed_memory()
    mine = frame_ids[shard_index::shard_count]
    todo = [f for f in mine if not frame_done(out, f)]
    if args.max_frames is not None:
        todo = todo[: args.max_frames]
    print(f"{len(frame_ids)} frames in the split, {len(mine)} in this shard, {len(mine) - len(todo)} already done, {len(todo)} to fit")
    failed = 0
    bar = tqdm(todo, desc="fit-kitti", unit="frame", disable=args.no_progress)
    started = time.perf_counter()
    for count, frame_id in enumerate(bar, start=1):
        try:
            inputs = load_frame(args.kitti_root, frame_id, args.detections, args.depth)
            start = time.perf_counter()
            fit = fit_frame(inputs, decoder, config, args.device)
            write_frame(out, fit, time.perf_counter() - start)
            if args.viz:
                from .viz import write_visuals

                write_visuals(out / "viz", inputs, fit, decoder, config, args.kitti_root)
        except FrameError as error:
            failed += 1
            append_error(out, frame_id, str(error).splitlines()[0], shard_index)
        except (KeyboardInterrupt, MemoryError):
            raise
        except Exception as error:  # a bug met by one frame must not cost the other 3768
            failed += 1
            reason = f"internal error, please report it: {type(error).__name__}: {str(error).splitlines()[0] if str(error) else ''}"
            append_error(out, frame_id, reason, shard_index, traceback.format_exc())
        bar.set_postfix(frames_per_min=f"{60 * count / max(time.perf_counter() - started, 1e-9):.1f}", failed=failed)
    bar.close()
    if shard_count > 1 and "WORLD_SIZE" in os.environ and args.shard is None:
        import torch.distributed as dist

        if not dist.is_initialized():
            dist.init_process_group(backend="gloo")
        dist.barrier()
        if shard_index != 0:
            return 1 if failed else 0
    summary = write_summary(out, frame_ids if shard_count == 1 or args.shard is None else mine)
    print(f"{summary['frames']} frames fitted, {summary['cars']} cars, "
          f"{summary['seconds_per_frame'] or 0:.1f} s a frame, {summary['failures']} failed; labels in {out / 'data'}")
    if summary["failures"]:
        print(f"failed frames are listed in {out / 'errors.jsonl'}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
