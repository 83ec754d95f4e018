"""fit-kitti on a machine that is not idle: the default workers against one multi-thread process.

    PYOPENGL_PLATFORM=osmesa .venv/bin/python benchmarks/bench_busy.py --set SET [--frames 6] [--out DIR]

SET is a synth-kitti folder (e.g. ``make demo``'s outputs/demo/synth). The first ``--frames``
frames of its split are fitted by whole ``fit-kitti`` commands, three ways each for two
settings, the default (``--workers auto``: one single-thread process a core) and one process of
every core's threads (``--workers 1 --threads CORES``):

- quiet: alone;
- busy: beside a plain Python loop that keeps one core busy;
- twin: two such runs started at once (each one's time).

Prints each wall time, its ratio to the quiet run, and the ratio of the two settings.
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from fit_command import fit_kitti_command  # noqa: E402


def timed(commands: list[list[str]]) -> list[float]:
    """Wall seconds of each command, all started at once."""
    start = time.perf_counter()
    running = [subprocess.Popen(c, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL) for c in commands]
    ends = []
    for process in running:
        process.wait()
        if process.returncode not in (0, 1):
            raise SystemExit(f"fit-kitti ended with status {process.returncode}: {' '.join(commands[0])}")
        ends.append(time.perf_counter() - start)
    return ends


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--set", type=Path, required=True, help="a synth-kitti output folder")
    parser.add_argument("--frames", type=int, default=6)
    parser.add_argument("--out", type=Path, help="scratch folder (default: a temporary one)")
    args = parser.parse_args()
    frames = (args.set / "ImageSets" / "val.txt").read_text().split()[: args.frames]
    work = Path(tempfile.mkdtemp(prefix="bench_busy_")) if args.out is None else args.out
    work.mkdir(parents=True, exist_ok=True)
    split = work / "split.txt"
    split.write_text("".join(f"{f}\n" for f in frames))
    os.environ.setdefault("PYOPENGL_PLATFORM", "osmesa")
    cores = str(os.cpu_count() or 1)
    settings = {
        "--workers auto (default)": [],
        f"--workers 1 --threads {cores}": ["--workers", "1", "--threads", cores],
    }
    rows = {}
    try:
        for name, extra in settings.items():
            outs = [work / f"{len(rows)}_{k}" for k in range(2)]
            for out in outs:
                shutil.rmtree(out, ignore_errors=True)
            quiet = timed([fit_kitti_command(args.set / "training", split, outs[0], *extra)])[0]
            shutil.rmtree(outs[0])
            busy_loop = subprocess.Popen([sys.executable, "-c", "while True: pass"])
            try:
                busy = timed([fit_kitti_command(args.set / "training", split, outs[0], *extra)])[0]
            finally:
                busy_loop.kill()
            shutil.rmtree(outs[0])
            twin = timed([fit_kitti_command(args.set / "training", split, out, *extra) for out in outs])
            rows[name] = (quiet, busy, max(twin))
    finally:
        if args.out is None:
            shutil.rmtree(work, ignore_errors=True)
    print(f"{len(frames)} frames of {args.set}, {cores} cores; whole fit-kitti commands, wall seconds")
    print(f"{'setting':28s} {'quiet':>8s} {'busy core':>16s} {'two at once':>16s}")
    for name, (quiet, busy, twin) in rows.items():
        print(f"{name:28s} {quiet:8.1f} {busy:8.1f} ({busy / quiet:4.2f}x) {twin:8.1f} ({twin / quiet:4.2f}x)")
    (a, b) = rows.values()
    print(f"{'ratio default / one process':28s} {a[0] / b[0]:8.2f} {a[1] / b[1]:16.2f} {a[2] / b[2]:16.2f}")


if __name__ == "__main__":
    main()
