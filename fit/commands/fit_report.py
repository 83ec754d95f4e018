"""``fit-report``: rebuild OUT/report.html from an existing fit-kitti output folder.

Example:
  fit-report fits --gt KITTI/training/label_2

The page (see ``fit.report.page``) needs no network; open it in any browser. With --gt it adds the
KITTI table, precision-recall curves, flip rate and dimension errors, and lists the worst
frames first.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from data_tools.command_line import CommandParser, CommandError, command, existing_folder


@command("fit-report")
def main(argv: list[str] | None = None) -> int:
    parser = CommandParser(prog="fit-report", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("out", type=Path, help="a fit-kitti output folder (with frames/ and data/)")
    parser.add_argument("--gt", type=Path, help="ground-truth label_2 folder (<id>.txt) to score the fits against")
    args = parser.parse_args(argv)
    existing_folder(args.out, "out")
    if not (args.out / "frames").is_dir() or not (args.out / "data").is_dir():
        raise CommandError(f"{args.out}: not a fit-kitti output folder (no frames/ and data/)")
    if args.gt is not None:
        existing_folder(args.gt, "--gt")
    from data_tools.kitti import KittiFormatError

    from fit.report.page import build_report
    from fit.report.run_folder import run_records

    for frame_id in run_records(args.out)[1]:
        print(
            f"fit-report: warning: {args.out / 'frames' / f'{frame_id}.json'} is cut short or not a frame record: "
            "left out (a fit-kitti rerun into this folder refits it)",
            file=sys.stderr,
        )
    try:
        path = build_report(args.out, args.gt)
    except KittiFormatError as error:
        raise CommandError(str(error)) from None
    print(f"report: {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
