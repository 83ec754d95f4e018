"""``lift-kitti``: 3D car boxes at once from a trained lifter, with fit-kitti's inputs and outputs.

Example (a lifter trained by train-lifter on fit-kitti runs; without --weights the bundled one):
  lift-kitti --kitti-root synth/training --split synth/ImageSets/val.txt \\
      --detections synth/training/detections.json --depth synth/training/depth --out lifted \\
      --weights lifter/lifter.safetensors

Inputs: exactly fit-kitti's (fit-kitti --help says each; docs/inputs.md the same), the same
detections taken and dropped by the config's min_height, border, min_score and min_cut_extent
(--config, --set as fit-kitti's). The lifter reads each detection's image, mask and depth crop,
its 2D box and the camera, and gives its box in one pass of a small network: no fit, no
renderer.

Writes into OUT what fit-kitti writes (manifest.json, data/<id>.txt, frames/<id>.json,
errors.jsonl, summary.json, report.html), with the same safe-rerun and error rules. Each car of
frames/<id>.json has hypothesis "lifter" and "lifter": the net's standard deviations of each
part of the box (offset_u, offset_v in half box sizes; log_z, log_h, log_w, log_l, about their
relative errors) and "flip", its chance that the car faces the other way. With the config's
heading cue (heading_cue: bundled, fit-kitti's default) a car turns round where the cue and
the lifter together find the other way more likely (heading_cue, turned_by_cue as in
fit-kitti's records; --set heading_cue=none: the lifter alone). The written score is
the detector's times exp(-sigma_log_z / 0.1): cars whose distance the net doubts rank last.
summary.json's seconds_per_frame counts the frames alone, start-up apart (start_up_seconds).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from data_tools.command_line import CommandError, CommandParser, command

from fit.commands.fit_kitti import _stamps, add_input_options, add_process_options, check_inputs
from fit.commands.fit_kitti import check_process_options, finish, open_sources, recorded, run_workers, summarises
from fit.commands.fit_kitti import worker_count


def _parser() -> argparse.ArgumentParser:
    parser = CommandParser(prog="lift-kitti", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_input_options(parser, "lifting")
    parser.add_argument(
        "--weights",
        type=Path,
        help="the lifter (train-lifter's OUT/lifter.safetensors with its .json; default: the bundled one)",
    )
    add_process_options(parser, "lift")
    return parser


def _lift_one(args, out: Path, frame_id: str, config, net, detections, depth) -> None:
    from fit.evidence.inputs import dropped_detections, load_frame
    from fit.lifter.lift import lift_frame
    from fit.report.run_folder import write_frame

    start = time.perf_counter()
    inputs = load_frame(args.kitti_root, frame_id, detections, depth, config.camera_height)
    lifted = lift_frame(inputs, net, config)
    size = inputs.image.shape[:2]
    dropped = dropped_detections(
        inputs.detections, size, config.min_height, config.border, config.min_score, config.min_cut_extent
    )
    write_frame(out, lifted, time.perf_counter() - start, dropped, inputs.detections.merged)


@command("lift-kitti")
def main(argv: list[str] | None = None) -> int:
    process_started = time.perf_counter()
    args = _parser().parse_args(argv)
    shard_index, shard_count = check_inputs(args)
    check_process_options(args)
    import torch
    from tqdm import tqdm

    from fit.lifter.net import BUNDLED_LIFTER, load_lifter
    from fit.report.run_folder import ManifestMismatch, claim, make_manifest, run_records

    torch.set_num_threads(args.threads or 1)
    weights = args.weights or BUNDLED_LIFTER
    config, frame_ids, detections, depth, net = open_sources(
        args, load=lambda config: load_lifter(weights, args.device)
    )
    options = {"categories": list(detections.categories), "depth_kind": depth.kind, "depth_scale": depth.scale}
    manifest = make_manifest(config.to_dict(), weights, _stamps(args), {**options, "command": "lift-kitti"})
    out = args.out
    try:
        claim(out, manifest, args.overwrite)
    except ManifestMismatch as error:
        raise CommandError(str(error)) from None
    mine = frame_ids[shard_index::shard_count]
    done, _ = run_records(out)
    remaining = [f for f in mine if f not in done]
    todo = remaining if args.max_frames is None else remaining[: args.max_frames]
    print(
        f"{len(frame_ids)} frames in the split, {len(mine)} in this shard: {len(mine) - len(remaining)} already done, "
        f"{len(todo)} to lift now"
    )
    start_up = time.perf_counter() - process_started
    workers = worker_count(args, len(todo), shard_count)
    if workers > 1:
        failed = run_workers(argv, out, set(todo), workers, args.no_progress, "lift-kitti")
        return finish(args, out, frame_ids, failed, start_up, prog="lift-kitti")
    failed = 0
    for frame_id in tqdm(todo, desc="lift-kitti", unit="frame", disable=args.no_progress):
        failed += recorded(out, frame_id, lambda: _lift_one(args, out, frame_id, config, net, detections, depth))
    if not summarises(args, shard_index, shard_count):
        return 1 if failed else 0
    return finish(args, out, frame_ids, failed, start_up, prog="lift-kitti")


if __name__ == "__main__":
    sys.exit(main())
