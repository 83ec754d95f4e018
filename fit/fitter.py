"""``fit_frame``: all cars of one frame fitted together by render-and-compare.

Three parts, in order, then a fourth after the loop:

1. ``fit.observe.observe``: what the frame shows, computed once (a frozen ``Observation``):
   the masks snapped, the usable detections, the size cue's reading, the road under the cars
   and each car's depth-map calibration on it, the observed crops at full and hypothesis scale.
2. ``init_variables``: each car's optimised variables (``Variables``) and their Adam; the
   size cue's reading (``size_cue: none``: none) gives each car's starting length.
3. ``FrameFitter.run``: one flat loop a step: decode every car's latents once; on the steps
   ``scores_hypotheses`` names, render every rotation hypothesis of every car in one renderer
   call without gradients (on the decoder's mesh thinned to every ``hypothesis_mesh_step``-th
   grid line, ``subgrid_mesh``), score them and turn each car to its best; render the winners
   with gradients, compute the loss terms (``fit.objective.losses.TERMS``) and take one Adam step, at the
   rate ``prior.schedule.cosine_decay`` gives (constant, then down over the last
   ``decay_fraction`` of the steps). The cars' variables and random streams are independent, so
   the summed loss gives each car its own gradient.
4. ``fit.cues.heading.apply_heading_cue``: the heading cue turns round the cars whose mask and
   depth say they face the other way (``heading_cue: none`` skips it).

Rendering: each car is rendered straight into its crop (``fit.evidence.crops``); P2's translation column
is applied as a shift of the camera-frame vertices by K^-1 P2[:, 3].

Choices the paper leaves open, fixed here: L_p composites the render over the observed crop
(``losses.pixel_loss``); hypotheses are scored with the same loss weights as the fit (or the
image terms only, ``scorer: image``); the written 2D box is the box of the projected mesh
clipped to the image. ``shape_init_norm`` rescales the initial shape latent: the decoder sees
only the latent's direction and Adam moves every coordinate by about ``learning_rate`` a step
whatever the gradient's scale, so a latent of norm r turns by up to about lr * sqrt(D) / r
radians a step; a start at norm 1 keeps the draw's direction and moves the shape steadily
(docs/method.md has the measurements). ``ground_weight`` adds L_g, which holds each car's
bottom on the road plane that ``depth_calibration: road`` also uses.
"""

from __future__ import annotations

import math
import time
from contextlib import contextmanager
from dataclasses import dataclass

import numpy as np
import torch

from data_tools.kitti import Labels
from prior import render_mesh
from prior.render.camera import perspective
from prior.decoder import Decoder, VertexSubset
from prior.schedule import cosine_decay
from prior.render.mesh_template import cube_template, subgrid_index
from prior.render.rasterize import RasterSettings, face_neighbours

from fit.objective.confidence import confidence, protrusion
from fit.adam import Adam
from fit.config import FitConfig
from fit.evidence.crops import Crops
from fit.cues.heading import apply_heading_cue, cue_net
from fit.observe import Observation, observe
from fit.objective.hull import HullPoints
from fit.objective.hypotheses import choose_turned, heading_margin, hypothesis_angles, ssim_scores
from fit.evidence.inputs import EDGES, FrameInputs
from fit.cues.size import start_dims
from fit.lifter.lift import lift_detections, lifter_net, lifter_record
from fit.lifter.net import Lifted
from fit.objective.losses import PIXEL_TERMS, STUDENT_DOF, TERMS, Comparison, weighted_total
from fit.records import CarFit, FrameFit
from fit.parameters import (
    Boxes3D,
    alpha_to_ry,
    boxes_from_variables,
    normalise_extent,
    place_mesh,
    turned,
    wrap_angle,
)
from fit.objective.scoring_kernels import image_terms

TIMED = ("decoder", "render", "losses", "scoring", "optimiser")
SCORED_BY_IMAGE = ("pixel", "mask", "box")  # scorer: image, the terms that compare the render with the image
# A scoring step whose winner turns a car by no more than this kept its heading (``_settle``):
# the small hypotheses (h+-15) are the fit's own fine steps, a larger turn is the heading moving.
SETTLED_TURN = math.radians(20.0)


@dataclass(frozen=True)
class CarLosses:
    """Per-row (N,) loss terms (``terms``, keyed as ``fit.objective.losses.TERMS``), their weighted sum,
    and the (N, 4) image-pixel boxes of the projected meshes the terms saw."""

    terms: dict
    total: torch.Tensor
    rendered_boxes: torch.Tensor


@dataclass(frozen=True)
class RenderMesh:
    """A mesh of the decoder's surface to render with: faces (F, 3) int64, face_uvs (F, 3, 2),
    face_tiles (F,) of a cube template, neighbours (F, 3) int64 its ``face_neighbours``, and
    vertices, the ``VertexSubset`` of the decoder's vertices it is drawn with (None: the
    decoder's own mesh, all of them); ``vertex_index`` (V',) int64 is that subset's index."""

    vertices: VertexSubset | None
    faces: torch.Tensor
    face_uvs: torch.Tensor
    face_tiles: torch.Tensor
    neighbours: torch.Tensor

    @property
    def vertex_index(self) -> torch.Tensor | None:
        return None if self.vertices is None else self.vertices.index


@dataclass(frozen=True)
class CarRows:
    """The per-car pieces of the observation that a step reads, for R of the frame's N cars
    (all of them, or the cars still stepping, or those whose hypotheses a step scores).

    index: (R,) int64 the cars' positions among the N, ascending.
    crops, hypothesis_crops: their crops at full and at hypothesis scale (``Observation``).
    hull: their L_hull points; None without L_hull.
    open_edges: (R, 4) bool their open box edges (``Observation.open_edges``); None: none open.
    tilt_share: (R,) float32 their unpaid depth tilt; None: every tilt paid.
    """

    index: torch.Tensor
    crops: Crops
    hypothesis_crops: Crops
    hull: HullPoints | None
    open_edges: torch.Tensor | None
    tilt_share: torch.Tensor | None

    @property
    def count(self) -> int:
        return int(self.index.numel())

    def select(self, rows: torch.Tensor) -> "CarRows":
        """The rows ``rows`` ((R',) int64 positions among these R, ascending) of these cars."""
        return CarRows(
            self.index.index_select(0, rows),
            self.crops.select(rows),
            self.hypothesis_crops.select(rows),
            None if self.hull is None else self.hull.select(rows),
            None if self.open_edges is None else self.open_edges.index_select(0, rows),
            None if self.tilt_share is None else self.tilt_share.index_select(0, rows),
        )


def subgrid_mesh(decoder: Decoder, step: int) -> RenderMesh:
    """The decoder's mesh with every ``step``-th grid line (1, or a ``step`` that does not divide
    the decoder's ``grid_size - 1``: the mesh itself, as ``configs/fit.yaml`` documents).

    Hypotheses are scored on crops at ``hypothesis_scale`` of the full size, where the full
    mesh's faces shrink below a pixel: at half size, every 2nd grid line draws the silhouette to
    within about 1 % of its alpha mass with a quarter of the faces, and the renderer's cost at
    such sizes is per face more than per pixel.
    """
    grid = decoder.config.grid_size
    if step == 1 or (grid - 1) % step:
        faces = decoder.faces
        return RenderMesh(None, faces, decoder.face_uvs, decoder.face_tiles, face_neighbours(faces))
    fine = cube_template(grid, decoder.config.texture_size)
    coarse = cube_template((grid - 1) // step + 1, decoder.config.texture_size)
    device = decoder.faces.device
    faces = coarse.faces.to(device)
    return RenderMesh(
        decoder.vertex_subset(subgrid_index(fine, coarse).to(device)),
        faces,
        coarse.face_uvs.to(device),
        coarse.face_tiles.to(device),
        face_neighbours(faces),
    )


def on_mesh(unit: torch.Tensor, mesh: RenderMesh) -> torch.Tensor:
    """(R, V', 3) the verts of ``mesh``'s vertices: the decoder's (R, V, 3) verts picked by its
    ``vertex_index``, or verts already decoded on those vertices alone (V' of them) as they are."""
    index = mesh.vertex_index
    if index is None or unit.shape[1] == index.numel():
        return unit
    return unit.index_select(1, index)


class Timings:
    """Seconds spent in each part of the fit, added up by ``with timings("render"): ...``
    (``TIMED`` always, other parts such as "size_cue" once timed)."""

    def __init__(self) -> None:
        self.seconds = dict.fromkeys(TIMED, 0.0)

    @contextmanager
    def __call__(self, part: str):
        start = time.perf_counter()
        try:
            yield
        finally:
            self.seconds[part] = self.seconds.get(part, 0.0) + time.perf_counter() - start


@dataclass
class Variables:
    """The N cars' optimised variables (leaf tensors, float32) and their optimiser.

    offset: (N, 2) the box's reference point from the detection box centre, in box sizes.
    depth: (N,) standardised depth, z = mean_depth + depth * std_depth.
    dims: (N, 3) standardised h, w, l. yaw: (N, 2) (h_sin, h_cos) of the allocentric angle.
    shape, texture: (N, D) latents (the decoder projects them onto the sphere).
    """

    offset: torch.Tensor
    depth: torch.Tensor
    dims: torch.Tensor
    yaw: torch.Tensor
    shape: torch.Tensor
    texture: torch.Tensor
    optimizer: Adam


def car_generators(frame_id: str, detections: np.ndarray, config: FitConfig) -> list[torch.Generator]:
    """One random stream a car, from (seed, frame id, the car's detection index): a car's draws do
    not depend on which other cars are fitted beside it (the whole frame, or an ``only`` subset),
    and shards and reruns agree. A frame id that is not a number counts as frame 0."""
    frame = int(frame_id) if frame_id.isdigit() else 0
    seeds = [np.random.SeedSequence([config.seed, frame, int(d)]).generate_state(1, np.uint64)[0] for d in detections]
    return [torch.Generator().manual_seed(int(seed)) for seed in seeds]


def init_variables(
    observation: Observation,
    decoder: Decoder,
    config: FitConfig,
    generators: list[torch.Generator],
    sizes: np.ndarray | None = None,
    start: Lifted | None = None,
) -> Variables:
    """Every car's starting variables (each car's draws from its own generator, in a fixed
    order: yaw, shape, texture, then a random shape for ``shapes: random``) and Adam.
    ``sizes``: (N, 3) h, w, l metres to start at (``fit.cues.size.start_dims``), NaN where the
    prior's mean size is the start; None starts every car at the mean. ``start``: the lifter's
    boxes of the N cars (``fit.lifter.lift.lift_detections``), where offset, depth, dims and yaw
    start instead (the yaw at the norm a random start has on average)."""
    count, dim, device = observation.num_cars, decoder.config.latent_size, observation.P.device

    def randn(size: int, std: float = 1.0) -> torch.Tensor:
        if not count:
            return torch.zeros(0, size, device=device)
        return (torch.stack([torch.randn(size, generator=g) for g in generators]) * std).to(device)

    offset = torch.zeros(count, 2, device=device, requires_grad=True)
    depth = torch.zeros(count, device=device)
    if config.depth_init == "median":
        inputs = observation.inputs
        masks = inputs.detections.masks[observation.keep]
        for car in range(count):
            values = inputs.depth[masks[car] & (inputs.depth > 0)]
            if values.size:
                z = float(np.median(values)) / observation.depth_ratio[car] + config.depth_init_offset
                depth[car] = (z - config.mean_depth) / config.std_depth
    depth.requires_grad_(True)
    dims = torch.zeros(count, 3, device=device)
    if sizes is not None:
        standard = (np.asarray(sizes, dtype=np.float64) - np.array(config.mean_dims)) / np.array(config.std_dims)
        dims = torch.as_tensor(np.nan_to_num(standard, nan=0.0), dtype=torch.float32, device=device)
    dims.requires_grad_(True)
    yaw = randn(2, config.yaw_init_std).requires_grad_(True)
    shape = randn(dim, config.latent_init_std)
    if config.shape_init_norm > 0:
        # A multiply, not prior.normalize's divide: the fit is chaotic enough that a one-ulp
        # change of the start moves a car by centimetres.
        shape = shape * (config.shape_init_norm / shape.norm(dim=1, keepdim=True).clamp(min=1e-12))
    shape.requires_grad_(True)
    texture = randn(dim, config.latent_init_std)
    if config.texture_init_norm > 0:  # as for the shape: the same direction, steadier steps
        texture = texture * (config.texture_init_norm / texture.norm(dim=1, keepdim=True).clamp(min=1e-12))
    texture.requires_grad_(True)
    if start is not None:
        offset, depth, lifted, yaw = lifted_variables(start, config, device)
        # The size cue's reading, where it has one (``sizes`` finite), outranks the lifter's:
        # the cue is trained on true sizes across the range, the lifter on the fits' sizes.
        cue = torch.as_tensor(np.isfinite(sizes), device=device) if sizes is not None else None
        dims = lifted if cue is None else torch.where(cue, dims.detach(), lifted.detach()).requires_grad_(True)
    optimised = [offset, depth, dims, yaw, texture]
    if config.shapes == "optimise":
        optimised.append(shape)
    elif config.shapes == "random":
        with torch.no_grad():  # frozen at a random point of the sphere
            shape.copy_(randn(dim))
    optimizer = Adam(optimised, lr=config.learning_rate, betas=tuple(config.betas))
    return Variables(offset, depth, dims, yaw, shape, texture, optimizer)


def lifted_variables(start: Lifted, config: FitConfig, device) -> list[torch.Tensor]:
    """The offset, depth, dims and yaw variables (leaves that need their gradients) of the
    lifter's boxes ``start``; the yaw's norm is the mean norm of a random start,
    ``yaw_init_std`` sqrt(pi / 2), so the angle moves as fast as from a random start."""
    z = start.z.to(device)
    depth = (z - config.mean_depth) / config.std_depth
    dims = (start.boxes.dims.to(device) - z.new_tensor(config.mean_dims)) / z.new_tensor(config.std_dims)
    alpha = start.boxes.alpha.to(device)
    norm = config.yaw_init_std * math.sqrt(math.pi / 2)
    yaw = torch.stack([torch.sin(alpha), torch.cos(alpha)], dim=1) * norm
    return [t.detach().clone().float().requires_grad_(True) for t in (start.offset.to(device), depth, dims, yaw)]


class FrameFitter:
    """One frame's observation and variables; ``run`` is the fit (see the module docstring).

    ``step(index)`` takes one step; ``boxes()`` gives the current boxes. Every attribute exists
    for a frame without usable cars too (N = 0), where ``run`` returns an empty ``FrameFit``.
    """

    def __init__(
        self,
        inputs: FrameInputs,
        decoder: Decoder,
        config: FitConfig,
        device: torch.device | str = "cpu",
        only: list[int] | None = None,
    ):
        """only: fit just these usable detections (by position among them), e.g. one car at a time."""
        self.timings = Timings()
        self.device = torch.device(device)
        self.observation = observe(inputs, config, self.device, only)
        self.timings.seconds.update(self.observation.seconds)  # the preparation's timed parts
        self.decoder, self.config = decoder, config
        self.generators = car_generators(inputs.frame_id, self.observation.keep, config)
        self.settings = RasterSettings(sigma=config.sigma)
        self.chosen = None  # (N,) index into config.hypotheses of each car's last winner
        self.margin = None  # (N,) its heading_margin on that step
        count = self.observation.num_cars
        self.steps_taken = np.zeros(count, dtype=np.int64)  # (N,) the steps each car took
        self.calm = torch.zeros(count, dtype=torch.int64)  # (N,) scoring steps in a row that kept the heading
        self.scored = np.zeros(count, dtype=np.int64)  # (N,) the steps that scored each car's hypotheses
        self.trail = []  # the last stop_window + 1 steps' (N, 7) boxes and (N,) losses (stop_window > 0)
        self.mean_dims = torch.tensor(config.mean_dims, dtype=torch.float32, device=self.device)
        self.std_dims = None
        self.dimension_dof = STUDENT_DOF if config.dimension_prior == "student" else None
        tilt = self.observation.tilt_share
        # (N,) float32 on the device; None where no car's tilt goes unpaid (L_d then skips the sums)
        self.tilt_share = torch.tensor(tilt, dtype=torch.float32, device=self.device) if tilt.any() else None
        if config.dimension_prior in ("gaussian", "student"):
            self.std_dims = torch.tensor(config.std_dims, dtype=torch.float32, device=self.device)
        self.lifted = None  # the lifter's boxes of the cars, where they start (config.lifter)
        # A ranging map (a LiDAR scan) is not what a lifter learns from: its crops of a sparse map
        # are out of its training, and the map itself places each car, so the cars start there.
        net = None if self.observation.ranging else lifter_net(config.lifter, str(self.device))
        if net is not None:
            self.lifted = lift_detections(inputs, self.keep, net, config.border, config.camera_height)
        if config.lifter != "none" and count:
            self.observation.road_choice["start"] = (
                "the depth map (a ranging map: the lifter learns from dense maps)"
                if net is None
                else "the lifter's boxes"
            )
        self.variables = init_variables(
            self.observation,
            decoder,
            config,
            self.generators,
            start_dims(self.sizes, self.num_cars, self.observation.cut.any(axis=1)),
            self.lifted,
        )
        if config.shapes == "cuboid":
            template = cube_template(decoder.config.grid_size).verts.to(self.device)
            self.cuboid = normalise_extent(template.expand(self.num_cars, -1, -1))
        # (N, 4) bool on the device, once (L_b reads it every step); None where no edge is open
        edges = self.observation.open_edges
        self.open_edges = torch.as_tensor(edges, device=self.device) if edges.any() else None
        self.every_car = None  # CarRows of all N cars; self.stepping: those still stepping
        if count:
            self.every_car = CarRows(
                torch.arange(count, device=self.device),
                self.crops,
                self.hypothesis_crops,
                self.observation.hull,
                self.open_edges,
                self.tilt_share,
            )
        self.stepping = self.every_car
        self.mesh = subgrid_mesh(decoder, 1)
        self.scoring_mesh = subgrid_mesh(decoder, config.hypothesis_mesh_step)

    # The observation's and the variables' fields, read through the fitter. ``inputs`` is the
    # frame as the fit reads it (masks snapped); ``sizes`` the size cue's reading (or None).
    inputs = property(lambda self: self.observation.inputs)
    mask_offsets = property(lambda self: self.observation.mask_offsets)
    sizes = property(lambda self: self.observation.sizes)
    num_cars = property(lambda self: self.observation.num_cars)
    keep = property(lambda self: self.observation.keep)
    crops = property(lambda self: self.observation.crops)
    hypothesis_crops = property(lambda self: self.observation.hypothesis_crops)
    depth_ratio = property(lambda self: self.observation.depth_ratio)
    road = property(lambda self: self.observation.road)
    road_choice = property(lambda self: self.observation.road_choice)
    P = property(lambda self: self.observation.P)
    shape = property(lambda self: self.variables.shape)
    texture = property(lambda self: self.variables.texture)
    yaw = property(lambda self: self.variables.yaw)

    @property
    def compiled_scoring(self) -> bool:
        """Whether hypotheses are scored by ``fit.objective.scoring_kernels`` (the CPU with the renderer's
        compiled selection, ``RasterSettings.selection``; the loss or image scorer) rather than
        through ``render_mesh``."""
        return (
            self.settings.selection != "torch" and self.device.type == "cpu" and self.config.scorer in ("loss", "image")
        )

    def _take(self, t: torch.Tensor, rows: CarRows | None) -> torch.Tensor:
        """The rows of the (N, ...) tensor ``t`` that ``rows`` names (all: ``t`` itself)."""
        return t if rows is None or rows.count == self.num_cars else t.index_select(0, rows.index)

    def boxes(self, rows: CarRows | None = None) -> Boxes3D:
        """The current boxes of the cars ``rows`` (default: all N)."""
        v = self.variables
        if not self.num_cars:
            boxes = torch.zeros(0, 4, device=self.device)
        else:
            boxes = (self.every_car if rows is None else rows).crops.boxes
        take = lambda t: self._take(t, rows)  # noqa: E731
        return boxes_from_variables(
            take(v.offset), take(v.depth), take(v.dims), take(v.yaw), boxes, self.P, self.config.priors
        )

    def _decode(self, rows: CarRows | None = None, mesh: RenderMesh | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """(R, V, 3) unit-extent canonical verts and (R, 6, T, T, 3) textures of the cars ``rows``
        (default: all N). With ``mesh`` (a subgrid, ``subgrid_mesh``) the verts are only its V'
        vertices, decoded on their own (``Decoder.decode_shape``'s ``vertices``) and scaled to
        unit extent by their own box, which the subgrid's outer grid lines span."""
        with self.timings("decoder"):
            texture = self._take(self.variables.texture, rows)
            if self.config.shapes == "cuboid":
                return self.cuboid[: texture.shape[0]], self.decoder.decode_texture(texture)
            shape = self._take(self.variables.shape, rows)
            verts = self.decoder.decode_shape(shape, None if mesh is None else mesh.vertices)
            return normalise_extent(verts), self.decoder.decode_texture(texture)

    def _image_boxes(self, verts: torch.Tensor) -> torch.Tensor:
        """(B, 4) x1 y1 x2 y2 image pixels of the projected meshes ``verts (B, V, 3)`` (camera
        frame), clipped to the image as a detector's boxes are: L_b then charges only the edges
        that lie inside the image, and a car the image cuts is not pulled into view."""
        projected = perspective(verts, self.P, min_depth=1e-6)
        height, width = self.inputs.image.shape[:2]
        low = projected.amin(dim=1).clamp(min=0)
        high = torch.minimum(projected.amax(dim=1), projected.new_tensor([width - 1.0, height - 1.0]))
        return torch.cat([low, high], dim=1)

    @staticmethod
    def _charged_boxes(rendered: torch.Tensor, detected: torch.Tensor, cars: CarRows, rows: int) -> torch.Tensor:
        """The (R * rows, 4) projected boxes L_b compares with the detections of ``cars``: on each
        car's open edges (``Observation.open_edges``: cut by the image, or ended by something in
        front) a render reaching beyond the detection's edge is cut back to it, so that only
        falling short of it costs."""
        if cars.open_edges is None:
            return rendered
        open_ = cars.open_edges.repeat_interleave(rows, dim=0) if rows > 1 else cars.open_edges
        low = torch.where(open_[:, :2], torch.maximum(rendered[:, :2], detected[:, :2]), rendered[:, :2])
        high = torch.where(open_[:, 2:], torch.minimum(rendered[:, 2:], detected[:, 2:]), rendered[:, 2:])
        return torch.cat([low, high], dim=1)

    def _render_and_losses(
        self,
        unit: torch.Tensor,
        textures: torch.Tensor,
        boxes: Boxes3D,
        ry: torch.Tensor,
        per_car: int,
        cars: CarRows,
        hypothesis_scale: bool = False,
        mesh: RenderMesh | None = None,
        depth_loss: str | None = None,
    ) -> tuple[CarLosses, object]:
        """Render ``per_car`` poses of each of the cars ``cars`` (rows car-major) into their crops
        (``hypothesis_scale``: the hypothesis crops) with ``mesh`` (default: the decoder's own)
        and compute every loss term."""
        crops = cars.hypothesis_crops if hypothesis_scale else cars.crops
        mesh = self.mesh if mesh is None else mesh
        unit = on_mesh(unit, mesh)
        expand = (lambda t: t.repeat_interleave(per_car, dim=0)) if per_car > 1 else (lambda t: t)
        with self.timings("render"):
            verts = place_mesh(expand(unit), expand(boxes.location), expand(boxes.dims), ry)
            texture_index = torch.arange(cars.count, device=self.device).repeat_interleave(per_car)
            rendered = render_mesh(
                verts + self.observation.shift,
                mesh.faces,
                expand(crops.K),
                crops.size,
                textures=textures,
                face_uvs=mesh.face_uvs,
                face_tiles=mesh.face_tiles,
                texture_index=texture_index,
                settings=self.settings,
            )
        with self.timings("losses"):
            rendered_boxes = self._image_boxes(verts)
            comparison = Comparison(
                rgb=rendered.rgb,
                alpha=rendered.alpha,
                depth=rendered.depth,
                rendered_boxes=self._charged_boxes(rendered_boxes, expand(crops.boxes), cars, per_car),
                observed_rgb=expand(crops.rgb),
                foreground=expand(crops.foreground),
                observed_depth=expand(crops.depth),
                detected_boxes=expand(crops.boxes),
                location=expand(boxes.location),
                dims=expand(boxes.dims),
                box_margin=self.config.box_margin,
                mean_dims=self.mean_dims,
                std_dims=self.std_dims,
                camera_height=self.config.camera_height,
                road_normal=self.observation.road_normal,
                depth_loss=self.config.depth_loss if depth_loss is None else depth_loss,
                dimension_dof=self.dimension_dof,
                # The fit's own L_d only: the hypotheses' scores (fit.objective.scoring_kernels and this
                # path's reference of it) count every tilt.
                tilt_share=expand(cars.tilt_share) if depth_loss is None and cars.tilt_share is not None else None,
                ry=ry,
                hull=None if cars.hull is None else cars.hull.expand(per_car),
                hull_cap=self.config.hull_cap,
            )
            terms = {name: term(comparison) for name, term in TERMS.items()}
            total = weighted_total(terms, self.config)
        return CarLosses(terms, total, rendered_boxes), rendered

    def _to_score(self, cars: CarRows, index: int) -> torch.Tensor:
        """(R',) int64 positions among ``cars`` whose hypotheses step ``index`` scores: every car,
        but with ``hypothesis_settle`` > 0 a settled car (its last ``hypothesis_settle`` scoring
        steps in a row kept its heading, ``_settle``) only every ``hypothesis_settled_every``-th
        step, as a check."""
        rows = torch.arange(cars.count, device=self.device)
        settle = self.config.hypothesis_settle
        if settle == 0 or index % self.config.hypothesis_settled_every == 0:
            return rows
        return rows[(self.calm.index_select(0, cars.index.cpu()) < settle).to(self.device)]

    @torch.no_grad()
    def _choose_hypotheses(
        self, unit: torch.Tensor, textures: torch.Tensor, boxes: Boxes3D, cars: CarRows, index: int = 0
    ) -> None:
        """Score the rotation hypotheses of the cars ``cars`` (whose ``unit`` verts, ``textures`` and
        ``boxes`` these are, row for row) that ``_to_score`` names, and turn each to its best."""
        names = self.config.hypotheses
        if len(names) == 1:
            return
        if self.chosen is None:
            self.chosen = torch.zeros(self.num_cars, dtype=torch.int64, device=self.device)
            self.margin = torch.full((self.num_cars,), math.inf, device=self.device)
        rows = self._to_score(cars, index)
        if not rows.numel():
            return
        if rows.numel() < cars.count:
            cars = cars.select(rows)
            unit, textures = unit.index_select(0, rows), textures.index_select(0, rows)
            boxes = Boxes3D(*(t.index_select(0, rows) for t in (boxes.location, boxes.dims, boxes.ry, boxes.alpha)))
        count, alpha = len(names), boxes.alpha.detach()
        angles = hypothesis_angles(alpha, names, self.random_draws(cars.index))  # (R', count)
        location = boxes.location.detach().repeat_interleave(count, dim=0)
        ry = alpha_to_ry(angles.reshape(-1), location)
        posed = Boxes3D(boxes.location.detach(), boxes.dims.detach(), ry, angles.reshape(-1))
        score = self._compiled_scores if self.compiled_scoring else self._reference_scores
        scores, turn_scores = score(unit.detach(), textures.detach(), posed, count, cars)
        scores = scores.reshape(cars.count, count)
        if turn_scores is None:
            best = scores.argmin(dim=1)
            margin = heading_margin(scores, angles, best)
        else:
            best, margin = choose_turned(scores, turn_scores.reshape(scores.shape), angles, alpha)
        self.chosen[cars.index], self.margin[cars.index] = best, margin
        chosen = angles[torch.arange(cars.count, device=self.device), best]
        self._settle(cars.index, wrap_angle(chosen - alpha).abs(), margin)
        self.set_alpha(chosen, cars.index)

    def _settle(self, index: torch.Tensor, turn: torch.Tensor, margin: torch.Tensor) -> None:
        """Count, for the cars ``index`` just scored, the scoring steps in a row that kept the
        heading: the winner within ``SETTLED_TURN`` of the angle before (``turn``, radians) with a
        front / back ``margin`` of at least ``hypothesis_settle_margin``; any other outcome
        starts the count again (the car is open)."""
        cpu = index.cpu()
        self.scored[cpu.numpy()] += 1
        kept = ((turn <= SETTLED_TURN) & (margin >= self.config.hypothesis_settle_margin)).cpu()
        self.calm[cpu] = torch.where(kept, self.calm[cpu] + 1, torch.zeros_like(self.calm[cpu]))

    def _turn_scores(self, terms: dict[str, torch.Tensor]) -> torch.Tensor | None:
        """The scores that choose a car's side (``turn_scorer``): None where the scores do."""
        return weighted_total(terms, self.config, SCORED_BY_IMAGE) if self.config.turn_scorer == "image" else None

    def _reference_scores(
        self, unit: torch.Tensor, textures: torch.Tensor, posed: Boxes3D, count: int, cars: CarRows
    ) -> tuple[torch.Tensor, torch.Tensor | None]:
        """(R * count,) scores of the posed hypotheses of ``cars`` (rows car-major), through
        ``render_mesh``, and the scores that choose their side (``_turn_scores``)."""
        crops = cars.hypothesis_crops
        losses, rendered = self._render_and_losses(
            unit, textures, posed, posed.ry, count, cars, True, self.scoring_mesh, self.config.hypothesis_depth_loss
        )
        with self.timings("scoring"):
            config = self.config
            if config.scorer == "ssim":
                observed, foreground = (
                    crops.rgb.repeat_interleave(count, 0),
                    crops.foreground.repeat_interleave(count, 0),
                )
                return ssim_scores(rendered.rgb, observed, foreground), None
            if config.scorer == "image":  # only the terms that compare the render with the image
                return weighted_total(losses.terms, config, SCORED_BY_IMAGE), None
            return losses.total, self._turn_scores(losses.terms)

    def _compiled_scores(
        self, unit: torch.Tensor, textures: torch.Tensor, posed: Boxes3D, count: int, cars: CarRows
    ) -> tuple[torch.Tensor, torch.Tensor | None]:
        """The same scores as ``_reference_scores`` (scorer loss or image), the image terms from
        ``fit.objective.scoring_kernels`` in one compiled call instead of a differentiable render."""
        crops, mesh, config = cars.hypothesis_crops, self.scoring_mesh, self.config
        unit = on_mesh(unit, mesh)
        expand = lambda t: t.repeat_interleave(count, dim=0)  # noqa: E731
        with self.timings("render"):
            verts = place_mesh(expand(unit), expand(posed.location), expand(posed.dims), posed.ry)
            terms = image_terms(
                verts + self.observation.shift,
                expand(crops.K),
                mesh.faces,
                mesh.neighbours,
                mesh.face_uvs,
                mesh.face_tiles,
                textures,
                torch.arange(cars.count).repeat_interleave(count),
                crops.rgb,
                crops.foreground,
                crops.depth,
                self.settings.near,
                self.settings.sigma,
                self.settings.radius,
                config.hypothesis_depth_loss,
            )
        with self.timings("losses"):
            hull = cars.hull
            comparison = Comparison(
                rgb=None,
                alpha=None,
                depth=None,
                rendered_boxes=self._charged_boxes(self._image_boxes(verts), expand(crops.boxes), cars, count),
                observed_rgb=None,
                foreground=None,
                observed_depth=None,
                detected_boxes=expand(crops.boxes),
                location=expand(posed.location),
                dims=expand(posed.dims),
                box_margin=config.box_margin,
                mean_dims=self.mean_dims,
                std_dims=self.std_dims,
                camera_height=config.camera_height,
                road_normal=self.observation.road_normal,
                dimension_dof=self.dimension_dof,
                ry=posed.ry,
                hull=None if hull is None else hull.expand(count),
                hull_cap=config.hull_cap,
            )
            # The terms the kernel does not compute, from the one registry (the image scorer
            # needs the box term alone).
            names = ["box"] if config.scorer == "image" else [n for n in TERMS if n not in PIXEL_TERMS]
            terms.update({name: TERMS[name](comparison) for name in names})
            if config.scorer == "image":
                return weighted_total(terms, config, SCORED_BY_IMAGE), None
            return weighted_total(terms, config), self._turn_scores(terms)

    def random_draws(self, index: torch.Tensor | None = None) -> torch.Tensor:
        """(R,) float32 uniform [0, 1) draws, one from the generator of each car ``index``
        ((R,) int64; default: all N)."""
        generators = self.generators if index is None else [self.generators[int(k)] for k in index]
        return torch.stack([torch.rand((), generator=g) for g in generators]).to(self.device)

    @torch.no_grad()
    def set_alpha(self, alpha: torch.Tensor, index: torch.Tensor | None = None) -> None:
        """Turn the cars ``index`` ((R,) int64; default: all N) to the allocentric angles
        ``alpha (R,)``, keeping the norm of each (h_sin, h_cos) pair (so Adam's step size in the
        angle is unchanged)."""
        yaw = self.variables.yaw
        rows = yaw if index is None else yaw.index_select(0, index)
        radius = rows.norm(dim=1).clamp(min=1e-6)
        new = torch.stack([torch.sin(alpha), torch.cos(alpha)], dim=1) * radius[:, None]
        if index is None:
            yaw.copy_(new)
        else:
            yaw.index_copy_(0, index, new)

    def scores_hypotheses(self, step: int) -> bool:
        """Whether step ``step`` (0-based) tries the rotation hypotheses: every step of the first
        ``hypothesis_warmup``, then every ``hypothesis_every``-th (0: never)."""
        every = self.config.hypothesis_every
        return step < self.config.hypothesis_warmup or (every > 0 and step % every == 0)

    def step(self, index: int = 0) -> CarLosses:
        """One step of the fit (the loop body of ``run``) for the cars still stepping
        (``stepping``); returns their winners' losses, a row each."""
        cars = self.stepping
        if cars is None or not cars.count:
            empty = torch.zeros(0, device=self.device)
            return CarLosses({name: empty for name in TERMS}, empty, torch.zeros(0, 4, device=self.device))
        coarse = index < self.config.coarse_steps
        mesh = self.scoring_mesh if coarse else None
        unit, textures = self._decode(cars, mesh)
        boxes = self.boxes(cars)
        if self.scores_hypotheses(index):
            self._choose_hypotheses(unit, textures, boxes, cars, index)
            boxes = turned(boxes, self._take(self.variables.yaw, cars))  # location and dims do not depend on the angle
        losses, _ = self._render_and_losses(unit, textures, boxes, boxes.ry, 1, cars, coarse, mesh)
        with self.timings("optimiser"):
            optimizer = self.variables.optimizer
            optimizer.zero_grad()
            losses.total.sum().backward()
            config = self.config
            decay = round(config.decay_fraction * config.steps)
            rate = cosine_decay(index, config.steps, decay, config.learning_rate, config.final_learning_rate)
            if cars.count == self.num_cars:
                optimizer.step(rate)
            else:  # a stopped car's rows have no gradient, but Adam's momentum would still move them
                stopped = torch.from_numpy(np.setdiff1d(np.arange(self.num_cars), cars.index.cpu().numpy()))
                stopped = stopped.to(self.device)
                kept = [p.detach().index_select(0, stopped) for p in optimizer.params]
                optimizer.step(rate)
                with torch.no_grad():
                    for p, values in zip(optimizer.params, kept):
                        p.index_copy_(0, stopped, values)
        self.steps_taken[cars.index.cpu().numpy()] += 1
        if config.stop_window > 0:
            self._stop_settled(boxes, losses.total.detach(), cars)
        return losses

    def _stop_settled(self, boxes: Boxes3D, total: torch.Tensor, cars: CarRows) -> None:
        """Drop from ``stepping`` the cars whose box (the one this step's loss saw) and loss have
        stayed, over the last ``stop_window`` steps, within ``stop_move`` metres (centre and
        each dimension), ``stop_turn`` degrees and ``stop_loss`` of the loss (relative) of where
        they are now; their variables then stay as they are."""
        config = self.config
        state = torch.full((self.num_cars, 8), math.nan, device=self.device)
        values = torch.cat([boxes.location, boxes.dims, boxes.ry[:, None], total[:, None]], dim=1).detach()
        state.index_copy_(0, cars.index, values)
        self.trail = (self.trail + [state])[-(config.stop_window + 1) :]
        if len(self.trail) <= config.stop_window:
            return
        past, now = torch.stack(self.trail[:-1]), self.trail[-1]  # (W, N, 8), (N, 8)
        moved = (past[..., :6] - now[:, :6]).abs().amax(dim=2).amax(dim=0)  # nan where a step missed the car
        turned_by = wrap_angle(past[..., 6] - now[:, 6]).abs().amax(dim=0)
        change = ((past[..., 7] - now[:, 7]).abs() / now[:, 7].abs().clamp(min=1e-6)).amax(dim=0)
        still = (
            (moved <= config.stop_move) & (turned_by <= math.radians(config.stop_turn)) & (change <= config.stop_loss)
        )
        still = still.index_select(0, cars.index)
        if still.any():
            self.stepping = cars.select(torch.nonzero(~still).flatten())

    def run(self) -> FrameFit:
        started = time.perf_counter()
        if not self.num_cars:
            timings = {"total": time.perf_counter() - started}
            return FrameFit(self.inputs.frame_id, Labels(), [], timings, self.road_choice)
        for index in range(self.config.steps):
            if not self.stepping.count:
                break
            self.step(index)
        with torch.no_grad():
            unit, textures = self._decode()
            boxes = self.boxes()
            final, _ = self._render_and_losses(unit, textures, boxes, boxes.ry, 1, self.every_car)
        return self._result(boxes, final, time.perf_counter() - started)

    def _result(self, boxes: Boxes3D, final: CarLosses, seconds: float) -> FrameFit:
        config, observation, v = self.config, self.observation, self.variables
        protruding = protrusion(final.rendered_boxes, self.crops.boxes)
        score = confidence(
            observation.score_2d,
            final.terms["mask"],
            protruding,
            config.confidence,
            config.confidence_mask,
            config.confidence_protrusion,
        )
        box_2d = final.rendered_boxes  # clipped to the image (_image_boxes)
        values = [boxes.location, boxes.dims, boxes.ry, boxes.alpha, score, box_2d]
        finite = torch.stack([torch.isfinite(t.reshape(self.num_cars, -1)).all(dim=1) for t in values]).all(dim=0)
        keep = finite.cpu().numpy()

        def as_np(t: torch.Tensor) -> np.ndarray:
            return t.detach().cpu().double().numpy()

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
            variables = {
                "offset": as_np(v.offset[car]).tolist(),
                "depth": float(v.depth[car].detach()),
                "dims": as_np(v.dims[car]).tolist(),
                "yaw": as_np(v.yaw[car]).tolist(),
                "shape": as_np(v.shape[car]).tolist(),
                "texture": as_np(v.texture[car]).tolist(),
            }
            losses = {name: float(value[car]) for name, value in final.terms.items()}
            cars.append(
                CarFit(
                    detection=int(observation.keep[car]),
                    finite=bool(keep[car]),
                    score_2d=float(observation.score_2d[car]),
                    score_3d=float(score[car]),
                    location=tuple(as_np(boxes.location[car]).tolist()),
                    dimensions=tuple(as_np(boxes.dims[car]).tolist()),
                    rotation_y=float(boxes.ry[car]),
                    alpha=float(boxes.alpha[car]),
                    bbox=tuple(as_np(box_2d[car]).tolist()),
                    variables=variables,
                    losses={**losses, "total": float(final.total[car])},
                    confidence={"protrusion": float(protruding[car]), "mask_loss": float(final.terms["mask"][car])},
                    depth_ratio=float(observation.depth_ratio[car]),
                    depth_tilt_share=float(observation.tilt_share[car]),
                    hull_trust=None if observation.hull is None else float(observation.hull.trust[car]),
                    hull_slack=None if observation.hull is None else float(observation.hull.slack[car]),
                    mask_offset_px=int(self.mask_offsets[observation.keep[car]]),
                    hypothesis=config.hypotheses[int(self.chosen[car])] if self.chosen is not None else "h",
                    heading_margin=float(self.margin[car]) if self.margin is not None else None,
                    road_normal=tuple(observation.road.normal),
                    size_cue=None if self.sizes is None else tuple(as_np(self.sizes.dims[car]).tolist()),
                    size_cue_sigma=None if self.sizes is None else tuple(as_np(self.sizes.sigma[car]).tolist()),
                    truncated=bool(observation.cut[car].any()),
                    cut_edges=tuple(edge for edge, cut in zip(EDGES, observation.cut[car]) if cut),
                    lifter=None if self.lifted is None else lifter_record(self.lifted, car),
                    steps=int(self.steps_taken[car]),
                    hypotheses_scored=int(self.scored[car]),
                )
            )
        timings = {**self.timings.seconds, "total": seconds}
        return FrameFit(self.inputs.frame_id, labels, cars, timings, self.road_choice)


def warm_up(device: torch.device | str = "cpu") -> float:
    """Pay a process's one-time costs before its first frame, so that frame times are frame
    times: the renderer's selection kernels and the hypothesis scoring kernel are loaded from
    numba's cache (compiled, the first time after an install). Returns the seconds spent."""
    start = time.perf_counter()
    cube = cube_template(2, 2)
    verts = (cube.verts.to(device) + torch.tensor([0.0, 0.0, 4.0], device=device))[None]
    K = torch.tensor([[[20.0, 0, 7.5], [0, 20.0, 7.5], [0, 0, 1]]], device=device)
    render_mesh(verts, cube.faces.to(device), K, (16, 16), vertex_colors=torch.ones_like(verts))
    if torch.device(device).type == "cpu":
        crop = torch.zeros(1, 16, 16)
        image_terms(
            verts,
            K,
            cube.faces,
            face_neighbours(cube.faces),
            cube.face_uvs,
            cube.face_tiles,
            torch.zeros(1, 6, 2, 2, 3),
            torch.zeros(1, dtype=torch.long),
            torch.zeros(1, 16, 16, 3),
            crop,
            crop,
        )
    return time.perf_counter() - start


def fit_frame(
    inputs: FrameInputs, decoder: Decoder, config: FitConfig = FitConfig(), device: torch.device | str = "cpu"
) -> FrameFit:
    """Fit every usable detection of a frame (see the module docstring).

    inputs: the frame (image, calibration, detections, metric depth map); decoder: the prior's
    decoder, on ``device`` (its parameters are frozen here); config: the fit's settings.
    Returns a ``FrameFit`` whose labels hold one scored box a usable detection (cars whose fit
    is not finite are left out of the labels and marked ``finite: false`` in ``cars``). The
    heading cue (``config.heading_cue``, ``fit.cues.heading``) then turns round the cars it
    finds facing the other way.

    Example:
        >>> import numpy as np, torch
        >>> from data_tools.kitti import Calibration
        >>> from fit.evidence.inputs import Detections
        >>> from prior.decoder import Decoder, DecoderConfig
        >>> decoder = Decoder(DecoderConfig(texture_size=8, texture_widths=(4, 4), shape_widths=(16,), grid_size=5))
        >>> P2 = np.array([[700.0, 0, 320, 0], [0, 700, 120, 0], [0, 0, 1, 0]])
        >>> calib = Calibration(P0=P2, P1=P2, P2=P2, P3=P2, R0_rect=np.eye(3), Tr_velo_to_cam=P2)
        >>> masks = np.zeros((1, 240, 640), bool); masks[0, 110:150, 280:360] = True
        >>> detections = Detections(masks, np.array([[279.5, 109.5, 359.5, 149.5]]), np.array([0.9]))
        >>> depth = np.where(masks[0], 15.0, 0.0).astype(np.float32)
        >>> image = np.full((240, 640, 3), 0.5, np.float32)
        >>> fit = fit_frame(FrameInputs("000001", image, calib, detections, depth), decoder, FitConfig(steps=2))
        >>> len(fit.labels), sorted(fit.cars[0].losses)
        (1, ['box', 'depth', 'dimension', 'ground', 'hull', 'mask', 'pixel', 'total'])
    """
    decoder.eval()
    for parameter in decoder.parameters():
        parameter.requires_grad_(False)
    fitter = FrameFitter(inputs, decoder, config, device)
    fit = fitter.run()
    net = cue_net(config.heading_cue, str(device))
    if net is None:
        return fit
    return apply_heading_cue(fit, fitter.inputs, net, config.heading_cue_threshold, config.heading_cue_margin_weight)
