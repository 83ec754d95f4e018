"""fit-kitti speed: one 6-car synth-kitti frame at the paper's settings (150 steps, 5 hypotheses).

    PYOPENGL_PLATFORM=osmesa .venv/bin/python benchmarks/bench_fit.py [--weights W] [--steps 150] [--threads 2]

Prints a frame's wall time in a warm process (the once-a-process start-up is timed on its own
line), peak RSS and the time split (decoder, render, losses, scoring, optimiser,
I/O) of the batched fitter, and in the same run two baselines: the batched fitter with the
PyTorch selection step (the CUDA path) instead of the compiled CPU kernels, and the paper's way,
the same frame fitted one car at a time with one hypothesis per renderer call.
"""

from __future__ import annotations

import argparse
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from fit.config import FitConfig  # noqa: E402
from fit.fitter import FrameFitter  # noqa: E402
from fit.inputs import load_frame, usable_detections  # noqa: E402
from prior import keep_freed_memory  # noqa: E402
from prior.weights import load_decoder  # noqa: E402


class OneHypothesisPerCall(FrameFitter):
    """The paper's way: each hypothesis rendered (and scored) in its own call."""

    def _choose_hypotheses(self, unit, textures, boxes):
        from fit.hypotheses import hypothesis_angles
        from fit.parameters import Boxes3D, alpha_to_ry

        with torch.no_grad():
            angles = hypothesis_angles(boxes.alpha.detach(), self.config.hypotheses, self.generator)
            scores = []
            for column in range(angles.shape[1]):
                ry = alpha_to_ry(angles[:, column], boxes.location.detach())
                losses, _ = self._render_and_losses(
                    unit.detach(),
                    textures.detach(),
                    Boxes3D(boxes.location.detach(), boxes.dims.detach(), ry, angles[:, column]),
                    ry,
                    1,
                )
                scores.append(losses.total)
            best = torch.stack(scores, 1).argmin(1)
            self.set_alpha(angles[torch.arange(self.num_cars), best])


def six_car_frame(folder: Path) -> tuple[Path, str]:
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
            "6",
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


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--weights", type=Path, help="decoder weights (default: bundled)")
    parser.add_argument("--steps", type=int, default=150)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--skip-baseline", action="store_true")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    keep_freed_memory()
    decoder = load_decoder(args.weights)
    for p in decoder.parameters():
        p.requires_grad_(False)
    folder = Path(tempfile.mkdtemp(prefix="bench_fit_"))
    try:
        training, frame_id = six_car_frame(folder)
        start = time.perf_counter()
        inputs = load_frame(training, frame_id, training / "detections.json", training / "depth")
        io_seconds = time.perf_counter() - start
        config = FitConfig(steps=args.steps)
        usable = len(usable_detections(inputs.detections, inputs.image.shape[:2], config.min_height, config.border))
        cars = min(usable, 6)
        # Once a process, not once a frame: torch imports torch._dynamo at the first optimiser
        # and numba loads (or, the first time, compiles) the renderer's selection kernels.
        start = time.perf_counter()
        FrameFitter(inputs, decoder, FitConfig(steps=2), only=[0]).run()
        start_up = time.perf_counter() - start
        start = time.perf_counter()
        fitter = FrameFitter(inputs, decoder, config, only=list(range(cars)))
        fit = fitter.run()
        batched = time.perf_counter() - start
        peak_gb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20
        print(
            f"frame {frame_id}: {cars} cars, {args.steps} steps, {len(config.hypotheses)} hypotheses a step, "
            f"{args.threads} threads"
        )
        print(f"{'':28s}{'seconds':>10s}")
        print(f"{'batched (monodr) wall':28s}{batched + io_seconds:10.2f}")
        for key in ("decoder", "render", "losses", "scoring", "optimiser"):
            print(f"  {key:26s}{fit.timings[key]:10.2f}")
        print(f"  {'I/O (load frame)':26s}{io_seconds:10.2f}")
        other = batched - sum(fit.timings[k] for k in ("decoder", "render", "losses", "scoring", "optimiser"))
        print(f"  {'other (autograd, python)':26s}{other:10.2f}")
        print(f"peak RSS {peak_gb:.2f} GB")
        print(f"{'process start-up (once)':28s}{start_up:10.2f}  (not in the frame's time: lazy imports, kernel cache)")
        if not args.skip_baseline:
            # The same fit with the vectorised PyTorch selection step (CUDA's path) instead of
            # the compiled CPU kernels: the kernels' share of the speed.
            fitter = FrameFitter(inputs, decoder, config, only=list(range(cars)))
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
                OneHypothesisPerCall(inputs, decoder, config, only=[car]).run()
            sequential = time.perf_counter() - start
            print(f"{'one car, one hypothesis a call':28s}{sequential + io_seconds:10.2f}")
            print(f"speed-up {sequential / batched:.1f}x")
    finally:
        shutil.rmtree(folder, ignore_errors=True)


if __name__ == "__main__":
    main()
