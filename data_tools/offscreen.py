"""Offscreen OpenGL rendering with pyrender on OSMesa, in monodr's camera conventions.

Import this module before anything else imports pyrender or PyOpenGL: it selects OSMesa
(``PYOPENGL_PLATFORM=osmesa`` unless the caller chose a platform) because OSMesa samples depth
exactly at pixel centres, whereas Mesa's EGL path multisamples. It also restores ``np.infty``,
which pyrender 0.1.45 still uses and NumPy 2 removed.

Conventions: camera frame x right, y down, z forward (metres); pixel centres at integer
(u, v) like ``prior.render.camera``. pyrender's OpenGL camera looks down -z with y up and puts pixel
centres at half-integers, so the pose flips y and z and the principal point moves by +0.5.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

os.environ.setdefault("PYOPENGL_PLATFORM", "osmesa")

import numpy as np  # noqa: E402

if not hasattr(np, "infty"):
    np.infty = np.inf  # type: ignore[attr-defined]

import pyrender  # noqa: E402
import trimesh  # noqa: E402

# Camera frame (y down, z forward) to OpenGL's (y up, z backward): a rotation, so winding holds.
CV_TO_GL = np.diag([1.0, -1.0, -1.0, 1.0])


@dataclass(frozen=True)
class OffscreenImage:
    """rgb: (H, W, 3) uint8; depth: (H, W) float32 camera z in metres, 0 where empty."""

    rgb: np.ndarray
    depth: np.ndarray


def intrinsics_camera(K: np.ndarray, znear: float = 0.05, zfar: float = 1000.0) -> pyrender.IntrinsicsCamera:
    """A pyrender camera equal to the 3x3 ``K`` (pixel centres at integers)."""
    camera = pyrender.IntrinsicsCamera(1.0, 1.0, 0.0, 0.0, znear=znear, zfar=zfar)
    set_intrinsics(camera, K)
    return camera


def set_intrinsics(camera: pyrender.IntrinsicsCamera, K: np.ndarray) -> None:
    """Point an existing pyrender camera at ``K``: OpenGL puts pixel centres at half-integers."""
    K = np.asarray(K, dtype=np.float64)
    if K.shape != (3, 3):
        raise ValueError(f"K must be (3, 3), got {K.shape}")
    if abs(K[0, 1]) > 1e-9:
        raise ValueError("K must have zero skew for pyrender, got K[0, 1] = %g" % K[0, 1])
    camera.fx, camera.fy, camera.cx, camera.cy = K[0, 0], K[1, 1], K[0, 2] + 0.5, K[1, 2] + 0.5


def pyrender_mesh(mesh: trimesh.Trimesh, double_sided: bool = True) -> pyrender.Mesh:
    """A flat-shaded pyrender mesh whose material is not metallic: trimesh's conversion of OBJ
    materials leaves pyrender's default metallic factor of 1, which renders paint nearly black."""
    converted = pyrender.Mesh.from_trimesh(mesh, smooth=False)
    for primitive in converted.primitives:
        if primitive.material is not None:
            primitive.material.metallicFactor = 0.0
        # Every offscreen render is double-sided: real car models are open (grilles, windows,
        # wheel arches), inconsistently wound, sometimes inside out. pyrender's depth-only and
        # segmentation passes cull back faces whatever the material or flags say, so each
        # triangle is listed in both windings instead; culling then keeps the copy that faces
        # the camera, in every pass.
        if not double_sided:
            continue
        if primitive.indices is None:
            corners = np.arange(len(primitive.positions)).reshape(-1, 3)
        else:
            corners = np.asarray(primitive.indices).reshape(-1, 3)
        primitive.indices = np.concatenate([corners, corners[:, ::-1]]).astype(np.uint32)
    return converted


class OffscreenRenderer:
    """A reusable OSMesa context of one image size (creating contexts is the slow part)."""

    def __init__(self, image_size: tuple[int, int]):
        self.height, self.width = int(image_size[0]), int(image_size[1])
        self._renderer = pyrender.OffscreenRenderer(self.width, self.height)

    def render_scene(self, scene: pyrender.Scene, *, depth_only: bool = False, flags: int = 0) -> OffscreenImage:
        if depth_only:
            depth = self._renderer.render(scene, flags=pyrender.RenderFlags.DEPTH_ONLY)
            return OffscreenImage(rgb=np.zeros((self.height, self.width, 3), np.uint8), depth=depth.astype(np.float32))
        rgb, depth = self._renderer.render(scene, flags=flags)
        return OffscreenImage(rgb=rgb[..., :3].copy(), depth=depth.astype(np.float32))

    def render_instances(self, scene: pyrender.Scene, nodes: list) -> np.ndarray:
        """(H, W) int32 instance map: i + 1 where ``nodes[i]`` is the front-most surface, else 0."""
        colours = {node: np.array([(i + 1) & 255, ((i + 1) >> 8) & 255, 0], np.uint8) for i, node in enumerate(nodes)}
        seg, _ = self._renderer.render(scene, flags=pyrender.RenderFlags.SEG, seg_node_map=colours)
        seg = seg[..., :3].astype(np.int32)
        return seg[..., 0] + (seg[..., 1] << 8)

    def render_mesh(
        self,
        verts: np.ndarray,
        faces: np.ndarray,
        K: np.ndarray,
        *,
        vertex_colors: np.ndarray | None = None,
        depth_only: bool = False,
        double_sided: bool = True,
    ) -> OffscreenImage:
        """Render one mesh given in the camera frame. verts: (V, 3) metres; faces: (F, 3).

        double_sided=False culls back faces, as monodr's differentiable renderer does for the
        closed template (the reference its agreement tests compare with)."""
        mesh = trimesh.Trimesh(
            np.asarray(verts, np.float64), np.asarray(faces), vertex_colors=vertex_colors, process=False
        )
        mesh.apply_transform(CV_TO_GL)
        scene = pyrender.Scene(ambient_light=np.ones(3), bg_color=np.zeros(4))
        scene.add(pyrender_mesh(mesh, double_sided))
        scene.add(intrinsics_camera(K), pose=np.eye(4))
        flags = pyrender.RenderFlags.FLAT if vertex_colors is not None else 0
        return self.render_scene(scene, depth_only=depth_only, flags=flags)

    def close(self) -> None:
        self._renderer.delete()

    def __enter__(self) -> "OffscreenRenderer":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
