"""Commands on a machine that is not idle: each default against another thread policy.

    PYOPENGL_PLATFORM=osmesa .venv/bin/python benchmarks/bench_busy.py --set SET [--frames 6] [--out DIR] \\
        [--command fit-kitti lift-kitti train-prior] [--views VIEWS --steps 40]

SET is a synth-kitti folder (e.g. ``make demo``'s outputs/demo/synth); its first ``--frames``
frames are fitted (``fit-kitti``) or lifted (``lift-kitti``, on 10x as many frames: a frame
takes it some 50 ms) by whole commands. ``train-prior`` trains ``--steps`` steps on the
render-views folder VIEWS (the CPU config). Each command runs three ways for each of two
settings: fit-kitti's and lift-kitti's default (one single-thread process a core) against one
process of every core's threads (``--workers 1 --threads CORES``); train-prior's default (one
process of every core's threads) against ``--threads 1``:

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


def lift_kitti_command(training: Path, split: Path, out: Path, *extra: str) -> list[str]:
    """``lift-kitti`` on the frames of ``split`` (fit-kitti's inputs), no progress bar."""
    command = fit_kitti_command(training, split, out, *extra)
    command[2] = "fit.commands.lift_kitti"
    return command


def train_prior_command(views: Path, steps: int, out: Path, *extra: str) -> list[str]:
    """``train-prior`` for ``steps`` steps on ``views`` (one held-out evaluation, at the end), no progress bar."""
    sets = [f"max_steps={steps}", "decay_steps=0", "free_latent_steps=0", f"eval_every={steps + 1}", "log_every=10"]
    return [sys.executable, "-m", "prior.train_cli", "--data", str(views), "--out", str(out), "--no-progress"] + [
        "--set",
        *sets,
        *extra,
    ]


def loaded_rows(make, settings: dict, work: Path) -> dict:
    """(quiet, busy, twin) wall seconds of ``make(out, *extra)`` for each setting's extra flags."""
    rows = {}
    for name, extra in settings.items():
        outs = [work / f"{len(rows)}_{k}" for k in range(2)]
        for out in outs:
            shutil.rmtree(out, ignore_errors=True)
        quiet = timed([make(outs[0], *extra)])[0]
        shutil.rmtree(outs[0])
        busy_loop = subprocess.Popen([sys.executable, "-c", "while True: pass"])
        try:
            busy = timed([make(outs[0], *extra)])[0]
        finally:
            busy_loop.kill()
        shutil.rmtree(outs[0])
        twin = timed([make(out, *extra) for out in outs])
        for out in outs:
            shutil.rmtree(out, ignore_errors=True)
        rows[name] = (quiet, busy, max(twin))
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--set", type=Path, help="a synth-kitti output folder (fit-kitti, lift-kitti)")
    parser.add_argument("--frames", type=int, default=6, help="frames fitted (lift-kitti: 10x as many)")
    parser.add_argument("--views", type=Path, help="a render-views output folder (train-prior)")
    parser.add_argument("--steps", type=int, default=40, help="train-prior's steps")
    parser.add_argument(
        "--command", nargs="+", default=["fit-kitti"], choices=["fit-kitti", "lift-kitti", "train-prior"]
    )
    parser.add_argument("--out", type=Path, help="scratch folder (default: a temporary one)")
    args = parser.parse_args()
    if {"fit-kitti", "lift-kitti"} & set(args.command) and args.set is None:
        parser.error("--set is needed for fit-kitti and lift-kitti")
    if "train-prior" in args.command and args.views is None:
        parser.error("--views is needed for train-prior")
    work = Path(tempfile.mkdtemp(prefix="bench_busy_")) if args.out is None else args.out
    work.mkdir(parents=True, exist_ok=True)
    os.environ.setdefault("PYOPENGL_PLATFORM", "osmesa")
    cores = str(os.cpu_count() or 1)
    processes = {
        "--workers auto (default)": [],
        f"--workers 1 --threads {cores}": ["--workers", "1", "--threads", cores],
    }
    try:
        for command in args.command:
            if command == "train-prior":
                settings = {f"default ({cores} threads)": [], "--threads 1": ["--threads", "1"]}
                what = f"{args.steps} steps on {args.views}"
                rows = loaded_rows(
                    lambda out, *extra: train_prior_command(args.views, args.steps, out, *extra), settings, work
                )
            else:
                count = args.frames * (10 if command == "lift-kitti" else 1)
                frames = (args.set / "ImageSets" / "val.txt").read_text().split()[:count]
                split = work / f"split_{command}.txt"
                split.write_text("".join(f"{f}\n" for f in frames))
                make = fit_kitti_command if command == "fit-kitti" else lift_kitti_command
                what = f"{len(frames)} frames of {args.set}"
                rows = loaded_rows(lambda out, *extra: make(args.set / "training", split, out, *extra), processes, work)
            print(f"\n{command}: {what}, {cores} cores; whole commands, wall seconds")
            print(f"{'setting':28s} {'quiet':>8s} {'busy core':>16s} {'two at once':>16s}")
            for name, (quiet, busy, twin) in rows.items():
                print(f"{name:28s} {quiet:8.1f} {busy:8.1f} ({busy / quiet:4.2f}x) {twin:8.1f} ({twin / quiet:4.2f}x)")
            (a, b) = rows.values()
            print(f"{'ratio default / the other':28s} {a[0] / b[0]:8.2f} {a[1] / b[1]:16.2f} {a[2] / b[2]:16.2f}")
    finally:
        if args.out is None:
            shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
