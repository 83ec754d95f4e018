"""``train-heading`` and ``train-size``: train the crop cues (``fit.cues.heading_net``,
``fit.cues.size_net``) on synth-kitti sets.

Each writes OUT (``.safetensors``) and its JSON config beside it: what ``fit-kitti --set
heading_cue=OUT`` (``size_cue=OUT``) and ``fit.cues.load_heading_net`` (``load_size_net``) read.
Each epoch prints the mean loss and, for every ``--val`` set, the share of its cars whose front
the net tells from their back when told the true axis (heading), or the median relative error
of h, w and l (size).

The bundled cues (fit/cues/weights/README.md says it in full) were made from procedural cars the
prior trained on:

  make-cars --out cars --count 560 --seed 1
  synth-kitti --out s1 --frames 260 --seed 101 --cars cars --config configs/synth_dense.yaml --noise default
  synth-kitti --out s2 --frames 260 --seed 102 --cars cars --config configs/synth_dense.yaml --noise none
  synth-kitti --out s3 --frames 140 --seed 103 --cars cars --config configs/synth_dense.yaml --noise depth-field-12
  synth-kitti --out s4 --frames 140 --seed 104 --cars cars --config configs/synth_dense.yaml --noise depth-bleed
  synth-kitti --out s5 --frames 140 --seed 105 --cars cars --config configs/synth_dense.yaml --noise depth-lidar
  synth-kitti --out s6 --frames 140 --seed 106 --cars cars --config configs/synth_dense.yaml --noise depth-objects
  train-heading --sets s1 s2 s3 s4 s5 s6 --out heading_cue.safetensors

and the size cue from the same six sets made again with ``--config configs/synth_size_cue.yaml``
(each car stretched or shrunk along its length) into z1 ... z6:

  train-size --sets z1 z2 z3 z4 z5 z6 --out size_cue.safetensors
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from data_tools.command_line import CommandError, CommandParser, command


EPOCHS = {"heading": 10, "size": 8}  # the bundled cues' training lengths


def _parser(cue: str) -> argparse.ArgumentParser:
    parser = CommandParser(
        prog=f"train-{cue}", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--sets", type=Path, nargs="+", required=True, help="synth-kitti output folders to train on")
    parser.add_argument("--val", type=Path, nargs="*", default=[], help="synth-kitti folders to report accuracy on")
    parser.add_argument("--out", type=Path, required=True, help="weights file to write (.safetensors)")
    parser.add_argument(
        "--epochs", type=int, default=EPOCHS[cue], help=f"passes over the examples (default {EPOCHS[cue]})"
    )
    parser.add_argument("--jitters", type=int, default=2, help="crops a detection, all but one jittered (default 2)")
    parser.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    parser.add_argument("--device", default="cpu", help="cpu or cuda (default cpu)")
    parser.add_argument("--threads", type=int, help="torch CPU threads (default: torch's own choice)")
    return parser


@command("train-heading")
def main(argv: list[str] | None = None) -> int:
    return _train("heading", argv)


@command("train-size")
def size_main(argv: list[str] | None = None) -> int:
    return _train("size", argv)


def _train(cue: str, argv: list[str] | None) -> int:
    args = _parser(cue).parse_args(argv)
    import torch

    from fit.cues.heading_net import save_heading_net
    from fit.cues.size_net import save_size_net

    from fit.cues.training import Examples, front_back_accuracy, set_examples, size_errors, train_heading, train_size

    if args.out.suffix != ".safetensors":
        raise CommandError(f"--out must end in .safetensors, got {args.out}")
    for name, value, low in (("--epochs", args.epochs, 1), ("--jitters", args.jitters, 1)):
        if value < low:
            raise CommandError(f"{name} must be >= {low}, got {value}")
    if args.device.startswith("cuda") and not torch.cuda.is_available():
        raise CommandError("--device cuda: no CUDA device is available to this torch")
    if args.threads is not None:
        torch.set_num_threads(args.threads)
    started = time.perf_counter()
    try:
        parts = [set_examples(root, jitters=args.jitters, seed=args.seed + i) for i, root in enumerate(args.sets)]
        val = {root.name: set_examples(root) for root in args.val}
    except ValueError as error:
        raise CommandError(str(error)) from None
    examples = Examples.joined(parts)
    print(
        f"{len(examples.alpha)} crops from {len(args.sets)} sets in {time.perf_counter() - started:.0f} s", flush=True
    )

    def score(net, part: Examples) -> str:
        if cue == "heading":
            return f"{100 * front_back_accuracy(net, part):.1f} %"
        errors = 100 * size_errors(net, part)
        return "h {:.1f} / w {:.1f} / l {:.1f} %".format(*errors)

    def report(epoch: int, loss: float, net) -> None:
        scores = " ".join(f"{name} {score(net, part)}" for name, part in val.items())
        print(f"epoch {epoch + 1}/{args.epochs}: loss {loss:.3f} {scores}".rstrip(), flush=True)

    train, save = (train_heading, save_heading_net) if cue == "heading" else (train_size, save_size_net)
    try:
        net = train(examples, epochs=args.epochs, seed=args.seed, device=args.device, report=report)
    except ValueError as error:
        raise CommandError(str(error)) from None
    info = {"sets": [str(s) for s in args.sets], "crops": len(examples.alpha), "epochs": args.epochs, "seed": args.seed}
    path = save(net.cpu(), args.out, info)
    print(f"{cue} cue written to {path} ({time.perf_counter() - started:.0f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
