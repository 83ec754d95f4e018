"""``fit_frame``: all cars of one frame fitted together by render-and-compare.

Per step (METHOD.md, paper section "Optimisation"):
1. decode every car's shape and texture latents once (the decoder runs B times a step);
2. render every rotation hypothesis of every car in one renderer call, without gradients,
   ordered car by car with equal counts (so texture lookups run in parallel), score them and
   set each car's angle to its best hypothesis;
3. render the winners with gradients, compute the losses per car and take one Adam step.
The cars' variables are independent, so the summed loss gives each car its own gradient.

Rendering: each car is rendered straight into its crop: the detection box grown by
``crop_margin`` on every side, resized to ``crop_size``, through ``crop_intrinsics``; P2's
translation column is applied as a shift of the camera-frame vertices by K^-1 P2[:, 3].
Observed crops are resampled from the full image (bilinear for colour and the foreground,
nearest for depth so that invalid pixels stay invalid).

Choices the paper leaves open, written down here: L_p composites the render over the observed
crop (see ``losses.pixel_loss``); the hypotheses' scores and the final losses use the same loss
weights; the written 2D box is the box of the projected mesh clipped to the image.
Initial shape latent: the decoder sees only the latent's direction, and Adam moves every
coordinate by about ``learning_rate`` a step whatever the gradient's scale, so a latent of norm r
turns by up to about lr * sqrt(D) / r radians a step. The paper's N(0, 0.01) draw has r ~ 0.03:
at lr 0.03 the first steps throw the shape across the sphere, and it settles only as Adam's
steps grow the norm. ``shape_init_norm: 1`` keeps the draw's direction (the same uniform random
point of the sphere) at norm 1, so the shape moves by at most about 5 degrees a step from where
it started. On 200 ``synth-kitti`` default frames this turned "optimised shapes" from worse
than frozen random ones into better (3D AP40@0.7 moderate 17.7 -> 22.4, random 20.3;
benchmarks/RESULTS.md). The texture latent keeps the paper's draw (unit norm measured no better).
Beyond the paper, off in its configuration: ``ground_weight`` adds L_g (``losses.ground_loss``),
which holds each car's bottom on the road plane that ``depth_calibration: road`` also uses
(level, or fitted to the frame's near road with ``road_plane: fitted``).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace

import numpy as np
import torch

from data_tools.kitti import Labels
from prior import crop_intrinsics, render_mesh
from prior.decoder import Decoder
from prior.render.mesh_template import cube_template
from prior.render.rasterize import RasterSettings

from .confidence import confidence, protrusion
from .config import FitConfig
from .hypotheses import hypothesis_angles, ssim_scores
from .inputs import FrameInputs, usable_detections
from .losses import box_loss, depth_loss, dimension_loss, ground_loss, mask_loss, pixel_loss
from .parameters import (
    Boxes3D,
    alpha_to_ry,
    boxes_from_variables,
    normalise_extent,
    place_mesh,
    project_points,
    translation_shift,
)
from .road import RoadPlane, fit_road_plane, road_ratios


@dataclass(frozen=True)
class FrameFit:
    """Result of one frame: KITTI labels (with scores) and a JSON-ready record per car."""

    frame_id: str
    labels: Labels
    cars: list
    timings: dict = field(default_factory=dict)


@dataclass(frozen=True)
class Crops:
    """Per-car observations, (B, Hc, Wc[, 3]) float32, and the crop cameras (B, 3, 3)."""

    boxes: torch.Tensor
    K: torch.Tensor
    rgb: torch.Tensor
    foreground: torch.Tensor
    depth: torch.Tensor

    @property
    def size(self) -> tuple[int, int]:
        return int(self.rgb.shape[1]), int(self.rgb.shape[2])


def crop_boxes(boxes: torch.Tensor, margin: float) -> torch.Tensor:
    """Detection boxes (B, 4) grown by ``margin`` times their size on every side."""
    size = boxes[:, 2:] - boxes[:, :2]
    return torch.cat([boxes[:, :2] - margin * size, boxes[:, 2:] + margin * size], dim=1)


def sample_crops(image: torch.Tensor, boxes: torch.Tensor, size: tuple[int, int], mode: str) -> torch.Tensor:
    """Resample ``image (H, W, C)`` inside each of ``boxes (B, 4)`` to (B, Hc, Wc, C); zeros outside.

    Crop pixel (i, j) samples image point u = x1 + (j + 0.5) (x2 - x1) / Wc (the geometry of
    ``crop_intrinsics``: the box edges are the crop's outer pixel edges).
    """
    height, width, channels = image.shape
    crop_h, crop_w = size
    j = (torch.arange(crop_w, dtype=boxes.dtype, device=boxes.device) + 0.5) / crop_w
    i = (torch.arange(crop_h, dtype=boxes.dtype, device=boxes.device) + 0.5) / crop_h
    u = boxes[:, 0:1] + j[None] * (boxes[:, 2:3] - boxes[:, 0:1])  # (B, Wc)
    v = boxes[:, 1:2] + i[None] * (boxes[:, 3:4] - boxes[:, 1:2])  # (B, Hc)
    grid_x = (u + 0.5) / width * 2 - 1
    grid_y = (v + 0.5) / height * 2 - 1
    grid = torch.stack([grid_x[:, None, :].expand(-1, crop_h, -1), grid_y[:, :, None].expand(-1, -1, crop_w)], dim=-1)
    source = image.permute(2, 0, 1)[None].expand(boxes.shape[0], -1, -1, -1)
    out = torch.nn.functional.grid_sample(source, grid, mode=mode, padding_mode="zeros", align_corners=False)
    return out.permute(0, 2, 3, 1)


def make_crops(
    inputs: FrameInputs, keep: np.ndarray, config: FitConfig, device: torch.device, scale: float = 1.0
) -> Crops:
    """The cars' observed crops at ``crop_size`` times ``scale`` (the same boxes at any scale)."""
    detections = inputs.detections
    boxes = torch.tensor(detections.boxes[keep], dtype=torch.float32, device=device)
    grown = crop_boxes(boxes, config.crop_margin)
    K = torch.tensor(inputs.calib.P2[:, :3], dtype=torch.float32, device=device).expand(len(keep), 3, 3)
    size = tuple(max(8, int(round(v * scale))) for v in config.crop_size)
    foreground = detections.masks.any(axis=0).astype(np.float32)
    image = torch.from_numpy(inputs.image).to(device)
    return Crops(
        boxes=boxes,
        K=crop_intrinsics(K.contiguous(), grown, size),
        rgb=sample_crops(image, grown, size, "bilinear"),
        foreground=sample_crops(torch.from_numpy(foreground)[..., None].to(device), grown, size, "bilinear")[..., 0],
        depth=sample_crops(torch.from_numpy(inputs.depth)[..., None].to(device), grown, size, "nearest")[..., 0],
    )


@dataclass(frozen=True)
class CarLosses:
    """Per-car (N,) loss terms and their weighted sum."""

    pixel: torch.Tensor
    box: torch.Tensor
    mask: torch.Tensor
    depth: torch.Tensor
    dimension: torch.Tensor
    ground: torch.Tensor
    total: torch.Tensor
    rendered_boxes: torch.Tensor


class FrameFitter:
    """Holds one frame's crops and variables; ``run`` does the optimisation (see the module docstring)."""

    def __init__(
        self,
        inputs: FrameInputs,
        decoder: Decoder,
        config: FitConfig,
        device: torch.device | str = "cpu",
        only: list[int] | None = None,
    ):
        """only: fit just these usable detections (by position among them), e.g. one car at a time."""
        self.inputs, self.decoder, self.config = inputs, decoder, config
        self.device = torch.device(device)
        self.keep = usable_detections(inputs.detections, inputs.image.shape[:2], config.min_height, config.border)
        if only is not None:
            self.keep = self.keep[list(only)]
        self.num_cars = len(self.keep)
        self.generator = torch.Generator().manual_seed(
            config.seed * 1_000_003 + int(inputs.frame_id) if inputs.frame_id.isdigit() else config.seed
        )
        self.P = torch.tensor(inputs.calib.P2, dtype=torch.float32, device=self.device)
        self.shift = translation_shift(self.P)
        self.settings = RasterSettings(sigma=config.sigma)
        self.timings = {"decoder": 0.0, "render": 0.0, "losses": 0.0, "scoring": 0.0, "optimiser": 0.0}
        self.chosen = None  # (B,) index into config.hypotheses of each car's last winner
        if not self.num_cars:
            return
        self.road = RoadPlane(height=config.camera_height)
        if config.road_plane == "fitted" and (config.depth_calibration == "road" or config.ground_weight > 0):
            self.road = fit_road_plane(inputs.depth, inputs.detections.masks, inputs.calib.P2, config.camera_height)
        self.road_normal = torch.tensor(self.road.normal, dtype=torch.float32, device=self.device)
        self.depth_ratio = np.ones(self.num_cars)
        if config.depth_calibration == "road":
            self.depth_ratio = road_ratios(
                inputs.depth,
                inputs.detections.masks,
                inputs.detections.boxes[self.keep],
                inputs.calib.P2,
                config.camera_height,
                normal=self.road.normal,
            )
        self.crops = self._calibrated(make_crops(inputs, self.keep, config, self.device))
        # Hypotheses are scored on the same crops at a lower resolution (hypothesis_scale): a
        # 15-degree choice needs no full-resolution render, and it is most of a step's rendering.
        self.hypothesis_crops = (
            self.crops
            if config.hypothesis_scale == 1
            else self._calibrated(make_crops(inputs, self.keep, config, self.device, config.hypothesis_scale))
        )
        self.score_2d = torch.tensor(inputs.detections.scores[self.keep], dtype=torch.float32, device=self.device)
        self.mean_dims = torch.tensor(config.mean_dims, dtype=torch.float32, device=self.device)
        self.std_dims = (
            torch.tensor(config.std_dims, dtype=torch.float32, device=self.device)
            if config.dimension_prior == "gaussian"
            else None
        )
        self._init_variables()

    def _calibrated(self, crops: Crops) -> Crops:
        """``crops`` with each car's observed depth divided by its ``depth_ratio``."""
        if self.config.depth_calibration == "none":
            return crops
        ratio = torch.tensor(self.depth_ratio, dtype=crops.depth.dtype, device=self.device)
        return replace(crops, depth=crops.depth / ratio[:, None, None])

    def _randn(self, *shape: int, std: float) -> torch.Tensor:
        return (torch.randn(*shape, generator=self.generator) * std).to(self.device)

    def _init_variables(self) -> None:
        config, count = self.config, self.num_cars
        dim = self.decoder.config.latent_size
        self.offset = torch.zeros(count, 2, device=self.device, requires_grad=True)
        depth = torch.zeros(count, device=self.device)
        if config.depth_init == "median":
            masks = self.inputs.detections.masks[self.keep]
            for car in range(count):
                values = self.inputs.depth[masks[car] & (self.inputs.depth > 0)]
                if values.size:
                    z = float(np.median(values)) / self.depth_ratio[car] + config.depth_init_offset
                    depth[car] = (z - config.mean_depth) / config.std_depth
        self.depth = depth.requires_grad_(True)
        self.dims = torch.zeros(count, 3, device=self.device, requires_grad=True)
        self.yaw = self._randn(count, 2, std=config.yaw_init_std).requires_grad_(True)
        shape = self._randn(count, dim, std=config.latent_init_std)
        if config.shape_init_norm > 0:
            # A multiply, not prior.normalize's divide: the fit is chaotic enough that a one-ulp
            # change of the start moves a car by centimetres, and the recorded tables used this.
            shape = shape * (config.shape_init_norm / shape.norm(dim=1, keepdim=True).clamp(min=1e-12))
        self.shape = shape.requires_grad_(True)
        texture = self._randn(count, dim, std=config.latent_init_std)
        if config.texture_init_norm > 0:  # as for the shape: the same direction, steadier steps
            texture = texture * (config.texture_init_norm / texture.norm(dim=1, keepdim=True).clamp(min=1e-12))
        self.texture = texture.requires_grad_(True)
        variables = [self.offset, self.depth, self.dims, self.yaw, self.texture]
        if config.shapes == "optimise":
            variables.append(self.shape)
        elif config.shapes == "random":
            with torch.no_grad():  # frozen at a random point of the sphere
                self.shape.copy_(torch.randn(count, dim, generator=self.generator).to(self.device))
        self.optimizer = torch.optim.Adam(variables, lr=config.learning_rate, betas=tuple(config.betas))
        if config.shapes == "cuboid":
            template = cube_template(self.decoder.config.grid_size).verts.to(self.device)
            self.cuboid = normalise_extent(template.expand(count, -1, -1))

    def boxes(self) -> Boxes3D:
        return boxes_from_variables(
            self.offset, self.depth, self.dims, self.yaw, self.crops.boxes, self.P, self.config.priors
        )

    def _decode(self) -> tuple[torch.Tensor, torch.Tensor]:
        start = time.perf_counter()
        if self.config.shapes == "cuboid":
            unit, textures = self.cuboid, self.decoder.decode_texture(self.texture)
        else:
            decoded = self.decoder(self.shape, self.texture)
            unit, textures = normalise_extent(decoded.verts), decoded.textures
        self.timings["decoder"] += time.perf_counter() - start
        return unit, textures

    def _render_and_losses(
        self,
        unit: torch.Tensor,
        textures: torch.Tensor,
        boxes: Boxes3D,
        ry: torch.Tensor,
        per_car: int,
        crops: Crops | None = None,
    ) -> tuple[CarLosses, object]:
        """Render ``per_car`` poses of each car (rows car-major) into ``crops`` (default: the
        full-resolution ones) and compute every loss term."""
        crops = self.crops if crops is None else crops
        start = time.perf_counter()
        expand = (lambda t: t.repeat_interleave(per_car, dim=0)) if per_car > 1 else (lambda t: t)
        verts = place_mesh(expand(unit), expand(boxes.location), expand(boxes.dims), ry)
        texture_index = torch.arange(self.num_cars, device=self.device).repeat_interleave(per_car)
        rendered = render_mesh(
            verts + self.shift,
            self.decoder.faces,
            expand(crops.K),
            crops.size,
            textures=textures,
            face_uvs=self.decoder.face_uvs,
            face_tiles=self.decoder.face_tiles,
            texture_index=texture_index,
            settings=self.settings,
        )
        middle = time.perf_counter()
        self.timings["render"] += middle - start
        projected = project_points(verts, self.P)
        rendered_boxes = torch.cat([projected.amin(dim=1), projected.amax(dim=1)], dim=1)
        foreground, config = expand(crops.foreground), self.config
        terms = {
            "pixel": pixel_loss(rendered.rgb, rendered.alpha, expand(crops.rgb)),
            "box": box_loss(rendered_boxes, expand(crops.boxes), config.box_margin),
            "mask": mask_loss(rendered.alpha, foreground),
            "depth": depth_loss(
                rendered.depth, expand(crops.depth), foreground, (rendered.depth > 0).to(rendered.depth.dtype)
            ),
            "dimension": dimension_loss(expand(boxes.dims), self.mean_dims, self.std_dims),
            "ground": ground_loss(expand(boxes.location), config.camera_height, self.road_normal),
        }
        total = (
            config.pixel_weight * terms["pixel"]
            + config.box_weight * terms["box"]
            + config.mask_weight * terms["mask"]
            + config.depth_weight * terms["depth"]
            + config.dimension_weight * terms["dimension"]
            + config.ground_weight * terms["ground"]
        )
        self.timings["losses"] += time.perf_counter() - middle
        return CarLosses(**terms, total=total, rendered_boxes=rendered_boxes), rendered

    @torch.no_grad()
    def _choose_hypotheses(self, unit: torch.Tensor, textures: torch.Tensor, boxes: Boxes3D) -> None:
        names = self.config.hypotheses
        if len(names) == 1:
            return
        count = len(names)
        angles = hypothesis_angles(boxes.alpha.detach(), names, self.generator)  # (B, count)
        location = boxes.location.detach().repeat_interleave(count, dim=0)
        ry = alpha_to_ry(angles.reshape(-1), location)
        crops = self.hypothesis_crops
        losses, rendered = self._render_and_losses(
            unit.detach(),
            textures.detach(),
            Boxes3D(boxes.location.detach(), boxes.dims.detach(), ry, angles.reshape(-1)),
            ry,
            count,
            crops,
        )
        start = time.perf_counter()
        config = self.config
        if config.scorer == "ssim":
            scores = ssim_scores(
                rendered.rgb, crops.rgb.repeat_interleave(count, 0), crops.foreground.repeat_interleave(count, 0)
            )
        elif config.scorer == "image":  # only the terms that compare the render with the image
            scores = (
                config.pixel_weight * losses.pixel + config.mask_weight * losses.mask + config.box_weight * losses.box
            )
        else:
            scores = losses.total
        best = scores.reshape(self.num_cars, count).argmin(dim=1)
        self.chosen = best
        self.set_alpha(angles[torch.arange(self.num_cars, device=self.device), best])
        self.timings["scoring"] += time.perf_counter() - start

    @torch.no_grad()
    def set_alpha(self, alpha: torch.Tensor) -> None:
        """Turn every car to the allocentric angle ``alpha (B,)``, keeping the norm of its
        (h_sin, h_cos) pair (so Adam's step size in the angle is unchanged)."""
        radius = self.yaw.norm(dim=1).clamp(min=1e-6)
        self.yaw.copy_(torch.stack([torch.sin(alpha), torch.cos(alpha)], dim=1) * radius[:, None])

    def scores_hypotheses(self, step: int) -> bool:
        """Whether step ``step`` (0-based) tries the rotation hypotheses: every step of the first
        ``hypothesis_warmup``, then every ``hypothesis_every``-th (0: never)."""
        every = self.config.hypothesis_every
        return step < self.config.hypothesis_warmup or (every > 0 and step % every == 0)

    def step(self, index: int = 0) -> CarLosses:
        unit, textures = self._decode()
        if self.scores_hypotheses(index):
            self._choose_hypotheses(unit, textures, self.boxes())
        boxes = self.boxes()
        losses, _ = self._render_and_losses(unit, textures, boxes, boxes.ry, 1)
        start = time.perf_counter()
        self.optimizer.zero_grad(set_to_none=True)
        losses.total.sum().backward()
        self.optimizer.step()
        self.timings["optimiser"] += time.perf_counter() - start
        return losses

    def run(self) -> FrameFit:
        started = time.perf_counter()
        if not self.num_cars:
            return FrameFit(self.inputs.frame_id, Labels(), [], {"total": time.perf_counter() - started})
        for index in range(self.config.steps):
            self.step(index)
        with torch.no_grad():
            unit, textures = self._decode()
            boxes = self.boxes()
            final, _ = self._render_and_losses(unit, textures, boxes, boxes.ry, 1)
        return self._result(boxes, final, time.perf_counter() - started)

    def _result(self, boxes: Boxes3D, final: CarLosses, seconds: float) -> FrameFit:
        config = self.config
        protruding = protrusion(final.rendered_boxes, self.crops.boxes)
        score = confidence(
            self.score_2d,
            final.mask,
            protruding,
            config.confidence,
            config.confidence_mask,
            config.confidence_protrusion,
        )
        height, width = self.inputs.image.shape[:2]
        box_2d = final.rendered_boxes.clone()
        box_2d[:, 0::2] = box_2d[:, 0::2].clamp(0, width - 1)
        box_2d[:, 1::2] = box_2d[:, 1::2].clamp(0, height - 1)
        values = [boxes.location, boxes.dims, boxes.ry, boxes.alpha, score, box_2d]
        finite = torch.stack([torch.isfinite(v.reshape(self.num_cars, -1)).all(dim=1) for v in values]).all(dim=0)
        keep = finite.cpu().numpy()
        as_np = lambda t: t.detach().cpu().double().numpy()
        count = int(keep.sum())
        labels = Labels(
            type=np.array(["Car"] * count, dtype=object),
            truncated=np.full(count, -1.0),
            occluded=np.full(count, -1, dtype=np.int64),
            alpha=as_np(boxes.alpha)[keep],
            bbox=as_np(box_2d)[keep],
            dimensions=as_np(boxes.dims)[keep],
            location=as_np(boxes.location)[keep],
            rotation_y=as_np(boxes.ry)[keep],
            score=as_np(score)[keep],
        )
        cars = []
        for car in range(self.num_cars):
            cars.append(
                {
                    "detection": int(self.keep[car]),
                    "finite": bool(keep[car]),
                    "score_2d": float(self.score_2d[car]),
                    "score_3d": float(score[car]),
                    "location": as_np(boxes.location[car]).tolist(),
                    "dimensions": as_np(boxes.dims[car]).tolist(),
                    "rotation_y": float(boxes.ry[car]),
                    "alpha": float(boxes.alpha[car]),
                    "bbox": as_np(box_2d[car]).tolist(),
                    "variables": {
                        "offset": as_np(self.offset[car]).tolist(),
                        "depth": float(self.depth[car].detach()),
                        "dims": as_np(self.dims[car]).tolist(),
                        "yaw": as_np(self.yaw[car]).tolist(),
                        "shape": as_np(self.shape[car]).tolist(),
                        "texture": as_np(self.texture[car]).tolist(),
                    },
                    "losses": {
                        k: float(getattr(final, k)[car])
                        for k in ("pixel", "box", "mask", "depth", "dimension", "ground", "total")
                    },
                    "confidence": {"protrusion": float(protruding[car]), "mask_loss": float(final.mask[car])},
                    "depth_ratio": float(self.depth_ratio[car]),
                    "hypothesis": config.hypotheses[int(self.chosen[car])] if self.chosen is not None else "h",
                    "road_normal": list(self.road.normal),
                }
            )
        return FrameFit(self.inputs.frame_id, labels, cars, {**self.timings, "total": seconds})


def fit_frame(
    inputs: FrameInputs, decoder: Decoder, config: FitConfig = FitConfig(), device: torch.device | str = "cpu"
) -> FrameFit:
    """Fit every usable detection of a frame; see the module docstring."""
    decoder.eval()
    for parameter in decoder.parameters():
        parameter.requires_grad_(False)
    return FrameFitter(inputs, decoder, config, device).run()
