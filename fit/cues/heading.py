"""Turning fitted cars round by the heading cue (``fit.cues.heading_net``), after the fit.

The fit settles each car's axis well, but which end is the front is its weakest decision: a car
and the same car turned round render alike. The heading cue reads the front / back asymmetry
of the car's mask and depth directly and gives the chance ``p`` that the car faces more than 90
degrees away from its fitted heading. A car is turned round (``rotation_y`` and ``alpha`` plus
pi; its box is the same box) when

    log(p / (1 - p)) > heading_cue_threshold + heading_cue_margin_weight * heading_margin

so the fit's own evidence (``heading_margin``: how much worse its best turned hypothesis
scored) raises the bar. A car whose fit tried no turned hypothesis (no margin) is not turned.
Each car's record gets ``heading_cue`` (p, for the heading the fit ended with) and
``turned_by_cue``.
"""

from __future__ import annotations

import math
import time
from dataclasses import replace
from functools import lru_cache
from pathlib import Path

import numpy as np
import torch

from fit.cues.heading_net import BUNDLED_HEADING, HeadingNet, heading_crop, load_heading_net

from fit.evidence.inputs import FrameInputs
from fit.parameters import wrap_angle
from fit.records import FrameFit


def setting_weights(setting: str, bundled: Path) -> Path | None:
    """The weights file a cue setting (``heading_cue``, ``size_cue``) names: ``bundled`` (that
    file), ``none`` (None) or a path."""
    if setting == "none":
        return None
    return bundled if setting == "bundled" else Path(setting)


def cue_weights(setting: str) -> Path | None:
    """The weights file a ``heading_cue`` setting names (``setting_weights``)."""
    return setting_weights(setting, BUNDLED_HEADING)


@lru_cache(maxsize=4)
def cue_net(setting: str, device: str) -> HeadingNet | None:
    """The net of a ``heading_cue`` setting (None for ``none``), loaded once a process and
    device; ``prior.weights.WeightsError`` for a missing or foreign file."""
    path = cue_weights(setting)
    return None if path is None else load_heading_net(path, device)


def cue_crops(inputs: FrameInputs, detections: list[int], size: int, window: bool = False) -> torch.Tensor:
    """(N, size, size, 3) float32 ``heading_crop`` of each listed detection of the frame
    (``window``: read through the crop's window, as ``heading_crop`` says)."""
    masks, boxes = inputs.detections.masks, inputs.detections.boxes
    crops = [heading_crop(inputs.depth, masks[d], boxes[d], size, window) for d in detections]
    if not crops:
        return torch.zeros(0, size, size, 3)
    return torch.from_numpy(np.stack(crops))


def should_turn(p_turn: np.ndarray, margin: np.ndarray, threshold: float, margin_weight: float) -> np.ndarray:
    """(N,) bool: the rule of the module docstring. p_turn: (N,) in [0, 1]; margin: (N,) >= 0,
    NaN or inf where the fit tried no turned hypothesis.

    >>> should_turn(np.array([0.9, 0.9, 0.6, 0.9]), np.array([0.0, 0.5, 0.0, np.nan]), 1.0, 4.0)
    array([ True, False, False, False])
    """
    p = np.clip(np.asarray(p_turn, dtype=np.float64), 1e-6, 1 - 1e-6)
    margin = np.asarray(margin, dtype=np.float64)
    if p.shape != margin.shape or p.ndim != 1:
        raise ValueError(f"p_turn and margin must be (N,) alike, got {p.shape} and {margin.shape}")
    logit = np.log(p / (1 - p))
    known = np.isfinite(margin)
    return known & (logit > threshold + margin_weight * np.where(known, margin, 0.0))


def apply_heading_cue(
    fit: FrameFit, inputs: FrameInputs, net: HeadingNet, threshold: float, margin_weight: float
) -> FrameFit:
    """``fit`` (a ``FrameFit`` of ``inputs``) with the cars the cue turns round turned, and every
    ``CarFit`` holding ``heading_cue`` and ``turned_by_cue``. The labels hold the finite cars
    in the order of ``fit.cars``."""
    if not fit.cars:
        return fit
    started = time.perf_counter()
    device = next(net.parameters()).device
    crops = cue_crops(inputs, [c.detection for c in fit.cars], net.config.crop_size).to(device)
    alpha = torch.tensor([c.alpha if math.isfinite(c.alpha) else 0.0 for c in fit.cars], device=device)
    p_turn = net.turn_probability(crops, alpha).cpu().double().numpy()
    margin = np.array([np.nan if c.heading_margin is None else c.heading_margin for c in fit.cars])
    finite = np.array([c.finite for c in fit.cars])
    fit = turned_round(fit, p_turn, should_turn(p_turn, margin, threshold, margin_weight) & finite)
    seconds = time.perf_counter() - started
    timings = {**fit.timings, "heading_cue": seconds, "total": fit.timings.get("total", 0.0) + seconds}
    return replace(fit, timings=timings)


def turned_round(fit: FrameFit, p_turn: np.ndarray, turn: np.ndarray) -> FrameFit:
    """``fit`` with the cars ``turn`` (N,) bool names (finite ones only) turned round by pi, and
    every ``CarFit`` holding ``heading_cue`` (``p_turn``, (N,)) and ``turned_by_cue``; the labels
    hold the finite cars in the order of ``fit.cars``."""
    cars = []
    for car, p, flag in zip(fit.cars, p_turn, turn):
        car = replace(car, heading_cue=float(p), turned_by_cue=bool(flag))
        if flag:
            car = replace(
                car, rotation_y=float(_wrap(car.rotation_y + math.pi)), alpha=float(_wrap(car.alpha + math.pi))
            )
        cars.append(car)
    rows = np.asarray(turn, bool)[[c.finite for c in fit.cars]]
    labels = fit.labels
    if rows.any():
        labels = replace(
            labels,
            rotation_y=np.where(rows, _wrap(labels.rotation_y + math.pi), labels.rotation_y),
            alpha=np.where(rows, _wrap(labels.alpha + math.pi), labels.alpha),
        )
    return replace(fit, labels=labels, cars=cars)


def _wrap(angle) -> np.ndarray:
    """``fit.parameters.wrap_angle`` of a float or an array, in float64."""
    return wrap_angle(torch.as_tensor(angle, dtype=torch.float64)).numpy()
