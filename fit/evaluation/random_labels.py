"""Random KITTI-like ground truth and noisy predictions: the evaluator's test and benchmark data,
and a known input for ``fit.evaluation.reference``."""

from __future__ import annotations

import math

import numpy as np

from data_tools.kitti import Labels, box_corners

K = np.array([[721.5, 0.0, 609.6], [0.0, 721.5, 172.9], [0.0, 0.0, 1.0]])


def _objects(rng, n, kinds):
    loc = np.stack([rng.uniform(-15, 15, n), rng.normal(1.65, 0.1, n), rng.uniform(5, 60, n)], 1)
    dims = np.stack([rng.normal(1.53, 0.14, n), rng.normal(1.63, 0.1, n), rng.normal(3.88, 0.43, n)], 1).clip(0.5)
    ry = rng.uniform(-math.pi, math.pi, n)
    corners = box_corners(dims, loc, ry)
    uv = corners @ K.T
    uv = uv[..., :2] / uv[..., 2:3]
    box = np.concatenate([uv.min(1), uv.max(1)], 1)
    box = np.stack(
        [box[:, 0].clip(0, 1241), box[:, 1].clip(0, 374), box[:, 2].clip(0, 1241), box[:, 3].clip(0, 374)], 1
    )
    alpha = ry - np.arctan2(loc[:, 0], loc[:, 2])
    return Labels(
        type=np.array(kinds, dtype=object),
        truncated=rng.choice([0.0, 0.0, 0.2, 0.4], n),
        occluded=rng.choice([0, 0, 1, 2], n).astype(np.int64),
        alpha=alpha,
        bbox=box,
        dimensions=dims,
        location=loc,
        rotation_y=ry,
        score=np.full(n, np.nan),
    )


def random_frame(rng, cars=6):
    n = max(0, int(rng.poisson(cars)))
    kinds = list(rng.choice(["Car"] * 8 + ["Van", "Pedestrian"], n)) if n else []
    gt = _objects(rng, n, kinds)
    if rng.uniform() < 0.3:
        x = rng.uniform(0, 1100)
        dc = Labels(
            type=np.array(["DontCare"], dtype=object),
            truncated=np.array([-1.0]),
            occluded=np.array([-1]),
            alpha=np.array([-10.0]),
            bbox=np.array([[x, 150.0, x + 80, 190]]),
            dimensions=-np.ones((1, 3)),
            location=-1000 * np.ones((1, 3)),
            rotation_y=np.array([-10.0]),
            score=np.array([np.nan]),
        )
        gt = Labels.concatenate([gt, dc])
    keep = (gt.type != "DontCare") & (rng.uniform(size=len(gt)) < 0.85)
    det = gt.select(keep)
    m = len(det)
    det = Labels(
        type=det.type,
        truncated=det.truncated,
        occluded=det.occluded,
        alpha=det.alpha + rng.normal(0, 0.3, m),
        bbox=det.bbox + rng.normal(0, 3, (m, 4)),
        dimensions=det.dimensions * rng.normal(1, 0.05, (m, 3)),
        location=det.location + rng.normal(0, 1, (m, 3)) * np.array([0.3, 0.1, 1.0]) * det.location[:, 2:3] / 20,
        rotation_y=det.rotation_y + rng.normal(0, 0.2, m),
        score=rng.uniform(0.3, 1.0, m),
    )
    false = _objects(rng, int(rng.poisson(2)), [])
    if len(false) == 0:
        false = Labels()
    else:
        false = Labels(
            **{
                **{f: getattr(false, f) for f in Labels.__dataclass_fields__},
                "type": np.array(["Car"] * len(false), dtype=object),
                "score": rng.uniform(0.0, 0.7, len(false)),
            }
        )
    return gt, Labels.concatenate([det, false])


def random_split(frames, seed=0, cars=6):
    rng = np.random.default_rng(seed)
    gt, pred = {}, {}
    for i in range(frames):
        gt[f"{i:06d}"], pred[f"{i:06d}"] = random_frame(rng, cars)
    return gt, pred
