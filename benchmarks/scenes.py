"""Benchmark scenes shared by the renderer benchmark and the demo: deformed templates in crops."""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from prior import cube_template, crop_intrinsics, project
from prior.render.mesh_template import MeshTemplate


@dataclass(frozen=True)
class CropBatch:
    """verts (B, V, 3) camera frame; K (B, 3, 3) crop intrinsics; textures (N, 6, T, T, 3); texture_index (B,)."""

    template: MeshTemplate
    verts: torch.Tensor
    K: torch.Tensor
    textures: torch.Tensor
    texture_index: torch.Tensor

    def render(self, render_mesh, verts: torch.Tensor, textures: torch.Tensor, size: int):
        """``render_mesh`` (this tree's or another revision's) of all crops, on ``verts``'s device."""
        device, t = verts.device, self.template
        return render_mesh(
            verts,
            t.faces.to(device),
            self.K.to(device),
            (size, size),
            textures=textures,
            face_uvs=t.face_uvs.to(device),
            face_tiles=t.face_tiles.to(device),
            texture_index=self.texture_index.to(device),
        )


def benchmark_loss(rendered) -> torch.Tensor:
    """The scalar every renderer benchmark back-propagates: RGB, silhouette and depth."""
    return rendered.rgb.mean() + rendered.alpha.mean() + rendered.depth.mean()


def random_cars(num_cars: int, hypotheses: int, crop: int, seed: int = 0, texture_size: int = 128) -> CropBatch:
    """``num_cars`` randomly deformed, textured templates, each at ``hypotheses`` yaw angles,
    placed 8-30 m in front of a KITTI-like camera and cropped to their 2D box."""
    generator = torch.Generator().manual_seed(seed)
    template = cube_template(texture_size=texture_size)
    base = template.verts
    cars = []
    for _ in range(num_cars):
        dims = torch.tensor([1.63, 1.53, 3.88]) * (1 + 0.1 * torch.randn(3, generator=generator))
        phase = torch.rand(3, 3, generator=generator) * 2 * math.pi
        wobble = sum(
            torch.sin(3.0 * base[:, [a]] + phase[a]) * 0.06 * torch.rand(3, generator=generator) for a in range(3)
        )
        cars.append((base + wobble) * dims)
    verts, K = [], []
    full_K = torch.tensor([[721.5, 0.0, 609.6], [0.0, 721.5, 172.9], [0.0, 0.0, 1.0]])
    for car in cars:
        position = torch.tensor(
            [
                float(torch.empty(()).uniform_(-6, 6, generator=generator)),
                1.0,
                float(torch.empty(()).uniform_(8, 30, generator=generator)),
            ]
        )
        yaw0 = float(torch.rand((), generator=generator)) * 2 * math.pi
        for h in range(hypotheses):
            yaw = yaw0 + h * 2 * math.pi / hypotheses
            c, s = math.cos(yaw), math.sin(yaw)
            rot = torch.tensor([[c, 0, s], [0, 1, 0], [-s, 0, c]])
            v = car @ rot.T + position
            uv = project(v[None], full_K[None])[0]
            box = torch.cat([uv.amin(0), uv.amax(0)])
            verts.append(v)
            K.append(crop_intrinsics(full_K[None], box[None], (crop, crop))[0])
    low = torch.rand(num_cars, 6, 3, 4, 4, generator=generator)
    textures = torch.nn.functional.interpolate(
        low.reshape(-1, 3, 4, 4), size=(texture_size, texture_size), mode="bilinear", align_corners=False
    )
    textures = textures.reshape(num_cars, 6, 3, texture_size, texture_size).permute(0, 1, 3, 4, 2).contiguous()
    return CropBatch(
        template, torch.stack(verts), torch.stack(K), textures, torch.arange(num_cars).repeat_interleave(hypotheses)
    )
