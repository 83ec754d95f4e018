"""After how many steps each car's box stays near its final box: what a per-car stop could save.

    PYOPENGL_PLATFORM=osmesa .venv/bin/python benchmarks/settle_steps.py SET FRAMES

SET is a synth-kitti folder; the first FRAMES frames of its split are fitted at the default
config, one thread, and for each car the last step at which its box (location, dimensions,
heading) lay further than a tolerance from its final box is printed as a distribution.
"""

import math
import sys
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from fit.config import FitConfig  # noqa: E402
from fit.evidence.inputs import load_frame  # noqa: E402
from fit.fitter import FrameFitter  # noqa: E402
from prior.weights import load_decoder  # noqa: E402

torch.set_num_threads(1)
decoder = load_decoder()
for parameter in decoder.parameters():
    parameter.requires_grad_(False)
S = Path(sys.argv[1])
tr = S / "training"
ids = (S / "ImageSets" / "val.txt").read_text().split()[: int(sys.argv[2])]
config = FitConfig()
settle = {1: [], 2: []}  # tolerance level -> steps after which the car never moves more than tol again
for f in ids:
    inputs = load_frame(tr, f, tr / "detections.json", tr / "depth")
    fitter = FrameFitter(inputs, decoder, config)
    if not fitter.num_cars:
        continue
    track = []
    for index in range(config.steps):
        fitter.step(index)
        b = fitter.boxes()
        heading = torch.stack([torch.sin(b.ry), torch.cos(b.ry)], 1)
        track.append(torch.cat([b.location, b.dims, heading], 1).detach().numpy())
    track = np.stack(track)  # (steps, N, 8)
    final = track[-1]
    for level, (tol_m, tol_yaw) in {1: (0.05, math.radians(2)), 2: (0.02, math.radians(1))}.items():
        for car in range(track.shape[1]):
            off_m = np.abs(track[:, car, :6] - final[car, :6]).max(axis=1)
            off_y = np.abs(track[:, car, 6:] - final[car, 6:]).max(axis=1)
            moving = np.flatnonzero((off_m > tol_m) | (off_y > tol_yaw))
            settle[level].append(int(moving[-1]) + 1 if len(moving) else 0)
for level, name in ((1, "within 5 cm and 2 deg of the final box"), (2, "within 2 cm and 1 deg")):
    s = np.array(settle[level])
    print(
        f"{name}: cars {len(s)}, from step median {np.median(s):.0f}, p75 {np.percentile(s, 75):.0f}, "
        f"p90 {np.percentile(s, 90):.0f}, max {s.max()}; mean share of the steps needed {s.mean() / config.steps:.2f}"
    )
