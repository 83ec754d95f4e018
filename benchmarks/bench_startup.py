"""How fast every command answers before it computes: ``--help``, and an argument error.

    .venv/bin/python benchmarks/bench_startup.py [--repeats 5]

Each command runs as a fresh process (its console script in this checkout's venv), the
median of ``--repeats`` runs; the table ends with ``python -c pass`` as the floor and
``python -c "import torch"`` as the cost the commands defer until their arguments are checked.
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent
COMMANDS = (
    "fit-kitti",
    "eval-kitti",
    "fit-report",
    "export-mesh",
    "train-prior",
    "train-heading",
    "train-size",
    "synth-kitti",
    "make-cars",
    "render-views",
    "lidar-depth",
)


def seconds(command: list[str], repeats: int) -> float:
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        subprocess.run(command, capture_output=True, cwd=ROOT, check=False)
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    print(f"{'command':16s} {'--help (s)':>11s} {'bad argument (s)':>17s}")
    for name in COMMANDS:
        script = str(BIN / name)
        help_s = seconds([script, "--help"], args.repeats)
        bad_s = seconds([script, "--no-such-option"], args.repeats)
        print(f"{name:16s} {help_s:11.2f} {bad_s:17.2f}")
    print(f"{'python -c pass':16s} {seconds([sys.executable, '-c', 'pass'], args.repeats):11.2f}")
    print(f"{'import torch':16s} {seconds([sys.executable, '-c', 'import torch'], args.repeats):11.2f}")


if __name__ == "__main__":
    main()
