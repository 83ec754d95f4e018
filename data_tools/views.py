"""Offscreen views of canonical car models: camera placement, lighting, RGB / alpha / depth.

Cameras look at the model's box centre from (azimuth, elevation, distance): azimuth 0 puts the
camera in front of the car (on its +x axis), 90 degrees on its left (+z); elevation is above
the horizon. ``world_to_camera`` maps canonical object coordinates (x forward, y down, z left)
to monodr's camera frame (x right, y down, z forward).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .offscreen import CV_TO_GL, OffscreenRenderer, intrinsics_camera, pyrender, pyrender_mesh
from .shapenet import CarModel

KITTI_MEAN_LENGTH = 3.88


@dataclass(frozen=True)
class ViewSettings:
    """Ranges the views are drawn from (degrees, metres) and the image size."""

    size: int = 128
    azimuth: tuple[float, float] = (0.0, 360.0)
    elevation: tuple[float, float] = (0.0, 30.0)
    distance: tuple[float, float] = (6.0, 9.0)  # for a 3.88 m car; scaled with the car's length
    focal: float = 1.5  # focal length in units of the image size
    light_intensity: tuple[float, float] = (3.0, 7.0)
    ambient: tuple[float, float] = (0.5, 1.0)

    def __post_init__(self) -> None:
        if int(self.size) != self.size or self.size < 8:
            raise ValueError(f"size must be an int >= 8, got {self.size}")
        for name in ("azimuth", "elevation", "distance", "light_intensity", "ambient"):
            low, high = getattr(self, name)
            if not low <= high:
                raise ValueError(f"{name} must be a (low, high) range, got {getattr(self, name)}")
        if not self.distance[0] > 0:
            raise ValueError(f"distance must be positive, got {self.distance}")


def look_at(azimuth_deg: float, elevation_deg: float, distance: float) -> np.ndarray:
    """(4, 4) world_to_camera for a camera on the view sphere looking at the origin."""
    az, el = math.radians(azimuth_deg), math.radians(elevation_deg)
    centre = distance * np.array([math.cos(el) * math.cos(az), -math.sin(el), math.cos(el) * math.sin(az)])
    forward = -centre / np.linalg.norm(centre)
    up = np.array([0.0, -1.0, 0.0])
    right = np.cross(forward, up)
    if np.linalg.norm(right) < 1e-9:  # looking straight down: any right will do
        right = np.array([0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    down = np.cross(forward, right)
    rotation = np.stack([right, down, forward])
    pose = np.eye(4)
    pose[:3, :3] = rotation
    pose[:3, 3] = -rotation @ centre
    return pose


def model_scale(model: CarModel) -> float:
    """Metres per canonical unit: the metric length when known, else KITTI's mean length."""
    if model.metric_dimensions is not None:
        return float(model.metric_dimensions[2])
    return KITTI_MEAN_LENGTH


def intrinsics(settings: ViewSettings) -> np.ndarray:
    f = settings.focal * settings.size
    c = (settings.size - 1) / 2
    return np.array([[f, 0.0, c], [0.0, f, c], [0.0, 0.0, 1.0]])


def build_scene(model: CarModel, scale: float) -> pyrender.Scene:
    """A pyrender scene holding ``model`` scaled to metres (``scale`` metres per unit)."""
    scene = pyrender.Scene(bg_color=np.zeros(4), ambient_light=np.full(3, 0.3))
    for mesh in model.meshes:
        metric = mesh.copy()
        metric.apply_scale(scale)
        scene.add(pyrender_mesh(metric))
    return scene


def render_views(
    model: CarModel,
    settings: ViewSettings,
    count: int,
    rng: np.random.Generator,
    renderer: OffscreenRenderer | None = None,
) -> dict:
    """``count`` random views of ``model``, metric (see ``model_scale``).

    Returns arrays: rgb (N, S, S, 3) uint8; alpha (N, S, S) uint8 (255 inside); depth
    (N, S, S) float32 metres, 0 where empty; K (N, 3, 3); world_to_camera (N, 4, 4); azimuth,
    elevation, distance (N,); plus scale (metres per canonical unit).
    """
    own = renderer is None
    renderer = renderer or OffscreenRenderer((settings.size, settings.size))
    scale = model_scale(model)
    scene = build_scene(model, scale)
    K = intrinsics(settings)
    camera = scene.add(intrinsics_camera(K), pose=np.eye(4))
    light = scene.add(pyrender.DirectionalLight(color=np.ones(3), intensity=1.0), pose=np.eye(4))
    out = {k: [] for k in ("rgb", "alpha", "depth", "K", "world_to_camera", "azimuth", "elevation", "distance")}
    try:
        for _ in range(count):
            az = rng.uniform(*settings.azimuth)
            el = rng.uniform(*settings.elevation)
            dist = rng.uniform(*settings.distance) * scale / KITTI_MEAN_LENGTH
            world_to_camera = look_at(az, el, dist)
            scene.set_pose(camera, np.linalg.inv(world_to_camera) @ CV_TO_GL)
            # A random light from above the car, in pyrender's convention (it shines along -z).
            light_dir = look_at(rng.uniform(0, 360), rng.uniform(20, 80), 1.0)
            scene.set_pose(light, np.linalg.inv(light_dir) @ CV_TO_GL)
            light.light.intensity = rng.uniform(*settings.light_intensity)
            scene.ambient_light = np.full(3, rng.uniform(*settings.ambient))
            image = renderer.render_scene(scene)
            out["rgb"].append(image.rgb)
            out["alpha"].append(((image.depth > 0) * 255).astype(np.uint8))
            out["depth"].append(image.depth)
            out["K"].append(K)
            out["world_to_camera"].append(world_to_camera)
            out["azimuth"].append(az)
            out["elevation"].append(el)
            out["distance"].append(dist)
    finally:
        if own:
            renderer.close()
    result = {k: np.asarray(v, dtype=np.float32 if k not in ("rgb", "alpha") else np.uint8) for k, v in out.items()}
    result["scale"] = np.float32(scale)
    return result
