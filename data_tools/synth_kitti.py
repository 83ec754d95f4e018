"""Synthetic KITTI frames with exact ground truth, rendered offscreen (pyrender on OSMesa).

A frame is a road (textured asphalt, lane marks) with kerbs, sidewalks and box buildings
under a gradient sky, seen from a KITTI-like camera 1.65 m above the road; cars from any
ShapeNet-layout folder (procedural ones by default) stand in parked rows and in traffic lanes
5 to 60 m away, a few at any yaw. Labels are computed from what is rendered:

- the 2D box is the outer edge of the car's visible pixels (pixel centres at integers, so
  ``[x_min - 0.5, y_min - 0.5, x_max + 0.5, y_max + 0.5]``);
- truncation is the fraction of the car's full silhouette (rendered alone on a canvas that
  extends past the image) outside the image;
- occlusion: visible / unoccluded in-image pixels >= 0.95 -> 0 (fully visible), >= 0.5 -> 1, else 2;
- location is the bottom centre of the mesh's box, dimensions its h w l, ``ry`` its yaw,
  ``alpha = ry - atan2(x, z)``; procedural vans are labelled ``Van``;
- cars beyond 60 m, and cars with fewer than 25 visible pixels, become DontCare regions.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import trimesh

from .config_file import check_keys, require_number
from .kitti import Calibration, Labels
from .noise import NoiseConfig, noisy_depth, noisy_mask
from .offscreen import CV_TO_GL, OffscreenRenderer, intrinsics_camera, pyrender, pyrender_mesh
from .shapenet import CarModel

IMAGE_SIZE = (375, 1242)
# Labels live in the rectified camera-0 frame; image_2 is seen from camera 2, whose centre is
# at -K^-1 P2[:, 3] in that frame (about 6 cm to the left).
CAMERA_HEIGHT = 1.65
# A model without a body type (Gazebo, ShapeNet) is labelled Van, not Car, when it is taller or
# longer than this (metres): KITTI's cars stand 1.53 +- 0.14 m tall and 3.88 +- 0.43 m long, and
# its annotators put vans, ambulances and box trucks in other classes, which the Car benchmark
# neither counts nor penalises.
VAN_HEIGHT = 2.4
VAN_LENGTH = 6.5

# A KITTI calibration (drive 2011_09_26): cameras 0-3 share K; P2 carries camera 2's
# 6 cm offset from camera 0, which must be honoured when projecting.
_K = np.array([[721.5377, 0.0, 609.5593], [0.0, 721.5377, 172.854], [0.0, 0.0, 1.0]])
CALIBRATION = Calibration(
    P0=np.concatenate([_K, np.zeros((3, 1))], 1),
    P1=np.concatenate([_K, np.array([[-387.5744], [0.0], [0.0]])], 1),
    P2=np.concatenate([_K, np.array([[44.85728], [0.2163791], [0.002745884]])], 1),
    P3=np.concatenate([_K, np.array([[-337.2877], [2.369057], [0.004915215]])], 1),
    R0_rect=np.array(
        [
            [0.9999239, 0.00983776, -0.007445048],
            [-0.009869795, 0.9999421, -0.004278459],
            [0.007402527, 0.004351614, 0.9999631],
        ]
    ),
    Tr_velo_to_cam=np.array(
        [
            [0.007533745, -0.9999714, -0.000616602, -0.004069766],
            [0.01480249, 0.0007280733, -0.9998902, -0.07631618],
            [0.9998621, 0.00752379, 0.01480755, -0.2717806],
        ]
    ),
)


@dataclass(frozen=True)
class SceneConfig:
    """What a frame contains. Distances in metres, probabilities per car or per frame."""

    cars_per_frame: float = 7.0
    min_distance: float = 5.0
    max_distance: float = 60.0
    parked_fraction: float = 0.5
    random_yaw_fraction: float = 0.1
    far_cars: float = 1.0  # mean number of cars beyond max_distance (DontCare)
    lanes_per_side: tuple = (1, 2)
    buildings: bool = True
    # Each placed car's length times a factor drawn log-uniformly in [low, high]: cars longer and
    # shorter than their models, so that a net trained on the frames (train-size) reads a length
    # from the pixels instead of recalling the models' few; [1, 1] (the default) draws nothing.
    length_scale: tuple = (1.0, 1.0)

    def __post_init__(self) -> None:
        require_number(self.cars_per_frame, "scene.cars_per_frame", 0, 100)
        require_number(self.min_distance, "scene.min_distance", 1)
        require_number(self.max_distance, "scene.max_distance", 1)
        if self.min_distance >= self.max_distance:
            raise ValueError(
                f"scene.min_distance ({self.min_distance}) must be below scene.max_distance ({self.max_distance})"
            )
        require_number(self.parked_fraction, "scene.parked_fraction", 0, 1)
        require_number(self.random_yaw_fraction, "scene.random_yaw_fraction", 0, 1)
        require_number(self.far_cars, "scene.far_cars", 0, 100)
        lanes = self.lanes_per_side
        if (
            len(lanes) != 2
            or not all(isinstance(v, int) and not isinstance(v, bool) and v >= 1 for v in lanes)
            or lanes[0] > lanes[1]
        ):
            raise ValueError(f"scene.lanes_per_side must be [low, high] ints >= 1, got {list(lanes)}")
        if not isinstance(self.buildings, bool):
            raise ValueError(f"scene.buildings must be true or false, got {self.buildings!r}")
        scale = self.length_scale
        if (
            len(scale) != 2
            or not all(isinstance(v, (int, float)) and not isinstance(v, bool) and 0.5 <= v <= 2 for v in scale)
            or scale[0] > scale[1]
        ):
            raise ValueError(f"scene.length_scale must be [low, high] with 0.5 <= low <= high <= 2, got {list(scale)}")


def label_kind(body_type: str | None, dimensions_hwl) -> str:
    """The KITTI class of a placed model: ``body_type`` as the car generator writes it
    (``"van"`` or a car body), or, without one, by its metric size (None: unknown, a Car).

    >>> label_kind("van", None), label_kind("sedan", None)
    ('Van', 'Car')
    >>> label_kind(None, (2.9, 3.0, 7.5)), label_kind(None, (1.6, 2.1, 4.0)), label_kind(None, None)
    ('Van', 'Car', 'Car')
    """
    if body_type is not None:
        return "Van" if body_type == "van" else "Car"
    if dimensions_hwl is not None and (dimensions_hwl[0] > VAN_HEIGHT or dimensions_hwl[2] > VAN_LENGTH):
        return "Van"
    return "Car"


def _camera2_pose() -> np.ndarray:
    """pyrender pose of camera 2 in the GL world (= camera-0 frame with y and z flipped)."""
    centre = -np.linalg.solve(_K, CALIBRATION.P2[:, 3])
    pose = np.eye(4)
    pose[:3, 3] = centre * np.array([1.0, -1.0, -1.0])
    return pose


def scene_from_dict(values: dict | None) -> SceneConfig:
    values = check_keys(values or {}, SceneConfig, "scene")
    for key in ("lanes_per_side", "length_scale"):
        if key in values:
            pair = values[key]
            if not isinstance(pair, (list, tuple)):
                raise ValueError(f"scene.{key} must be [low, high], got {pair!r}")
            values = {**values, key: tuple(pair)}
    return SceneConfig(**values)


@dataclass(frozen=True)
class Frame:
    """image (H, W, 3) uint8; depth_gt / depth (H, W) float32 metres (0 invalid); labels;
    detections: masks (N, H, W) bool, boxes (N, 4) x1 y1 x2 y2, scores (N,); instance map;
    label_models: the car model id of each label row, in the labels' order (None: DontCare)."""

    image: np.ndarray
    depth_gt: np.ndarray
    depth: np.ndarray
    labels: Labels
    masks: np.ndarray
    boxes: np.ndarray
    scores: np.ndarray
    instances: np.ndarray
    label_models: tuple


def _textured_quad(corners: np.ndarray, image: np.ndarray, repeat: tuple[float, float]) -> trimesh.Trimesh:
    from PIL import Image

    uv = np.array([[0, 0], [repeat[0], 0], [repeat[0], repeat[1]], [0, repeat[1]]], dtype=float)
    mesh = trimesh.Trimesh(corners, [[0, 1, 2], [0, 2, 3]], process=False)  # facing up (-y) at the camera
    mesh.visual = trimesh.visual.TextureVisuals(uv=uv, image=Image.fromarray(image))
    return mesh


def _asphalt(rng: np.random.Generator) -> np.ndarray:
    base = rng.uniform(70, 100)
    noise = rng.normal(0, 9, (128, 128))
    image = np.clip(base + noise, 0, 255)[..., None].repeat(3, 2)
    return image.astype(np.uint8)


def _box(extents, centre, colour) -> trimesh.Trimesh:
    mesh = trimesh.creation.box(extents=extents)
    mesh.apply_translation(centre)
    mesh.visual = trimesh.visual.ColorVisuals(
        mesh, face_colors=np.tile(np.append(colour, 255).astype(np.uint8), (len(mesh.faces), 1))
    )
    return mesh


def _static_scene(rng: np.random.Generator, config: SceneConfig, road_half: float) -> list[trimesh.Trimesh]:
    """Road, marks, sidewalks, buildings; camera frame (x right, y down, z forward), metres."""
    y = CAMERA_HEIGHT
    far = 150.0
    parts = [
        _textured_quad(
            np.array([[-road_half, y, 0.5], [road_half, y, 0.5], [road_half, y, far], [-road_half, y, far]]),
            _asphalt(rng),
            (road_half / 2, far / 2),
        )
    ]
    for z in np.arange(2.0, far, 9.0):  # dashed centre line, lying 1 cm above the asphalt
        parts.append(_box((0.15, 0.01, 3.0), (0.0, y - 0.006, z + 1.5), [225, 225, 215]))
    kerb = 0.15
    for side in (-1, 1):
        walk_width = rng.uniform(2.0, 4.0)
        centre_x = side * (road_half + walk_width / 2)
        parts.append(_box((walk_width, kerb, far), (centre_x, y - kerb / 2, far / 2 + 0.5), rng.uniform(110, 160, 3)))
        # Ground beyond the sidewalk, under and between the buildings, out to 60 m: without
        # it, the strip between the pavement and the building bases showed the background.
        verge = 60.0
        parts.append(
            _box(
                (verge, kerb, far),
                (side * (road_half + walk_width + verge / 2), y - kerb / 2, far / 2 + 0.5),
                rng.uniform(80, 120, 3) * np.array([0.9, 1.0, 0.8]),
            )
        )
        if config.buildings:
            z = rng.uniform(0, 8)
            while z < far:
                depth = rng.uniform(8, 25)
                height = rng.uniform(5, 22)
                x0 = side * (road_half + walk_width + rng.uniform(0.5, 3) + 4)
                colour = rng.uniform(60, 200, 3) * np.array([1.0, rng.uniform(0.85, 1), rng.uniform(0.7, 1)])
                parts.append(_box((8.0, height, depth), (x0, y - height / 2, z + depth / 2), colour))
                z += depth + rng.uniform(0, 6)
    return parts


def _sky(rng: np.random.Generator, size: tuple[int, int]) -> np.ndarray:
    top = np.array([rng.uniform(90, 150), rng.uniform(140, 190), rng.uniform(200, 245)])
    bottom = np.array([220, 225, 230]) + rng.uniform(-15, 15, 3)
    t = np.linspace(0, 1, size[0])[:, None, None]
    return np.broadcast_to(top * (1 - t) + bottom * t, (*size, 3)).astype(np.uint8)


@dataclass(frozen=True)
class _Placed:
    model: CarModel
    dims: np.ndarray  # h w l metres
    location: np.ndarray  # bottom centre, camera frame
    ry: float
    kind: str


def _metric_dims(model: CarModel, rng: np.random.Generator) -> np.ndarray:
    if model.metric_dimensions is not None:
        return np.asarray(model.metric_dimensions, dtype=np.float64)
    size = model.bounds[1] - model.bounds[0]  # canonical: x length, y height, z width
    length = max(2.5, rng.normal(3.88, 0.43))
    return np.array([size[1], size[2], size[0]]) * length / size[0]


def _place_cars(
    rng: np.random.Generator,
    models: list[CarModel],
    kinds: list[str],
    config: SceneConfig,
    road_half: float,
    lanes: int,
):
    placed: list[_Placed] = []
    count = int(rng.poisson(config.cars_per_frame))
    far_count = int(rng.poisson(config.far_cars))
    attempts = 0
    while len(placed) < count + far_count and attempts < 200:
        attempts += 1
        index = int(rng.integers(len(models)))
        dims = _metric_dims(models[index], rng)
        low, high = config.length_scale
        if (low, high) != (1.0, 1.0):
            dims = dims * np.array([1.0, 1.0, math.exp(rng.uniform(math.log(low), math.log(high)))])
        far = len(placed) >= count
        z = (
            rng.uniform(config.max_distance + 5, config.max_distance + 25)
            if far
            else rng.uniform(config.min_distance, config.max_distance)
        )
        lane_width = road_half / lanes
        if rng.uniform() < config.parked_fraction:
            x = rng.choice([-1, 1]) * (road_half - 0.5 * dims[1] - rng.uniform(0.1, 0.4))
            ry = rng.choice([-1, 1]) * math.pi / 2 + rng.normal(0, 0.05)
        else:
            lane = int(rng.integers(lanes))
            side = rng.choice([-1, 1])
            x = side * (lane + 0.5) * lane_width + rng.normal(0, 0.2)
            ry = (math.pi / 2 if side > 0 else -math.pi / 2) + rng.normal(0, 0.04)
        if rng.uniform() < config.random_yaw_fraction:
            ry = rng.uniform(-math.pi, math.pi)
        ry = (ry + math.pi) % (2 * math.pi) - math.pi
        location = np.array([x, CAMERA_HEIGHT, z])
        clash = any(np.hypot(*(location - p.location)[[0, 2]]) < 0.5 * (dims[2] + p.dims[2]) + 0.4 for p in placed)
        if not clash:
            placed.append(_Placed(models[index], dims, location, float(ry), kinds[index]))
    return placed


def _object_to_camera(car: _Placed) -> np.ndarray:
    """(4, 4) canonical (unit box, x forward, y down, z left) -> camera frame."""
    size = car.model.bounds[1] - car.model.bounds[0]
    scale = np.diag([car.dims[2] / size[0], car.dims[0] / size[1], car.dims[1] / size[2], 1.0])
    # Bottom centre of the canonical box (y down: the bottom is +y) to the origin, then yaw.
    lift = np.eye(4)
    lift[:3, 3] = [0.0, -0.5 * car.dims[0], 0.0]
    c, s = math.cos(car.ry), math.sin(car.ry)
    turn = np.array([[c, 0, s, 0], [0, 1, 0, 0], [-s, 0, c, 0], [0, 0, 0, 1.0]])
    place = np.eye(4)
    place[:3, 3] = car.location
    centre = np.eye(4)
    centre[:3, 3] = -(car.model.bounds[0] + car.model.bounds[1]) / 2
    return place @ turn @ lift @ scale @ centre


def _street(rng: np.random.Generator, config: SceneConfig):
    """The frame's road, kerbs, buildings, camera and sun: (scene, road half-width, lanes a side)."""
    lanes = int(rng.integers(config.lanes_per_side[0], config.lanes_per_side[1] + 1))
    road_half = lanes * rng.uniform(3.2, 3.7) + rng.uniform(1.5, 2.5)
    scene = pyrender.Scene(bg_color=np.zeros(4), ambient_light=np.full(3, rng.uniform(0.7, 1.0)))
    for part in _static_scene(rng, config, road_half):
        scene.add(pyrender_mesh(part), pose=CV_TO_GL)
    scene.add(intrinsics_camera(_K, znear=0.3, zfar=400.0), pose=_camera2_pose())
    # The sun: pyrender lights shine along their -z; tilt it down and sideways at random.
    light = trimesh.transformations.rotation_matrix(
        rng.uniform(-1.2, -0.4), [1, 0, 0]
    ) @ trimesh.transformations.rotation_matrix(rng.uniform(-1, 1), [0, 1, 0])
    scene.add(pyrender.DirectionalLight(color=np.ones(3), intensity=rng.uniform(2.5, 4.5)), pose=light)
    return scene, road_half, lanes


def _instance_map(renderer: OffscreenRenderer, scene, nodes: list) -> np.ndarray:
    """(H, W) int32: car i's pixels hold i + 1 (all mesh nodes of car i share it), 0 elsewhere."""
    flat_nodes = [n for group in nodes for n in group]
    if not flat_nodes:
        return np.zeros(IMAGE_SIZE, np.int32)
    owner = np.concatenate([[i] * len(g) for i, g in enumerate(nodes)]).astype(np.int32)
    raw = renderer.render_instances(scene, flat_nodes)
    return np.where(raw > 0, owner[np.maximum(raw - 1, 0)] + 1, 0).astype(np.int32)


def _solo_camera(solo: OffscreenRenderer) -> tuple[float, np.ndarray]:
    """The solo canvas covers twice the image each way, at ``scale`` of its size: (scale, its K)."""
    height, width = IMAGE_SIZE
    scale = solo.width / (2 * width)
    K_solo = np.array(
        [
            [_K[0, 0] * scale, 0, (_K[0, 2] + width / 2) * scale + 0.5 * scale - 0.5],
            [0, _K[1, 1] * scale, (_K[1, 2] + height / 2) * scale + 0.5 * scale - 0.5],
            [0, 0, 1],
        ]
    )
    return scale, K_solo


def _truncation(solo: OffscreenRenderer, solo_scene, scale: float, car, pose) -> tuple[float, float]:
    """The car drawn alone on the solo canvas: (share of it outside the image, its image-pixel
    area inside the image as if nothing occluded it, at least 1)."""
    height, width = IMAGE_SIZE
    added = [solo_scene.add(pyrender_mesh(m), pose=pose) for m in car.model.meshes]
    full = solo.render_scene(solo_scene, depth_only=True).depth > 0
    for node in added:
        solo_scene.remove_node(node)
    top, left = int(round(height / 2 * scale)), int(round(width / 2 * scale))
    inside = full[top : top + int(round(height * scale)), left : left + int(round(width * scale))]
    full_area, inside_area = max(int(full.sum()), 1), int(inside.sum())
    return float(np.clip(1 - inside_area / full_area, 0, 1)), max(inside_area / scale**2, 1.0)


def render_frame(
    models: list[CarModel],
    kinds: list[str],
    rng: np.random.Generator,
    config: SceneConfig,
    noise: NoiseConfig,
    renderer: OffscreenRenderer,
    solo: OffscreenRenderer,
) -> Frame:
    height, width = IMAGE_SIZE
    scene, road_half, lanes = _street(rng, config)
    cars = _place_cars(rng, models, kinds, config, road_half, lanes)
    nodes, poses = [], []
    for car in cars:
        pose = CV_TO_GL @ _object_to_camera(car)
        mesh_nodes = [scene.add(pyrender_mesh(m), pose=pose) for m in car.model.meshes]
        nodes.append(mesh_nodes)
        poses.append(pose)
    image = renderer.render_scene(scene)
    depth_gt = image.depth
    sky = depth_gt <= 0
    rgb = np.where(sky[..., None], _sky(rng, IMAGE_SIZE), image.rgb)
    instances = _instance_map(renderer, scene, nodes)

    rows, row_models = [], []
    masks, boxes, scores = [], [], []
    scale, K_solo = _solo_camera(solo)
    solo_scene = pyrender.Scene(bg_color=np.zeros(4))
    solo_scene.add(intrinsics_camera(K_solo, znear=0.3, zfar=400.0), pose=_camera2_pose())
    for i, car in enumerate(cars):
        visible = instances == i + 1
        count = int(visible.sum())
        truncation, unoccluded = _truncation(solo, solo_scene, scale, car, poses[i])
        fraction = count / unoccluded
        occlusion = 0 if fraction >= 0.95 else (1 if fraction >= 0.5 else 2)
        dont_care = car.location[2] > config.max_distance or count < 25
        if count == 0:
            continue
        ys, xs = np.nonzero(visible)
        # Pixel (row i, column j) covers [j - 0.5, j + 0.5]: the box is the outer edge of the mask.
        box = np.array([xs.min() - 0.5, ys.min() - 0.5, xs.max() + 0.5, ys.max() + 0.5], dtype=np.float64)
        if dont_care:
            rows.append(("DontCare", -1.0, -1, -10.0, box, -np.ones(3), -1000 * np.ones(3), -10.0))
            row_models.append(None)
            continue
        alpha = car.ry - math.atan2(car.location[0], car.location[2])
        alpha = (alpha + math.pi) % (2 * math.pi) - math.pi
        rows.append((car.kind, truncation, occlusion, alpha, box, car.dims, car.location, car.ry))
        row_models.append(car.model.model_id)
        # The detector's view of this car.
        det = noise.detector
        if det is not None and occlusion == 2 and rng.uniform() < det.miss_occluded:
            continue
        mask = noisy_mask(visible, det, rng)
        ys, xs = np.nonzero(mask)
        det_box = np.array([xs.min() - 0.5, ys.min() - 0.5, xs.max() + 0.5, ys.max() + 0.5], dtype=np.float64)
        score = 0.5 + 0.5 * min(fraction, 1.0) * (1 - truncation)
        if det is not None:
            det_box = det_box + rng.normal(0, det.box_jitter, 4) * np.repeat(
                [det_box[2] - det_box[0], det_box[3] - det_box[1]], 2
            )
            det_box = np.clip(det_box, -0.5, [width - 0.5, height - 0.5, width - 0.5, height - 0.5])
            score = float(np.clip(score + rng.normal(0, det.score_noise), 0.05, 1.0))
        masks.append(mask)
        boxes.append(det_box)
        scores.append(score)
    if noise.detector is not None:
        for _ in range(int(rng.poisson(noise.detector.false_positives))):
            w, h = rng.uniform(20, 120), rng.uniform(15, 60)
            x0, y0 = rng.uniform(0, width - w), rng.uniform(height * 0.3, height - h)
            mask = np.zeros(IMAGE_SIZE, bool)
            cy, cx = y0 + h / 2, x0 + w / 2
            yy, xx = np.ogrid[:height, :width]
            mask[((yy - cy) / (h / 2)) ** 2 + ((xx - cx) / (w / 2)) ** 2 <= 1] = True
            ys, xs = np.nonzero(mask)
            masks.append(mask)
            boxes.append(np.array([xs.min() - 0.5, ys.min() - 0.5, xs.max() + 0.5, ys.max() + 0.5], dtype=np.float64))
            scores.append(float(rng.uniform(0.05, 0.5)))
    labels = _labels(rows)
    depth = noisy_depth(depth_gt, noise.depth, rng, instances)
    return Frame(
        image=rgb.astype(np.uint8),
        depth_gt=depth_gt.astype(np.float32),
        depth=depth,
        labels=labels,
        masks=np.array(masks, dtype=bool).reshape(-1, height, width),
        boxes=np.array(boxes, dtype=np.float64).reshape(-1, 4),
        scores=np.array(scores, dtype=np.float64),
        instances=instances,
        label_models=tuple(row_models),
    )


def _labels(rows) -> Labels:
    if not rows:
        return Labels()
    return Labels(
        type=np.array([r[0] for r in rows], dtype=object),
        truncated=np.array([round(r[1], 2) for r in rows]),
        occluded=np.array([r[2] for r in rows], dtype=np.int64),
        alpha=np.array([r[3] for r in rows]),
        bbox=np.array([r[4] for r in rows]),
        dimensions=np.array([r[5] for r in rows]),
        location=np.array([r[6] for r in rows]),
        rotation_y=np.array([r[7] for r in rows]),
        score=np.full(len(rows), np.nan),
    )
