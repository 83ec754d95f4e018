"""The lifter applied to a frame: the detections the fitter would take, lifted to 3D boxes.

``lift_frame`` gives a ``fit.records.FrameFit`` whose cars are ``CarFit`` records like the
fitter's (so ``lift-kitti`` writes, reports and evaluates through the same run folder), with
``hypothesis: "lifter"``, no losses and ``lifter``: the net's uncertainties. ``frame_inputs``
cuts the net's inputs; the fitter reads ``lift_detections`` to start its cars there
(``fit.fitter.init_variables``).
"""

from __future__ import annotations

import math
from dataclasses import replace
from functools import lru_cache
from pathlib import Path

import numpy as np
import torch

from data_tools.kitti import Labels, projected_boxes
from fit.config import FitConfig
from fit.evidence.inputs import EDGES, FrameInputs, cut_edges, usable_detections
from fit.cues.heading import cue_crops, cue_net, setting_weights, turned_round
from fit.evidence.road import road_ratios
from fit.lifter.net import (
    BUNDLED_LIFTER,
    CHANNELS,
    SCALARS,
    Lifted,
    LifterInputs,
    LifterNet,
    crop_and_scalars,
    load_lifter,
)
from fit.records import CarFit, FrameFit

# The written score: the detector's, times exp(-sigma / SCORE_SIGMA) of the net's log-depth
# sigma, so that the cars whose distance the net is unsure of rank last (3D AP ranks by score).
SCORE_SIGMA = 0.1
SIGMA_NAMES = ("offset_u", "offset_v", "log_z", "log_h", "log_w", "log_l")


def lifter_weights(setting: str) -> Path | None:
    """The weights file a ``lifter`` setting names: bundled, none (None) or a path."""
    return setting_weights(setting, BUNDLED_LIFTER)


@lru_cache(maxsize=4)
def lifter_net(setting: str, device: str) -> LifterNet | None:
    """The net of a ``lifter`` setting (None for ``none``), loaded once a process and device;
    ``prior.weights.WeightsError`` for a missing or foreign file."""
    path = lifter_weights(setting)
    return None if path is None else load_lifter(path, device)


def frame_inputs(
    inputs: FrameInputs, detections: np.ndarray, border: float, size: int, device, camera_height: float = 1.65
) -> LifterInputs:
    """The net's inputs (``fit.lifter.net.LifterInputs``) of the listed detections of a frame;
    ``camera_height``: metres above a level road, for each car's road ratio."""
    detections = np.asarray(detections, dtype=np.int64)
    boxes = inputs.detections.boxes[detections]
    cut = cut_edges(boxes, inputs.image.shape[:2], border)
    ratios = car_road_ratios(inputs, boxes, camera_height)
    crops, scalars, z_ref = [], [], []
    for row, index in enumerate(detections):
        mask, P2 = inputs.detections.masks[index], inputs.calib.P2
        crop, values, z = crop_and_scalars(
            inputs.image, inputs.depth, mask, boxes[row], P2, cut[row], size, float(ratios[row])
        )
        crops.append(crop)
        scalars.append(values)
        z_ref.append(z)
    count = len(detections)
    return LifterInputs(
        crops=torch.from_numpy(np.stack(crops) if count else np.zeros((0, size, size, CHANNELS), np.float32)).to(
            device
        ),
        scalars=torch.from_numpy(np.stack(scalars) if count else np.zeros((0, SCALARS), np.float32)).to(device),
        z_ref=torch.tensor(z_ref, dtype=torch.float32, device=device),
        boxes=torch.as_tensor(boxes, dtype=torch.float32, device=device).reshape(-1, 4),
    )


def car_road_ratios(inputs: FrameInputs, boxes: np.ndarray, camera_height: float) -> np.ndarray:
    """(N,) the map's observed / analytic depth on the level road under each box (N, 4)."""
    if not len(boxes):
        return np.ones(0)
    return road_ratios(inputs.depth, inputs.detections.masks, boxes, inputs.calib.P2, camera_height)


def lift_detections(
    inputs: FrameInputs, detections: np.ndarray, net: LifterNet, border: float, camera_height: float = 1.65
) -> Lifted:
    """The lifter's ``Lifted`` boxes of the listed detections (on the net's device)."""
    device = next(net.parameters()).device
    given = frame_inputs(inputs, detections, border, net.config.crop_size, device, camera_height)
    P = torch.as_tensor(inputs.calib.P2, dtype=torch.float32, device=device)
    return net.lift(given, P)


def lifter_record(lifted: Lifted, car: int) -> dict:
    """Car ``car``'s ``CarFit.lifter``: the net's sigmas by name and its flip probability."""
    sigma = lifted.sigma[car].detach().cpu().double().tolist()
    return {"sigma": dict(zip(SIGMA_NAMES, sigma)), "flip": float(lifted.flip[car])}


def lift_frame(inputs: FrameInputs, net: LifterNet, config: FitConfig) -> FrameFit:
    """Every detection the fitter would take (``usable_detections`` under ``config``), lifted."""
    size = inputs.image.shape[:2]
    keep = usable_detections(
        inputs.detections, size, config.min_height, config.border, config.min_score, config.min_cut_extent
    )
    lifted = lift_detections(inputs, keep, net, config.border, config.camera_height)

    def as_np(t: torch.Tensor) -> np.ndarray:
        return t.detach().cpu().double().numpy()

    location, dims = as_np(lifted.boxes.location), as_np(lifted.boxes.dims)
    ry, alpha, sigma = as_np(lifted.boxes.ry), as_np(lifted.boxes.alpha), as_np(lifted.sigma)
    score_2d = inputs.detections.scores[keep].astype(np.float64)
    score = score_2d * np.exp(-sigma[:, 2] / SCORE_SIGMA) if len(keep) else score_2d
    finite = np.isfinite(np.concatenate([location, dims, ry[:, None], sigma], axis=1)).all(axis=1)
    labels = Labels(
        type=np.array(["Car"] * len(keep), dtype=object),
        truncated=np.full(len(keep), -1.0),
        occluded=np.full(len(keep), -1, dtype=np.int64),
        alpha=alpha,
        bbox=np.zeros((len(keep), 4)),
        dimensions=dims,
        location=location,
        rotation_y=ry,
        score=score,
    ).select(finite)
    height, width = size
    bbox = projected_boxes(labels, inputs.calib) if len(labels.type) else np.zeros((0, 4))
    bbox = np.clip(bbox, [0, 0, 0, 0], [width - 1, height - 1, width - 1, height - 1])
    labels = replace(labels, bbox=bbox)
    cut = cut_edges(inputs.detections.boxes[keep], size, config.border)
    offset, z = as_np(lifted.offset), as_np(lifted.z)
    cars, row = [], 0
    for car, detection in enumerate(keep):
        box = tuple(bbox[row].tolist()) if finite[car] else (math.nan,) * 4
        row += int(finite[car])
        variables = {
            "offset": offset[car].tolist(),
            "depth": float((z[car] - config.mean_depth) / config.std_depth),
            "dims": ((dims[car] - np.array(config.mean_dims)) / np.array(config.std_dims)).tolist(),
            "yaw": [math.sin(alpha[car]), math.cos(alpha[car])],
        }
        cars.append(
            CarFit(
                detection=int(detection),
                finite=bool(finite[car]),
                score_2d=float(score_2d[car]),
                score_3d=float(score[car]),
                location=tuple(location[car].tolist()),
                dimensions=tuple(dims[car].tolist()),
                rotation_y=float(ry[car]),
                alpha=float(alpha[car]),
                bbox=box,
                variables=variables,
                losses={},
                confidence={},
                depth_ratio=1.0,
                depth_tilt_share=0.0,
                hull_trust=None,
                hull_slack=None,
                mask_offset_px=0,
                hypothesis="lifter",
                heading_margin=None,
                road_normal=(0.0, 1.0, 0.0),
                size_cue=None,
                size_cue_sigma=None,
                truncated=bool(cut[car].any()),
                cut_edges=tuple(edge for edge, c in zip(EDGES, cut[car]) if c),
                lifter=lifter_record(lifted, car),
            )
        )
    fit = FrameFit(inputs.frame_id, labels, cars, {}, {})
    cue = cue_net(config.heading_cue, str(next(net.parameters()).device))
    return fit if cue is None else heading_checked(fit, inputs, cue, config.heading_cue_threshold)


def heading_checked(fit: FrameFit, inputs: FrameInputs, cue, threshold: float) -> FrameFit:
    """``fit``'s lifted cars, each turned round where the heading cue (``fit.cues.heading``) and
    the lifter together find the other way more likely: the log-odds of the two reads,
    ``logit(cue) + logit(flip)``, above ``threshold``. Each car keeps ``heading_cue`` (the cue's
    probability) and ``turned_by_cue``; its ``lifter`` record stays the lifter's own answer."""
    if not fit.cars:
        return fit
    device = next(cue.parameters()).device
    crops = cue_crops(inputs, [c.detection for c in fit.cars], cue.config.crop_size, window=True).to(device)
    alpha = torch.tensor([c.alpha if math.isfinite(c.alpha) else 0.0 for c in fit.cars], device=device)
    # one look of the cue (no mirror): the lifter's own flip is the second read
    p_cue = np.clip(cue.turn_probability(crops, alpha, mirrored=False).cpu().double().numpy(), 1e-6, 1 - 1e-6)
    p_flip = np.clip([c.lifter["flip"] for c in fit.cars], 1e-6, 1 - 1e-6)
    odds = np.log(p_cue / (1 - p_cue)) + np.log(p_flip / (1 - p_flip))
    turn = (odds > threshold) & np.array([c.finite for c in fit.cars])
    return turned_round(fit, p_cue, turn)
