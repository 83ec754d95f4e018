"""fit-kitti speed: one 6-car synth-kitti frame at fit-kitti's defaults (``fit.config.FitConfig``),
the size and heading cues included.

    PYOPENGL_PLATFORM=osmesa .venv/bin/python benchmarks/bench_fit.py [--weights W] [--steps S] [--threads 2] \\
        [--repeats 3] [--frames 50 --workers 1 2]

Prints a frame's wall time in a warm process (the once-a-process start-up is timed on its own
line), peak RSS and the time split (decoder, render, losses, scoring, optimiser,
I/O) of the batched fitter, and in the same run four baselines: the hypotheses rendered with
the decoder's full mesh (``hypothesis_mesh_step: 1``), the hypotheses scored through
``render_mesh`` instead of ``fit.objective.scoring_kernels``, the batched fitter with the PyTorch
selection step (the CUDA path; it scores through ``render_mesh`` too) instead of the compiled
CPU kernels, and the paper's way, the
same frame fitted one car at a time with one hypothesis per renderer call. With
``--frames N``, N frames of the same kind of scene go through ``fit-kitti`` as 1, 2, ...
(``--workers``) plain ``--shard`` processes sharing the cores: frames a second for each, and
the rate a core scaled to a 16-core machine on paper.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from fit_command import fit_kitti_command  # noqa: E402
from fit.config import FitConfig  # noqa: E402
from fit.fitter import TIMED, FrameFitter  # noqa: E402
from fit.cues.heading import apply_heading_cue, cue_net  # noqa: E402
from fit.evidence.inputs import load_frame, usable_detections  # noqa: E402
from prior import keep_freed_memory  # noqa: E402
from prior.weights import load_decoder  # noqa: E402


class OneHypothesisPerCall(FrameFitter):
    """The paper's way: each hypothesis rendered (and scored) in its own call."""

    def _choose_hypotheses(self, unit, textures, boxes, cars, index=0):
        from fit.objective.hypotheses import hypothesis_angles
        from fit.parameters import Boxes3D, alpha_to_ry

        with torch.no_grad():
            angles = hypothesis_angles(boxes.alpha.detach(), self.config.hypotheses, self.random_draws())
            scores = []
            for column in range(angles.shape[1]):
                ry = alpha_to_ry(angles[:, column], boxes.location.detach())
                losses, _ = self._render_and_losses(
                    unit.detach(),
                    textures.detach(),
                    Boxes3D(boxes.location.detach(), boxes.dims.detach(), ry, angles[:, column]),
                    ry,
                    1,
                    cars,
                )
                scores.append(losses.total)
            best = torch.stack(scores, 1).argmin(1)
            self.set_alpha(angles[torch.arange(self.num_cars), best])


class ReferenceScoring(FrameFitter):
    """The fit with its hypotheses scored through ``render_mesh`` and the loss functions (the
    reference of ``fit.objective.scoring_kernels``)."""

    compiled_scoring = False


class MeshAgreement(FrameFitter):
    """The fit as it is, counting how often the full mesh would have picked the same hypothesis
    (the same states, the same random angles) as the scoring mesh did."""

    agree = total = 0

    def _choose_hypotheses(self, unit, textures, boxes, cars, index=0):
        states = [g.get_state() for g in self.generators]
        yaw = self.variables.yaw.detach().clone()
        scoring, self.scoring_mesh = self.scoring_mesh, self.mesh
        super()._choose_hypotheses(unit, textures, boxes, cars, index)
        full = self.chosen.clone()
        for g, state in zip(self.generators, states):
            g.set_state(state)
        with torch.no_grad():
            self.variables.yaw.copy_(yaw)
        self.scoring_mesh = scoring
        super()._choose_hypotheses(unit, textures, boxes, cars, index)
        self.agree += int((full == self.chosen).sum())
        self.total += int(full.numel())


def six_car_frame(folder: Path, frames: int = 6) -> tuple[Path, str]:
    """A synth-kitti frame with at least 6 usable cars (seeds tried in order)."""
    cars = folder / "cars"
    subprocess.run(
        [
            sys.executable,
            "-m",
            "data_tools.make_cars_cli",
            "--out",
            str(cars),
            "--count",
            "12",
            "--seed",
            "777",
            "--sheet",
            "0",
        ],
        check=True,
        capture_output=True,
        cwd=ROOT,
    )
    config = folder / "scene.yaml"
    config.write_text("scene:\n  cars_per_frame: 9.0\n  max_distance: 35.0\n")
    synth = folder / "synth"
    subprocess.run(
        [
            sys.executable,
            "-m",
            "data_tools.synth_kitti_cli",
            "--out",
            str(synth),
            "--frames",
            str(max(frames, 6)),
            "--seed",
            "3",
            "--cars",
            str(cars),
            "--noise",
            "default",
            "--config",
            str(config),
        ],
        check=True,
        capture_output=True,
        cwd=ROOT,
    )
    training = synth / "training"
    for frame_id in (f"{i:06d}" for i in range(6)):
        inputs = load_frame(training, frame_id, training / "detections.json", training / "depth")
        if len(usable_detections(inputs.detections, inputs.image.shape[:2], 20.0, 1.0)) >= 6:
            return training, frame_id
    raise SystemExit("no synthetic frame with 6 usable cars; change the seed")


def throughput(training: Path, frames: int, workers: list[int], folder: Path, weights: Path | None) -> None:
    """Wall time of ``frames`` frames fitted by N plain ``fit-kitti --shard I/N`` processes, each
    with cores / N torch threads, for each N of ``workers``; frames a second, and the machine
    scaled on paper."""
    split = folder / "throughput.txt"
    split.write_text("".join(f"{i:06d}\n" for i in range(frames)))
    cores = os.cpu_count() or 1
    print(f"\nthroughput: {frames} frames, fit-kitti --shard I/N processes on {cores} cores")
    print(
        f"{'processes':>10s}{'threads each':>14s}{'wall s':>10s}{'frames/s':>10s}{'s a frame':>11s}{'start-up s':>12s}"
    )
    best = 0.0
    for count in workers:
        threads = max(1, cores // count)
        out = folder / f"throughput_{count}"
        command = fit_kitti_command(training, split, out, "--threads", str(threads))
        command += ["--weights", str(weights)] if weights else []
        start = time.perf_counter()
        processes = [
            subprocess.Popen(
                command + ["--shard", f"{i}/{count}"], cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL
            )
            for i in range(count)
        ]
        codes = [p.wait() for p in processes]
        wall = time.perf_counter() - start
        if any(codes):
            raise SystemExit(f"fit-kitti failed (exit codes {codes}); see {out / 'errors.jsonl'}")
        summary = json.loads((out / "summary.json").read_text())
        rate = frames / wall
        best = max(best, rate / min(cores, count * threads))
        print(
            f"{count:10d}{threads:14d}{wall:10.1f}{rate:10.3f}{summary['seconds_per_frame']:11.2f}"
            f"{summary['start_up_seconds']:12.2f}"
        )
    hours = 3769 / (best * 16) / 3600
    print(
        f"on paper, 16 cores at this machine's best rate a core: {best * 16:.2f} frames/s, "
        f"KITTI val (3769 frames) in {hours:.1f} h (16 one-thread processes, about 0.5 GB each)"
    )


def baselines(inputs, decoder, config, device, cars, batched, io_seconds, reference_times) -> None:
    """The same frame fitted the other ways (see the module docstring), each against ``batched``."""
    # The hypotheses scored with every grid line of the decoder's mesh: the subgrid's share.
    start = time.perf_counter()
    full = replace(config, hypothesis_mesh_step=1)
    FrameFitter(inputs, decoder, full, device, only=list(range(cars))).run()
    full_mesh = time.perf_counter() - start
    print(f"{'hypotheses on the full mesh':28s}{full_mesh + io_seconds:10.2f}  ({full_mesh / batched:.2f}x the time)")
    agreement = MeshAgreement(inputs, decoder, config, device, only=list(range(cars)))
    agreement.run()
    print(
        f"  the scoring mesh picks the full mesh's hypothesis in "
        f"{100 * agreement.agree / max(agreement.total, 1):.1f} % "
        f"of {agreement.total} (car, step) choices"
    )
    reference_scoring = statistics.median(reference_times)
    print(
        f"{'scored through render_mesh':28s}{reference_scoring + io_seconds:10.2f}  "
        f"({reference_scoring / batched:.2f}x the time, medians of {len(reference_times)} in turn)"
    )
    # The same fit with the vectorised PyTorch selection step (CUDA's path) instead of
    # the compiled CPU kernels: the kernels' share of the speed.
    fitter = FrameFitter(inputs, decoder, config, device, only=list(range(cars)))
    fitter.settings = replace(fitter.settings, selection="torch")
    start = time.perf_counter()
    fitter.run()
    torch_selection = time.perf_counter() - start
    print(
        f"{'batched, PyTorch selection':28s}{torch_selection + io_seconds:10.2f}  "
        f"({torch_selection / batched:.2f}x the time)"
    )
    start = time.perf_counter()
    for car in range(cars):
        OneHypothesisPerCall(inputs, decoder, config, device, only=[car]).run()
    sequential = time.perf_counter() - start
    print(f"{'one car, one hypothesis a call':28s}{sequential + io_seconds:10.2f}")
    print(f"speed-up {sequential / batched:.1f}x")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--weights", type=Path, help="decoder weights (default: bundled)")
    parser.add_argument("--steps", type=int, help="Adam steps (default: the config's)")
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--skip-baseline", action="store_true")
    parser.add_argument(
        "--repeats",
        type=int,
        default=3,
        help="runs of the frame, each beside one scored through render_mesh (default 3)",
    )
    parser.add_argument("--device", default="cpu", help="cpu or cuda (default cpu)")
    parser.add_argument("--frames", type=int, default=0, help="also time this many frames through fit-kitti processes")
    parser.add_argument(
        "--workers", type=int, nargs="+", default=[1, 2], help="process counts for --frames (default 1 2)"
    )
    args = parser.parse_args()
    if args.repeats < 1:
        parser.error(f"--repeats must be >= 1, got {args.repeats}")
    torch.set_num_threads(args.threads)
    keep_freed_memory()
    decoder = load_decoder(args.weights, device=args.device)
    for p in decoder.parameters():
        p.requires_grad_(False)
    folder = Path(tempfile.mkdtemp(prefix="bench_fit_"))
    try:
        training, frame_id = six_car_frame(folder, args.frames)
        start = time.perf_counter()
        inputs = load_frame(training, frame_id, training / "detections.json", training / "depth")
        io_seconds = time.perf_counter() - start
        config = FitConfig() if args.steps is None else FitConfig(steps=args.steps)
        usable = len(
            usable_detections(
                inputs.detections, inputs.image.shape[:2], config.min_height, config.border, config.min_score
            )
        )
        cars = min(usable, 6)
        # Once a process, not once a frame: numba loads (or, the first time, compiles) the
        # renderer's selection kernels.
        start = time.perf_counter()
        FrameFitter(inputs, decoder, FitConfig(steps=2), args.device, only=[0]).run()
        start_up = time.perf_counter() - start
        # The fit and the fit scored through render_mesh, in turn: this machine's speed drifts
        # by tens of percent over a minute, and the ratio of medians of interleaved runs does not.
        times, reference_times = [], []
        cue = cue_net(config.heading_cue, str(args.device))  # fit_frame's last part, timed with the fit
        for _ in range(args.repeats):
            start = time.perf_counter()
            fit = FrameFitter(inputs, decoder, config, args.device, only=list(range(cars))).run()
            if cue is not None:
                fit = apply_heading_cue(
                    fit, inputs, cue, config.heading_cue_threshold, config.heading_cue_margin_weight
                )
            times.append(time.perf_counter() - start)
            if not args.skip_baseline:
                start = time.perf_counter()
                ReferenceScoring(inputs, decoder, config, args.device, only=list(range(cars))).run()
                reference_times.append(time.perf_counter() - start)
        batched = statistics.median(times)
        peak_gb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20
        print(
            f"frame {frame_id}: {cars} cars, {config.steps} steps, {len(config.hypotheses)} hypotheses a step, "
            f"{args.threads} threads"
        )
        print(f"{'':28s}{'seconds':>10s}")
        print(
            f"{'batched (monodr) wall':28s}{batched + io_seconds:10.2f}  (median of {args.repeats}: "
            + ", ".join(f"{t + io_seconds:.2f}" for t in times)
            + "; the split below is the last run's)"
        )
        parts = [*TIMED, *(key for key in ("mask_snap", "size_cue", "heading_cue") if key in fit.timings)]
        for key in parts:
            print(f"  {key:26s}{fit.timings[key]:10.2f}")
        print(f"  {'I/O (load frame)':26s}{io_seconds:10.2f}")
        other = times[-1] - sum(fit.timings[k] for k in parts)  # the last run, as the split
        print(f"  {'other (autograd, python)':26s}{other:10.2f}")
        print(f"peak RSS {peak_gb:.2f} GB")
        print(f"{'process start-up (once)':28s}{start_up:10.2f}  (not in the frame's time: lazy imports, kernel cache)")
        if not args.skip_baseline:
            baselines(inputs, decoder, config, args.device, cars, batched, io_seconds, reference_times)
        if args.frames:
            throughput(training, args.frames, args.workers, folder, args.weights)
    finally:
        shutil.rmtree(folder, ignore_errors=True)


if __name__ == "__main__":
    main()
