"""``observe``: everything that happens to a frame before the fit's first step, once.

In order: the detections' masks are snapped onto the image's colour edges (``mask_snap_px``;
every later reading of a mask takes the snapped one), the usable detections are picked, the
size cue reads each car's size, the road plane is fitted (or taken level) and its band under
each car read (``fit.evidence.road.RoadBand``), the depth map is calibrated on it per car, the
cars' surface points are lifted for L_hull, and the crops are cut at full and at hypothesis
scale. The result is a frozen ``Observation``; ``fit.fitter.FrameFitter`` holds the variables
and runs the loop on it.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace

import numpy as np
import torch

from fit.config import FitConfig
from fit.cues.size import cue_sizes, size_net
from fit.cues.size_net import SizeEstimate
from fit.evidence.crops import Crops, make_crops
from fit.evidence.inputs import FrameInputs, cut_edges, usable_detections
from fit.evidence.lifted_points import hull_points, map_trust
from fit.evidence.mask_edges import snap_masks
from fit.evidence.occluders import hidden_edges, occluder_masks
from fit.evidence.road import (
    GroundDepths,
    RoadBand,
    RoadPlane,
    blend_contacts,
    fit_road_plane,
    ground_depths,
    lower_valid_share,
)
from fit.objective.hull import HullPoints
from fit.parameters import translation_shift


@dataclass(frozen=True)
class Observation:
    """What one frame shows the fitter, for its N usable cars (of the frame's M detections).

    inputs: the frame as the fit reads it: its detections' masks snapped (``mask_snap_px``).
    mask_offsets: (M,) int64 pixels each detection's mask moved when snapped (0 unsnapped).
    keep: (N,) int64 positions of the usable detections in ``inputs.detections``.
    cut: (N, 4) bool, the image edges (``fit.evidence.inputs.EDGES``: left, top, right, bottom)
        each car's box touches: the image cuts the car there (``border``).
    open_edges: (N, 4) bool, the box edges that are not the car's: its cut edges and, with
        ``occluder_margin > 0``, the edges where something in front ends its mask
        (``fit.evidence.occluders.hidden_edges``); L_b does not charge a render beyond them.
    sizes: the size cue's estimate of the N cars (``fit.cues.size``); None without the cue.
    crops: the cars' crops at ``crop_size``; hypothesis_crops: the same boxes at
        ``hypothesis_scale`` of it (``crops`` itself at scale 1). Both have their depth divided
        by ``depth_ratio`` unless ``depth_calibration: none``. None when N = 0.
    score_2d: (N,) float32 detection scores.
    road: the road plane (level, or fitted); road_normal: (3,) float32 its unit normal.
    band: the road band under the N cars (``RoadBand``).
    depth_ratio: (N,) float64 observed / analytic road depth under each car (1 uncalibrated).
    tilt_share: (N,) float64 in [0, 1], the share of each car's depth tilt that L_d leaves
        unpaid (``fit.objective.losses.depth_loss``; 0 unless ``road+contact`` and ``depth_tilt_spread``).
    P: (3, 4) float32 the camera's projection; shift: (3,) float32 K^-1 P[:, 3], metres.
    hull: each car's visible surface points, their trust and slack; None unless ``hull_weight > 0``.
    road_choice: how the frame's road and map calibration were chosen (``choose_road``), as
        ``frames/<id>.json``'s "road" records it.
    ranging: whether the map is a ranging sensor's (``choose_road``).
    seconds: seconds spent on the timed parts of the preparation ("mask_snap", "size_cue").
    """

    inputs: FrameInputs
    mask_offsets: np.ndarray
    keep: np.ndarray
    cut: np.ndarray
    open_edges: np.ndarray
    sizes: SizeEstimate | None
    crops: Crops | None
    hypothesis_crops: Crops | None
    score_2d: torch.Tensor
    road: RoadPlane
    road_normal: torch.Tensor
    band: RoadBand
    depth_ratio: np.ndarray
    P: torch.Tensor
    shift: torch.Tensor
    tilt_share: np.ndarray
    hull: HullPoints | None = None
    road_choice: dict = field(default_factory=dict)
    ranging: bool = False
    seconds: dict = field(default_factory=dict)

    @property
    def num_cars(self) -> int:
        return len(self.keep)


def _calibrated(crops: Crops, depth_ratio: np.ndarray, config: FitConfig) -> Crops:
    """``crops`` with each car's observed depth divided by its ``depth_ratio``."""
    if config.depth_calibration == "none":
        return crops
    ratio = torch.tensor(depth_ratio, dtype=crops.depth.dtype, device=crops.depth.device)
    return replace(crops, depth=crops.depth / ratio[:, None, None])


def choose_road(depth: np.ndarray, config: FitConfig) -> tuple[bool, dict]:
    """Whether this frame's map is a ranging sensor's, and the frame's road record (its "road"
    in ``frames/<id>.json``: the map's kind and why, the plane, the calibration).

    A map valid on less than ``ranging_share`` of the image's lower part
    (``fit.evidence.road.lower_valid_share``) is a ranging sensor's (a LiDAR scan), metric where
    it has points. Its road band then shows whether the road model holds at each car, and
    ``observe`` calibrates a car only where that band agrees with the model within
    ``ranging_tolerance``: elsewhere the model, not the map, is wrong there (a tilt, a crown, a
    rise far ahead), and the car's depth is taken as measured. A dense map is a network's
    estimate, calibrated as ``config`` says.

    >>> sparse = np.zeros((100, 40), np.float32); sparse[55:, ::20] = 9.0
    >>> ranging, why = choose_road(sparse, FitConfig())
    >>> ranging, why["map"]
    (True, 'ranging (valid on 5 % of the lower image, under ranging_share 30 %)')
    """
    share = lower_valid_share(depth)
    percent = f"valid on {100 * share:.0f} % of the lower image"
    ranging = share < config.ranging_share
    if ranging:
        kind = f"ranging ({percent}, under ranging_share {100 * config.ranging_share:.0f} %)"
    else:
        kind = f"estimate ({percent})"
    return ranging, {"map": kind, "plane": config.road_plane, "depth_calibration": config.depth_calibration}


def kept_detections(inputs: FrameInputs, config: FitConfig, only: list[int] | None = None) -> np.ndarray:
    """(N,) int64 positions in ``inputs.detections`` of the cars the fit takes: the usable
    detections, or just those of them at the positions ``only`` lists."""
    keep = usable_detections(
        inputs.detections,
        inputs.image.shape[:2],
        config.min_height,
        config.border,
        config.min_score,
        config.min_cut_extent,
    )
    return keep if only is None else keep[list(only)]


def _contact_ratios(
    inputs: FrameInputs,
    keep: np.ndarray,
    cut: np.ndarray,
    config: FitConfig,
    road: RoadPlane,
    band_ratio,
    spreads,
    sizes,
) -> np.ndarray:
    """``road+contact``: each car's band ratio blended with the depth its silhouette's contact
    with the road gives, by how far each can be trusted there. A car the image cuts (``cut``
    (N, 4), any edge) keeps its band ratio: its mask's lowest row need not be where it meets the
    road (the nearest wheels may be out of view)."""
    heights = np.full(len(keep), config.mean_dims[0])
    height_sigmas = np.full(len(keep), config.std_dims[0] / config.mean_dims[0])
    if sizes is not None:
        heights, height_sigmas = sizes.dims[:, 0].cpu().double().numpy(), sizes.sigma[:, 0].cpu().double().numpy()
    ground = ground_depths(
        inputs.detections.masks,
        keep,
        inputs.calib.P2,
        np.clip(heights, 0.5, 1.9 * config.camera_height),  # silhouette_depths takes heights under 2 H
        height_sigmas,
        config.camera_height,
        config.contact_edge_px,
        road.normal,
        checked=config.ground_sigma == "checked",
    )
    whole = ~cut.any(axis=1)
    ground = GroundDepths(np.where(whole, ground.depth, np.nan), np.where(whole, ground.sigma, np.inf))
    return blend_contacts(
        band_ratio,
        inputs.depth,
        inputs.detections.masks,
        keep,
        ground,
        np.hypot(config.contact_map_sigma, spreads),
    )


def _road(inputs: FrameInputs, config: FitConfig, ranging: bool, road_choice: dict) -> RoadPlane:
    """The road under the frame's cars (level, or fitted for ``road_plane: fitted`` and for a
    ranging map whose fitted plane tilts at least ``ranging_min_tilt``), noting in
    ``road_choice["plane"]`` which and why."""
    level = RoadPlane(height=config.camera_height)
    if config.road_plane != "fitted" and not ranging:
        return level
    road = fit_road_plane(inputs.depth, inputs.detections.masks, inputs.calib.P2, config.camera_height)
    tilt = float(np.degrees(np.arccos(np.clip(road.normal[1], -1, 1))))
    if not road.inliers:
        road_choice["plane"] = "level (the fitted plane fell back: too few road pixels or too steep a tilt)"
        return road
    if config.road_plane != "fitted" and tilt < config.ranging_min_tilt:
        # A ranging map's plane tilted by less than this is within what its own stray points
        # (kerbs, unmasked objects) put into the fit: the level road is the better model.
        road_choice["plane"] = f"level (the ranging map's road tilts {tilt:.2f} deg, under ranging_min_tilt)"
        return level
    road_choice["plane"] = f"fitted (tilted {tilt:.2f} deg)"
    return road


def observe(
    inputs: FrameInputs,
    config: FitConfig,
    device: torch.device | str = "cpu",
    only: list[int] | None = None,
    sizes: SizeEstimate | None = None,
) -> Observation:
    """The frame's ``Observation`` (module docstring). ``only`` keeps just these usable
    detections (by position among them), e.g. one car at a time; a frame without usable cars
    gives N = 0 and no crops. ``sizes``: the kept cars' size estimate to use instead of running
    the size cue of ``config.size_cue`` (None: run it; ``size_cue: none``: no estimate, and
    ``road+contact`` takes ``mean_dims``' height and ``std_dims``' spread)."""
    device = torch.device(device)
    seconds = {}
    mask_offsets = np.zeros(len(inputs.detections), np.int64)
    if config.mask_snap_px > 0:
        start = time.perf_counter()
        snapped = snap_masks(inputs.image, inputs.detections.masks, config.mask_snap_px)
        seconds["mask_snap"] = time.perf_counter() - start
        inputs = replace(inputs, detections=replace(inputs.detections, masks=snapped.masks))
        mask_offsets = snapped.offsets
    ranging, road_choice = choose_road(inputs.depth, config)
    keep = kept_detections(inputs, config, only)
    cut = cut_edges(inputs.detections.boxes[keep], inputs.image.shape[:2], config.border)
    if sizes is None and len(keep):
        net = size_net(config.size_cue, str(device))
        if net is not None:
            start = time.perf_counter()
            sizes = cue_sizes(inputs, [int(d) for d in keep], net)
            seconds["size_cue"] = time.perf_counter() - start
    P = torch.tensor(inputs.calib.P2, dtype=torch.float32, device=device)
    road = RoadPlane(height=config.camera_height)
    if len(keep) and (config.depth_calibration != "none" or config.ground_weight > 0):
        road = _road(inputs, config, ranging, road_choice)
    # The road band under each car: its depth ratio, and for road+contact and the hull how far
    # the map can be trusted there: the band's ratio errs at the car by what the band cannot see
    # (contact_map_sigma) and by how much the map's error changes along the band (its spreads).
    band = RoadBand(
        inputs.depth,
        inputs.detections.masks,
        inputs.detections.boxes[keep],
        inputs.calib.P2,
        config.camera_height,
        road.normal,
    )
    hull_used = len(keep) > 0 and config.hull_weight > 0
    depth_ratio, tilt_share = np.ones(len(keep)), np.zeros(len(keep))
    band_ratio = spreads = None
    if len(keep) and (config.depth_calibration != "none" or hull_used):
        band_ratio = band.ratios()
    if len(keep) and (config.depth_calibration == "road+contact" or hull_used):
        spreads = band.spreads()
    if len(keep) and config.depth_calibration != "none":
        depth_ratio = band_ratio
    if len(keep) and config.depth_calibration == "road+contact":
        if config.depth_tilt_spread > 0:
            tilt_share = spreads**2 / (spreads**2 + config.depth_tilt_spread**2)
        depth_ratio = _contact_ratios(inputs, keep, cut, config, road, depth_ratio, spreads, sizes)
    if len(keep) and ranging and config.depth_calibration != "none":
        # A ranging map is calibrated only where its road agrees with the road model.
        agree = np.abs(np.log(band_ratio)) <= config.ranging_tolerance
        depth_ratio = np.where(agree, depth_ratio, 1.0)
        road_choice["taken as measured"] = f"{int((~agree).sum())} of {len(keep)} cars (road off the plane there)"
    hull = None
    if hull_used:  # the trust reads the map against the road alone, before the blend
        trust = map_trust(band_ratio, spreads, config.hull_trust_sigma)
        slack = config.hull_scatter_margin * band.scatters()
        masks, P2 = inputs.detections.masks, inputs.calib.P2
        hull = hull_points(inputs.depth, masks, keep, P2, depth_ratio, trust, slack, device=device)
    crops = hypothesis_crops = occluders = None
    open_edges = cut.copy()
    if len(keep) and config.occluder_margin > 0:
        boxes, masks = inputs.detections.boxes[keep], inputs.detections.masks
        occluders = occluder_masks(inputs.depth, masks, keep, boxes, config.occluder_margin)
        open_edges |= hidden_edges(inputs.depth, masks, keep, boxes, config.occluder_margin)
    if len(keep):
        crops = _calibrated(make_crops(inputs, keep, config, device, occluders=occluders), depth_ratio, config)
        # Hypotheses are scored on the same crops at a lower resolution (hypothesis_scale): a
        # 15-degree choice needs no full-resolution render, and it is most of a step's rendering.
        hypothesis_crops = crops
        if config.hypothesis_scale != 1:
            scaled = make_crops(inputs, keep, config, device, config.hypothesis_scale, occluders)
            hypothesis_crops = _calibrated(scaled, depth_ratio, config)
    return Observation(
        inputs=inputs,
        mask_offsets=mask_offsets,
        keep=keep,
        cut=cut,
        open_edges=open_edges,
        sizes=sizes,
        crops=crops,
        hypothesis_crops=hypothesis_crops,
        score_2d=torch.tensor(inputs.detections.scores[keep], dtype=torch.float32, device=device),
        road=road,
        road_normal=torch.tensor(road.normal, dtype=torch.float32, device=device),
        band=band,
        depth_ratio=depth_ratio,
        P=P,
        shift=translation_shift(P),
        tilt_share=tilt_share,
        hull=hull,
        road_choice=road_choice,
        ranging=ranging,
        seconds=seconds,
    )
