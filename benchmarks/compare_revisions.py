"""Renderer speed at two git revisions, interleaved in one process: a ratio that survives a noisy VM.

On a shared machine lone timings drift by +-10 % within minutes, which is as large as most
single optimisations. This script loads ``prior/`` as it is at ``--base`` (any git revision)
and as it is in the working tree, as two packages in one process, and alternates fwd+bwd
renders of the benchmark scene between them, so that both see the same machine.

    python benchmarks/compare_revisions.py --base HEAD~3 [--size 64] [--steps 30] [--cars 6 --per-car 6]
"""

from __future__ import annotations

import argparse
import importlib
import subprocess
import sys
import tarfile
import tempfile
import time
from io import BytesIO
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))


def load_prior_at(revision: str, into: Path, name: str):
    """Import the ``prior`` package of ``revision`` as the top-level package ``name``."""
    archive = subprocess.run(
        ["git", "-C", str(ROOT), "archive", revision, "prior"], capture_output=True, check=True
    ).stdout
    with tarfile.open(fileobj=BytesIO(archive)) as tar:
        tar.extractall(into, filter="data")
    (into / "prior").rename(into / name)
    sys.path.insert(0, str(into))
    return importlib.import_module(name)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--base", required=True, help="git revision to compare the working tree against")
    parser.add_argument("--size", type=int, default=64, help="crop size in pixels (square)")
    parser.add_argument("--steps", type=int, default=30, help="fwd+bwd renders of each version")
    parser.add_argument("--threads", type=int, default=2, help="torch threads (the targets assume 2)")
    parser.add_argument("--cars", type=int, default=6, help="cars of the scene (default 6)")
    parser.add_argument(
        "--per-car", type=int, default=6, help="crops a car: 6 like the hypotheses, 1 like the fit's winners"
    )
    args = parser.parse_args()

    import torch

    torch.set_num_threads(args.threads)
    from scenes import benchmark_loss, random_cars

    import prior as current

    with tempfile.TemporaryDirectory() as folder:
        base = load_prior_at(args.base, Path(folder), "prior_at_base")
        crops = random_cars(args.cars, args.per_car, args.size, seed=0)
        verts = crops.verts.clone().requires_grad_(True)
        textures = crops.textures.clone().requires_grad_(True)

        def step(module) -> float:
            verts.grad = textures.grad = None
            start = time.perf_counter()
            benchmark_loss(crops.render(module.render_mesh, verts, textures, args.size)).backward()
            return (time.perf_counter() - start) * 1000 / verts.shape[0]

        versions = {args.base: base, "working tree": current}
        for module in versions.values():
            for _ in range(5):
                step(module)
        times: dict[str, list[float]] = {label: [] for label in versions}
        for i in range(args.steps):
            order = list(versions) if i % 2 else list(reversed(versions))
            for label in order:
                times[label].append(step(versions[label]))
    medians = {label: sorted(values)[len(values) // 2] for label, values in times.items()}
    print(
        f"fwd+bwd at {args.size} x {args.size}, {args.cars * args.per_car} crops, median of {args.steps} interleaved "
        "steps, torch threads "
        f"{args.threads}"
    )
    for label, value in medians.items():
        print(f"  {label:<16} {value:.3f} ms/crop")
    print(f"  ratio working tree / {args.base}: {medians['working tree'] / medians[args.base]:.3f}")


if __name__ == "__main__":
    main()
