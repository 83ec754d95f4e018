"""``train-lifter``: train the lifter, a small network that gives each detection's 3D box at
once, on fit-kitti's own boxes: auto-labels, no ground truth.

Example (fit unlabelled frames, train on the fits, then lift new frames in milliseconds):
  fit-kitti --kitti-root A/training --split A/ImageSets/val.txt --detections A/training/detections.json \\
      --depth A/training/depth --out fits_A
  train-lifter --fits fits_A --out lifter
  lift-kitti ... --weights lifter/lifter.safetensors --out lifted

Inputs: one or more fit-kitti output folders. Each run's manifest.json names the frames,
detections, depth maps and calibration it was fitted from (they must still be there); each
fitted frame's frames/<id>.json and data/<id>.txt give the boxes. label_2 is never read.
Each fitted car is a training example weighed by the fit's confidence (its score_3d; the
config's weighting), truncated cars included; a tenth of the frames is held out and measured
against its fitted boxes as training goes.

Writes into OUT: lifter.safetensors + lifter.json (the net and its config: what lift-kitti
--weights and fit-kitti --lifter read), checkpoint.pt (net, optimiser, step, RNG; replaced
atomically every checkpoint_every steps), examples.npz (the crops cut from the runs, reused by
--resume), split.json, train.log and, with TensorBoard installed, tensorboard/.

Several processes: torchrun --nproc_per_node=2 -m fit.commands.train_lifter --fits F --out O
(gloo on the CPU, nccl on CUDA; each rank takes its share of every batch; rank 0 writes.)
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from data_tools.command_line import CommandError, CommandParser, add_config_options, check_output_folder, command
from data_tools.command_line import config_file


def _parser() -> argparse.ArgumentParser:
    parser = CommandParser(
        prog="train-lifter", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument(
        "--fits", type=Path, nargs="+", required=True, help="fit-kitti output folders (each with its manifest.json)"
    )
    parser.add_argument("--out", type=Path, required=True, help="output folder (the lifter, checkpoint, logs)")
    add_config_options(
        parser,
        "configs/lifter.yaml, the bundled lifter's run",
        "my_lifter.yaml",
        "max_steps=6000 weighting=none",
    )
    parser.add_argument(
        "--resume",
        action="store_true",
        help="continue from OUT/checkpoint.pt exactly where it stopped; the config may differ only in max_steps, "
        "decay_steps, final_learning_rate and the log / eval / checkpoint intervals",
    )
    parser.add_argument("--device", default="cpu", help="cpu or cuda (default cpu)")
    parser.add_argument(
        "--max-steps",
        type=int,
        help="stop after this many steps in all (default: the config's max_steps; resume later)",
    )
    parser.add_argument("--no-progress", action="store_true", help="no progress bar (the log file is still written)")
    return parser


@command("train-lifter")
def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    for run in args.fits:
        if not (run / "manifest.json").is_file():
            raise CommandError(f"--fits {run}: not a fit-kitti output folder (no manifest.json)")
    if args.config is not None:
        args.config = config_file(args.config, "lifter")
    if args.device not in ("cpu", "cuda") and not args.device.startswith("cuda:"):
        raise CommandError(f"--device must be cpu or cuda, got {args.device!r}")
    if args.max_steps is not None and args.max_steps < 1:
        raise CommandError(f"--max-steps must be >= 1, got {args.max_steps}")
    check_output_folder(args.out, "--out")
    import torch

    from data_tools.config_file import parse_overrides
    from prior.train import TrainingError

    from fit.lifter.training import load_config, train

    if args.device.startswith("cuda") and not torch.cuda.is_available():
        raise CommandError("--device cuda: no CUDA device is available to this torch")
    try:
        config = load_config(args.config, parse_overrides(args.overrides))
        result = train(
            config,
            list(args.fits),
            args.out,
            resume=args.resume,
            device=args.device,
            progress=not args.no_progress,
            log=print,
            max_steps=args.max_steps,
        )
    except (ValueError, TrainingError) as error:
        raise CommandError(str(error).splitlines()[0]) from None
    held = ", ".join(f"{k} {v:.3f}" for k, v in result.items() if k != "step")
    print(f"step {result['step']}" + (f": held out against the fits: {held}" if held else ""))
    print(
        f"lifter: {args.out / 'lifter.safetensors'}  log: {args.out / 'train.log'}  tensorboard: "
        f"{args.out / 'tensorboard'}"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
