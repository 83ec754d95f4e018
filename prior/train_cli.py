"""``train-prior``: train the shape / texture prior on ``render-views`` output.

Writes into OUT: ``checkpoint.pt`` (model, optimiser, step, RNG; atomically replaced every
``checkpoint_every`` steps), ``decoder.safetensors`` + ``decoder.json`` (the released decoder,
what ``fit-kitti --weights`` and ``prior.load_decoder`` read), ``split.json`` (train / held-out
model ids), ``train.log`` and ``tensorboard/`` (scalars and image grids: input |
reconstruction | two novel views of held-out models).

Several processes on one or more machines:
  torchrun --nproc_per_node=2 -m prior.train_cli --config C --data D --out O
  torchrun --nnodes=2 --node_rank=R --master_addr=HOST --master_port=29500 --nproc_per_node=G \\
      -m prior.train_cli --config C --data D --out O --device cuda
(gloo on the CPU, nccl on CUDA; every rank reads the data, takes its share of each batch, and
rank 0 writes.)
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from data_tools.command_line import (
    CommandError,
    CommandParser,
    add_config_options,
    check_output_folder,
    command,
    config_file,
)


def _parser() -> argparse.ArgumentParser:
    parser = CommandParser(
        prog="train-prior", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    add_config_options(
        parser,
        "configs/prior_cpu.yaml, the bundled prior's run",
        "paper (configs/prior_paper.yaml, the paper-size prior, for a GPU) or my.yaml",
        "max_steps=2000 decoder.texture_size=32",
    )
    parser.add_argument("--data", type=Path, nargs="+", required=True, help="one or more render-views output folders")
    parser.add_argument("--out", type=Path, required=True, help="output folder (checkpoints, released decoder, logs)")
    parser.add_argument(
        "--resume",
        action="store_true",
        help="continue from OUT/checkpoint.pt exactly where it stopped; the config may differ only in max_steps, "
        "decay_steps, final_learning_rate, the free-latent phase (free_latent_steps, latent_learning_rate, "
        "latent_match_weight) "
        "and the log / eval / checkpoint intervals (to train longer)",
    )
    parser.add_argument("--device", default="cpu", help="cpu or cuda (default cpu)")
    parser.add_argument(
        "--max-steps", type=int, help="stop after this many steps in all (default: the config's max_steps)"
    )
    parser.add_argument(
        "--threads",
        type=int,
        help="torch CPU threads (default: every core; cores / LOCAL_WORLD_SIZE under torchrun)",
    )
    parser.add_argument("--no-progress", action="store_true", help="no progress bar (the log file is still written)")
    return parser


@command("train-prior")
def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    import torch

    from data_tools.config_file import parse_overrides

    from .train import TrainingError, load_config, train
    from .views import ViewsError

    if args.config is not None:
        args.config = config_file(args.config, "prior")
    if args.max_steps is not None and args.max_steps < 1:
        raise CommandError(f"--max-steps must be >= 1, got {args.max_steps}")
    if args.threads is not None and args.threads < 1:
        raise CommandError(f"--threads must be >= 1, got {args.threads}")
    if args.threads is not None:
        torch.set_num_threads(args.threads)
    if args.device not in ("cpu", "cuda") and not args.device.startswith("cuda:"):
        raise CommandError(f"--device must be cpu or cuda, got {args.device!r}")
    if args.device.startswith("cuda") and not torch.cuda.is_available():
        raise CommandError("--device cuda: no CUDA device is available to this torch")
    check_output_folder(args.out, "--out")
    try:
        config = load_config(args.config, parse_overrides(args.overrides))
        result = train(
            config,
            list(args.data),
            args.out,
            resume=args.resume,
            device=args.device,
            max_steps=args.max_steps,
            progress=not args.no_progress,
            log=None,
        )
    except (ValueError, ViewsError, TrainingError) as error:
        raise CommandError(str(error)) from None
    summary = f"step {result['step']}"
    if "iou" in result:
        summary += f": held-out novel-view silhouette IoU {result['iou']:.3f}, colour L1 {result['colour_l1']:.3f}"
    print(summary)
    print(
        f"decoder: {args.out / 'decoder.safetensors'}  log: {args.out / 'train.log'}  tensorboard: "
        f"{args.out / 'tensorboard'}"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
