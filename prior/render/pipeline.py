"""One call that renders a batch of textured meshes to RGB, soft silhouette and depth."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import torch

from .checks import check_tensor
from .rasterize import Fragments, RasterSettings, rasterize
from .shading import composite, interpolate, sample_texture, silhouette


@dataclass(frozen=True)
class Rendered:
    """Render of a batch, channels-last.

    rgb: (B, H, W, 3) colour composited over the background with ``alpha``.
    alpha: (B, H, W) soft silhouette in [0, 1].
    depth: (B, H, W) camera z in metres, ``settings.background_depth`` where empty.
    fragments: the rasteriser output the three were made from.
    """

    rgb: torch.Tensor
    alpha: torch.Tensor
    depth: torch.Tensor
    fragments: Fragments


def render_mesh(
    verts: torch.Tensor,
    faces: torch.Tensor,
    K: torch.Tensor,
    image_size: Sequence[int],
    *,
    textures: torch.Tensor | None = None,
    face_uvs: torch.Tensor | None = None,
    face_tiles: torch.Tensor | None = None,
    texture_index: torch.Tensor | None = None,
    vertex_colors: torch.Tensor | None = None,
    background: torch.Tensor | float = 0.0,
    settings: RasterSettings = RasterSettings(),
) -> Rendered:
    """Render RGB, silhouette and depth.

    verts: (B, V, 3) float, camera frame, metres. faces: (F, 3) int64. K: (B, 3, 3).
    Colour comes from exactly one of:
      textures (N, 6, T, T, 3) with face_uvs (F, 3, 2) and face_tiles (F,) (the template's),
        and texture_index (B,) int64 picking each image's texture (default: N == B, one each), or
      vertex_colors (B, V, 3).
    background: scalar, (3,) or (B, H, W, 3) colour behind the mesh.

    Example (one grey-coloured cube over a black background):
        >>> from prior.render import cube_template
        >>> cube = cube_template(grid_size=2)
        >>> verts = cube.verts[None] + torch.tensor([0.0, 0.0, 4.0])
        >>> K = torch.tensor([[[20.0, 0, 7.5], [0, 20.0, 7.5], [0, 0, 1]]])
        >>> out = render_mesh(verts, cube.faces, K, (16, 16), vertex_colors=torch.full((1, cube.num_verts, 3), 0.5))
        >>> out.rgb.shape, round(float(out.rgb[0, 8, 8, 0]), 3), round(float(out.alpha[0, 0, 0]), 3)
        (torch.Size([1, 16, 16, 3]), 0.5, 0.0)
    """
    has_texture = textures is not None
    if has_texture == (vertex_colors is not None):
        raise ValueError("give exactly one of textures (with face_uvs, face_tiles) or vertex_colors")
    fragments = rasterize(verts, faces, K, image_size, settings)
    batch = verts.shape[0]
    if faces.shape[0] == 0:  # nothing to draw: the background, an empty silhouette, empty depth
        alpha = silhouette(fragments, settings.sigma)
        colors = verts.new_zeros(*alpha.shape, 3)
        return Rendered(
            rgb=composite(colors, alpha, background), alpha=alpha, depth=fragments.depth, fragments=fragments
        )
    if has_texture:
        if face_uvs is None or face_tiles is None:
            raise ValueError("textures need face_uvs (F, 3, 2) and face_tiles (F,)")
        sizes = check_tensor(face_uvs, "face_uvs", ("F", 3, 2), {"F": faces.shape[0]}, floating=True)
        check_tensor(face_tiles, "face_tiles", ("F",), sizes, floating=False)
        check_tensor(textures, "textures", ("N", "tiles", "T", "T", 3), floating=True)
        uv = interpolate(face_uvs.to(verts.dtype), fragments)
        tile = (
            face_tiles.to(verts.device)
            .index_select(0, fragments.face_index.reshape(-1).clamp(min=0))
            .reshape(fragments.face_index.shape)
        )
        colors = sample_texture(textures, uv, tile, texture_index)
    else:
        check_tensor(vertex_colors, "vertex_colors", (batch, verts.shape[1], 3), floating=True)
        colors = interpolate(vertex_colors[:, faces], fragments)  # (B, F, 3, 3) corner colours
    alpha = silhouette(fragments, settings.sigma)
    rgb = composite(colors, alpha, background)
    return Rendered(rgb=rgb, alpha=alpha, depth=fragments.depth, fragments=fragments)
