"""Digest of fit-kitti's labels on a fixed set of frames: a refactor that changes no behaviour
leaves it byte-identical, so two checkouts can be compared without an accuracy run.

    PYOPENGL_PLATFORM=osmesa .venv/bin/python benchmarks/label_digest.py [--checkout DIR] [--frames 6] \\
        [--set SYNTH] [--config configs/fit.yaml]

Fits the first ``--frames`` frames of a ``synth-kitti`` set (default: ``bench_accuracy``'s
held-out default-noise set, made once under outputs/label_digest)
with the code of ``--checkout`` (default: this one), one torch thread, and prints each frame's
SHA-256 of the KITTI label text and the digest of all of them. Run it once per checkout and
compare the last line.
"""

from __future__ import annotations

import argparse
import hashlib
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def make_set(out: Path, frames: int) -> Path:
    """``bench_accuracy``'s held-out default-noise set (made once, in its own process, so that
    no module of this checkout is loaded before ``--checkout``'s)."""
    command = [
        sys.executable,
        str(ROOT / "benchmarks" / "bench_accuracy.py"),
        "--make-sets-only",
        "--noise",
        "default",
        "--frames",
        str(frames),
        "--out",
        str(out),
    ]
    subprocess.run(command, check=True, capture_output=True, cwd=ROOT)
    return out / "synth_default"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument(
        "--checkout", type=Path, default=ROOT, help="the monodr checkout whose code fits (default: this one)"
    )
    parser.add_argument("--frames", type=int, default=6)
    parser.add_argument("--set", type=Path, help="a synth-kitti output folder (default: made once under outputs/)")
    parser.add_argument(
        "--config", type=Path, help="fit config YAML (default: the checkout's defaults, configs/fit.yaml)"
    )
    args = parser.parse_args()
    synth = args.set or make_set(ROOT / "outputs" / "label_digest", args.frames)
    sys.path.insert(0, str(args.checkout.resolve()))
    import torch

    from data_tools.kitti import format_labels
    from fit.config import load_fit_config
    from fit.fitter import fit_frame
    from fit.evidence.inputs import load_frame
    from prior.weights import load_decoder

    torch.set_num_threads(1)
    config = load_fit_config(args.config or args.checkout / "configs" / "fit.yaml")
    decoder = load_decoder()
    training = synth / "training"
    ids = (synth / "ImageSets" / "val.txt").read_text().split()[: args.frames]
    total = hashlib.sha256()
    for frame_id in ids:
        inputs = load_frame(training, frame_id, training / "detections.json", training / "depth")
        text = format_labels(fit_frame(inputs, decoder, config).labels)
        total.update(text.encode())
        print(f"{frame_id}  {len(text.splitlines()):2d} cars  {hashlib.sha256(text.encode()).hexdigest()[:16]}")
    print(f"all {len(ids)} frames  {total.hexdigest()[:16]}  ({args.checkout.resolve()})")


if __name__ == "__main__":
    main()
