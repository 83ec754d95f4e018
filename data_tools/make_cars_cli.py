"""``make-cars``: procedural cars in ShapeNetCore v2 layout, with a contact sheet."""

from __future__ import annotations

import sys
from pathlib import Path

from .command_line import CommandParser, command, writable_folder

from tqdm import tqdm


@command("make-cars")
def main(argv: list[str] | None = None) -> int:
    parser = CommandParser(
        prog="make-cars",
        description="Generate procedural cars (city car, hatchback, liftback, sedan, long sedan, estate, coupe, "
        "crossover, SUV, MPV, van, pickup; sizes spread like "
        "KITTI cars) and write them as ShapeNetCore v2 models: OUT/02958343/<id>/models/model_normalized.obj "
        "+ .mtl + texture + .json (metric size, type). Deterministic in --seed; existing models are kept.",
    )
    parser.add_argument("--out", required=True, type=Path, help="output folder (ShapeNet root)")
    parser.add_argument("--count", type=int, default=50, help="number of cars (default 50)")
    parser.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    parser.add_argument(
        "--sheet",
        type=int,
        default=48,
        help="cars on the contact sheet OUT/contact_sheet.png, one of each body type first (0: none)",
    )
    args = parser.parse_args(argv)
    if args.count < 1:
        parser.error(f"--count must be >= 1, got {args.count}")
    if args.seed < 0:
        parser.error(f"--seed must be >= 0, got {args.seed}")
    writable_folder(args.out, "--out")
    from .make_cars import car_id, contact_sheet, sheet_order, write_car
    from .shapenet import CAR_SYNSET

    written = []
    for index in tqdm(range(args.count), desc="make-cars", unit="car"):
        folder = args.out / CAR_SYNSET / car_id(args.seed, index)
        if not (folder / "models" / "model_normalized.obj").is_file():
            write_car(args.out, args.seed, index)
        written.append(folder)
    print(f"{len(written)} cars in {args.out / CAR_SYNSET}")
    if args.sheet:
        skipped: list = []
        sheet = contact_sheet(sheet_order(written)[: args.sheet], args.out / "contact_sheet.png", skipped=skipped)
        print(f"contact sheet: {sheet}")
        for model_id, reason in skipped:
            print(f"make-cars: warning: {model_id} could not be drawn ({reason})", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
