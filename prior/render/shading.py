"""Per-pixel shading from fragments: attribute interpolation, texture sampling, silhouette, blending.

These are the remaining three verbs after ``rasterize``; all are pure, differentiable functions.
"""

from __future__ import annotations

import torch

from .checks import check_tensor
from .rasterize import Fragments


def interpolate(attributes: torch.Tensor, fragments: Fragments) -> torch.Tensor:
    """Interpolate per-face-corner attributes at each pixel's surface point.

    attributes: (B, F, 3, C) or (F, 3, C) float, values at the three corners of each face
        (for per-vertex values ``attrs[:, faces]`` gives this layout).
    fragments: from ``rasterize`` with buffers (B, H, W).
    Returns (B, H, W, C); zeros where no face is seen.
    """
    batch, height, width = fragments.face_index.shape
    shared = attributes.dim() == 3
    sizes = check_tensor(attributes, "attributes", ("F", 3, "C") if shared else (batch, "F", 3, "C"), floating=True)
    num_faces, channels = sizes["F"], sizes["C"]
    face = fragments.face_index.reshape(-1).clamp(min=0)
    if not shared:
        face = face + torch.arange(batch, device=face.device).repeat_interleave(height * width) * num_faces
    # Channels-first gather: its backward is much faster on the CPU than a row index_select's.
    table = attributes.reshape(-1, 3 * channels).t()
    corner_values = table.gather(1, face[None].expand(3 * channels, -1)).reshape(3, channels, -1)
    # bary is zero where no face is seen, so those pixels come out zero without a mask.
    # One product per corner: the backward then reduces over channels along the outer
    # dimension, which is much faster than reducing a middle one.
    bary = fragments.bary.reshape(-1, 3).t()[:, None].unbind(0)  # 3 x (1, B*H*W)
    corners = corner_values.unbind(0)  # 3 x (C, B*H*W)
    values = torch.addcmul(torch.addcmul(corners[0] * bary[0], corners[1], bary[1]), corners[2], bary[2])
    return values.t().reshape(batch, height, width, channels)


def sample_texture(
    textures: torch.Tensor, uv: torch.Tensor, tile: torch.Tensor, texture_index: torch.Tensor | None = None
) -> torch.Tensor:
    """Bilinear lookup in sets of square texture tiles (one tile per cube face).

    textures: (N, 6, T, T, C) float, channels-last; row index follows v, column index u.
        Any number of tiles works in place of 6.
    uv: (B, H, W, 2) float in [0, 1] within the tile; texel centres at (i + 0.5) / T.
        Coordinates are clamped to the border texel centres, so tiles never bleed into each
        other and the outer half texel of a tile shows its border texel.
    tile: (B, H, W) int64 tile index.
    texture_index: (B,) int64 row of ``textures`` for each image; default ``arange(B)``
        (then N must equal B). Rendering several hypotheses of one object this way keeps the
        texture gradient at (N, ...) instead of (B, ...).
    Returns (B, H, W, C).
    """
    sizes = check_tensor(textures, "textures", ("N", "tiles", "T", "T", "C"), floating=True)
    check_tensor(uv, "uv", ("B", "H", "W", 2), sizes, floating=True)
    check_tensor(tile, "tile", ("B", "H", "W"), sizes, floating=False)
    batch = sizes["B"]
    if texture_index is None:
        if sizes["N"] != batch:
            raise ValueError(
                f"textures must be ({batch}, tiles, T, T, C) without texture_index, got {tuple(textures.shape)}"
            )
        texture_index = torch.arange(batch, device=uv.device)
    check_tensor(texture_index, "texture_index", (batch,), floating=False)
    if texture_index.numel() and (int(texture_index.min()) < 0 or int(texture_index.max()) >= sizes["N"]):
        raise ValueError(f"texture_index must be in [0, {sizes['N'] - 1}], got values outside")
    size, num_tiles, channels, num_textures = sizes["T"], sizes["tiles"], sizes["C"], sizes["N"]
    height, width = sizes["H"], sizes["W"]
    # All tiles of all textures, stacked top to bottom, are one tall atlas image: a strided
    # view of ``textures`` (no copy), so a single grid_sample call does every lookup and its
    # backward. Clamping to the border texel centres keeps every bilinear footprint inside its
    # own tile. grid_sample's CPU kernel runs in parallel over its batch only, so when the
    # images fall into equal groups that use equal, disjoint blocks of textures (several
    # hypotheses of each car, in order), each block is one image of the batch.
    groups = _texture_groups(texture_index, num_textures) if uv.device.type == "cpu" else 1
    textures_per_group = num_textures // groups
    atlas = textures.reshape(groups, textures_per_group * num_tiles * size, size, channels).permute(0, 3, 1, 2)
    half_texel = 0.5 / size
    row = (texture_index % textures_per_group)[:, None, None] * num_tiles + tile.clamp(0, num_tiles - 1)
    # grid_sample's normalised coordinates: x = 2 u - 1 and y = 2 (v + row) / rows - 1.
    rows = textures_per_group * num_tiles
    offset = torch.stack(
        [torch.full_like(row, -1, dtype=textures.dtype), row.to(textures.dtype) * (2.0 / rows) - 1.0], dim=-1
    )
    scale = torch.tensor([2.0, 2.0 / rows], dtype=textures.dtype, device=uv.device)
    grid = torch.addcmul(offset, uv.clamp(half_texel, 1 - half_texel).to(textures.dtype), scale).reshape(
        groups, -1, 1, 2
    )
    # The clamp keeps every lookup inside the atlas, so the padding mode never matters for the
    # values; "zeros" is the cheapest.
    samples = torch.nn.functional.grid_sample(atlas, grid, mode="bilinear", padding_mode="zeros", align_corners=False)
    # (groups, C, images of the group * H * W, 1) -> (B, H, W, C)
    samples = samples.reshape(groups, channels, batch // groups, height, width).permute(0, 2, 3, 4, 1)
    return samples.reshape(batch, height, width, channels)


def _texture_groups(texture_index: torch.Tensor, num_textures: int) -> int:
    """The most groups (up to the torch thread count) into which the images split evenly, in
    order, with group g using only textures of the g-th equal block; 1 if there are none."""
    batch = texture_index.shape[0]
    for groups in range(min(torch.get_num_threads(), batch, num_textures), 1, -1):
        if batch % groups or num_textures % groups:
            continue
        block = texture_index // (num_textures // groups)
        expected = torch.arange(groups, device=texture_index.device, dtype=texture_index.dtype).repeat_interleave(
            batch // groups
        )
        if torch.equal(block, expected):
            return groups
    return 1


def silhouette(fragments: Fragments, sigma: float) -> torch.Tensor:
    """Soft silhouette ``sigmoid(signed_distance / sigma)``: (B, H, W), 0.5 on the boundary."""
    if not sigma > 0:
        raise ValueError(f"sigma must be positive, got {sigma}")
    return torch.sigmoid(fragments.signed_distance / sigma)


def composite(colors: torch.Tensor, alpha: torch.Tensor, background: torch.Tensor | float = 0.0) -> torch.Tensor:
    """Blend ``colors (B, H, W, C)`` over ``background`` (a scalar, (C,) or (B, H, W, C)) with ``alpha (B, H, W)``."""
    sizes = check_tensor(colors, "colors", ("B", "H", "W", "C"), floating=True)
    check_tensor(alpha, "alpha", ("B", "H", "W"), sizes, floating=True)
    if isinstance(background, (int, float)) and background == 0:
        return colors * alpha[..., None]  # the common black background: one product
    background = torch.as_tensor(background, dtype=colors.dtype, device=colors.device)
    return torch.lerp(background, colors, alpha[..., None])
