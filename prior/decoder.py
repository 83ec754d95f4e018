"""The shape + texture decoder: two latents on the unit sphere -> a textured cube-grid car mesh.

After Kato & Harada (2019): the vertices are a bounded deformation of a learnable base shape,
``bound * tanh(base + offsets(shape))``, so no vertex can leave the box [-bound, bound]^3; the
textures come from a linear layer to a small map followed by 5 x 5 convolutions with 2x
upsampling and a sigmoid.

Frame: the canonical object frame of ``render-views`` (x forward, y down, z to the car's left,
origin at the box centre, longest side about 1). Metric size is kept outside the decoder.

Textures: six T x T RGB tiles, one per cube face in the template's tile order (``axis * 2 +
side``), laid out side by side in one T x 6T image while decoding, so the convolutions are
shared by all tiles. Output layout (B, 6, T, T, 3) channels-last is what ``render_mesh`` takes;
a channels-first atlas sampled in place is no faster for the fitter's lookups
(``benchmarks/bench_prior.py``, ``texture_layouts``).

Left-right symmetry (on by default): the car's mirror plane is z = 0. The shape is made
symmetric by averaging every vertex with its mirror image (vertex ``i`` of the template mirrors
to vertex ``mirror[i]`` with z negated); the texture by averaging each tile with its mirror
(tiles -z and +z swap; the x and y tiles run v along z, so they mirror onto themselves with
their rows reversed). Both are exact, differentiable projections onto symmetric outputs.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import torch
from torch import nn

from .render.checks import check_tensor
from .render.mesh_template import MeshTemplate, cube_template, find_vertices, grid_coordinates
from .sphere import normalize


@dataclass(frozen=True)
class DecoderConfig:
    """Architecture of the decoder (everything needed to rebuild it from its weights).

    latent_size: D of both latents. grid_size: the cube template's G (17: 1538 vertices).
    texture_size: T, a power of two times ``texture_base``.
    shape_widths: hidden layer widths of the shape MLP.
    texture_widths: channels of the linear layer's map, then after each upsampling stage; the
        number of stages is log2(T / texture_base), so len(texture_widths) must be stages + 1.
    symmetric: mirror-symmetric shape and texture about z = 0.
    bound: vertices stay inside [-bound, bound]^3.
    base_half_size: (x, y, z) half extents of the initial base shape (a car-sized box).
    """

    latent_size: int = 8
    grid_size: int = 17
    texture_size: int = 32
    texture_base: int = 4
    shape_widths: tuple[int, ...] = (256, 512)
    texture_widths: tuple[int, ...] = (32, 32, 16, 8)
    symmetric: bool = True
    bound: float = 0.6
    base_half_size: tuple[float, float, float] = (0.5, 0.2, 0.21)

    def __post_init__(self) -> None:
        object.__setattr__(self, "shape_widths", tuple(int(w) for w in self.shape_widths))
        object.__setattr__(self, "texture_widths", tuple(int(w) for w in self.texture_widths))
        object.__setattr__(self, "base_half_size", tuple(float(v) for v in self.base_half_size))
        if self.latent_size < 2:
            raise ValueError(f"latent_size must be >= 2, got {self.latent_size}")
        stages = math.log2(self.texture_size / self.texture_base) if self.texture_size >= self.texture_base else -1
        if stages < 0 or stages != int(stages):
            raise ValueError(
                f"texture_size must be texture_base ({self.texture_base}) times a power of two, got {self.texture_size}"
            )
        if len(self.texture_widths) != int(stages) + 1:
            raise ValueError(
                f"texture_widths must have {int(stages) + 1} entries for texture_size {self.texture_size}, "
                f"got {len(self.texture_widths)}"
            )
        if any(w < 1 for w in (*self.shape_widths, *self.texture_widths)):
            raise ValueError("shape_widths and texture_widths must be positive")
        if not 0 < self.bound:
            raise ValueError(f"bound must be positive, got {self.bound}")
        if len(self.base_half_size) != 3 or not all(0 < v < self.bound for v in self.base_half_size):
            raise ValueError(f"base_half_size must be 3 values in (0, bound), got {self.base_half_size}")

    def to_dict(self) -> dict:
        return {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(self).items()}

    @classmethod
    def from_dict(cls, values: dict) -> "DecoderConfig":
        from data_tools.config_file import strict_from_dict

        return strict_from_dict(cls, values, "decoder config")


@dataclass(frozen=True)
class Decoded:
    """A batch of decoded cars.

    verts: (B, V, 3) float32, canonical object frame, inside [-bound, bound]^3.
    textures: (B, 6, T, T, 3) float32 in (0, 1), channels-last, rows along the tile's v.
    """

    verts: torch.Tensor
    textures: torch.Tensor


# The 6-tap kernel, along one axis, of the stride-2 transposed convolution equal to a 5-tap
# convolution (padding 2) of a nearest 2x upsampling: _TRANSPOSED_TAPS[t, k] = 1 where tap k of
# the 5-tap kernel lands on transposed tap t (each input pixel reaches output 2i + t - 2 through
# taps k = 4 - t and 5 - t, those of them in 0..4).
_TRANSPOSED_TAPS = torch.tensor(
    [[1.0 if k in (4 - t, 5 - t) else 0.0 for k in range(5)] for t in range(6)],
    dtype=torch.float32,
)


def upsampled_conv(x: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor) -> torch.Tensor:
    """``conv2d(upsample_nearest_2x(x), weight, bias, padding=2)`` for a 5 x 5 ``weight``
    (C_out, C_in, 5, 5), computed without the upsampled map: each input pixel reaches a 6 x 6
    window of the output, through the 5 x 5 taps that share it summed, so one stride-2 transposed
    convolution with that 6 x 6 kernel gives the same output (the same sums, in another order)
    with 36 instead of 100 multiply-adds per input pixel and channel pair, and no reshuffle of
    the output. x: (B, C_in, H, W) -> (B, C_out, 2H, 2W).

    Example:
        >>> x, w, b = torch.rand(1, 2, 3, 4), torch.rand(3, 2, 5, 5), torch.rand(3)
        >>> up = torch.nn.functional.interpolate(x, scale_factor=2, mode="nearest")
        >>> torch.allclose(upsampled_conv(x, w, b), torch.nn.functional.conv2d(up, w, b, padding=2), atol=1e-5)
        True
    """
    check_tensor(weight, "weight", ("C_out", "C_in", 5, 5), floating=True)
    check_tensor(x, "x", ("B", weight.shape[1], "H", "W"), floating=True)
    taps = _TRANSPOSED_TAPS.to(weight)
    kernel = torch.einsum("ty,sx,oiyx->iots", taps, taps, weight)  # (C_in, C_out, 6, 6)
    return torch.nn.functional.conv_transpose2d(x, kernel, bias, stride=2, padding=2)


@dataclass(frozen=True)
class VertexSubset:
    """Some of the template's vertices, as ``Decoder.decode_shape`` decodes them on their own
    (made by ``Decoder.vertex_subset``).

    index: (V',) int64 the template vertices. rows: (3 V',) int64 their rows of the shape
    decoder's last layer (x, y, z of each). mirror: (V',) int64 the position in ``index`` of
    each vertex's mirror image.
    """

    index: torch.Tensor
    rows: torch.Tensor
    mirror: torch.Tensor


def mirror_vertex_index(template: MeshTemplate) -> torch.Tensor:
    """(V,) int64: the template vertex at each vertex's mirror position (z negated)."""
    mirrored = grid_coordinates(template)
    mirrored[:, 2] = template.grid_size - 1 - mirrored[:, 2]
    return find_vertices(template, mirrored, "template is not mirror-symmetric about z = 0")


class Decoder(nn.Module):
    """``decoder(shape, texture) -> Decoded``; see the module docstring for frames and layout."""

    def __init__(self, config: DecoderConfig = DecoderConfig()):
        super().__init__()
        self.config = config
        template = cube_template(config.grid_size, config.texture_size)
        self.register_buffer("faces", template.faces, persistent=False)
        self.register_buffer("face_uvs", template.face_uvs, persistent=False)
        self.register_buffer("face_tiles", template.face_tiles, persistent=False)
        self.register_buffer("mirror", mirror_vertex_index(template), persistent=False)
        num_verts = template.num_verts
        # Base shape: the template scaled to a car-sized box, stored before the tanh.
        half = torch.tensor(config.base_half_size) / 0.5
        start = (template.verts * half / config.bound).clamp(-0.999, 0.999)
        self.base = nn.Parameter(torch.atanh(start))
        layers: list[nn.Module] = []
        width = config.latent_size
        for hidden in config.shape_widths:
            layers += [nn.Linear(width, hidden), nn.ReLU(inplace=True)]
            width = hidden
        last = nn.Linear(width, num_verts * 3)
        # Start at the base shape: the offsets grow from near zero.
        with torch.no_grad():
            last.weight.mul_(0.01)
            last.bias.zero_()
        self.shape_net = nn.Sequential(*layers, last)

        base = config.texture_base
        self.texture_in = nn.Linear(config.latent_size, config.texture_widths[0] * base * base * 6)
        stages: list[nn.Module] = []
        for cin, cout in zip(config.texture_widths[:-1], config.texture_widths[1:]):
            stages += [
                nn.Upsample(scale_factor=2, mode="nearest"),
                nn.Conv2d(cin, cout, 5, padding=2),
                nn.ReLU(inplace=True),
            ]
        stages.append(nn.Conv2d(config.texture_widths[-1], 3, 5, padding=2))
        self.texture_net = nn.Sequential(*stages)

    @property
    def num_verts(self) -> int:
        return int(self.base.shape[0])

    def decode_shape(self, shape: torch.Tensor, vertices: VertexSubset | None = None) -> torch.Tensor:
        """shape: (B, D) float latents (projected onto the sphere here). Returns verts (B, V, 3).

        vertices: optional ``vertex_subset(vertex_index)``: then only those vertices' rows of the
        last layer are computed and verts is (B, V', 3), equal to ``decode_shape(shape)[:,
        vertex_index]``; the last layer is the shape decoder's cost, so a quarter of the vertices
        costs about a quarter of it.
        """
        check_tensor(shape, "shape", ("B", self.config.latent_size), floating=True)
        *hidden, last = self.shape_net
        features = normalize(shape)
        for layer in hidden:
            features = layer(features)
        if vertices is None:
            base, mirror, offsets = self.base, self.mirror, last(features)
        else:
            rows = vertices.rows
            base, mirror = self.base.index_select(0, vertices.index), vertices.mirror
            offsets = nn.functional.linear(features, last.weight.index_select(0, rows), last.bias.index_select(0, rows))
        verts = self.config.bound * torch.tanh(base + offsets.reshape(shape.shape[0], -1, 3))
        if self.config.symmetric:
            flip = verts.new_tensor([1.0, 1.0, -1.0])
            verts = 0.5 * (verts + verts.index_select(1, mirror) * flip)
        return verts

    def vertex_subset(self, vertex_index: torch.Tensor) -> VertexSubset:
        """The ``VertexSubset`` of ``vertex_index`` (V',) int64 template vertices, a set that holds
        each one's mirror image (e.g. a subgrid of the cube, ``fit.fitter.subgrid_mesh``), checked
        and indexed once for every ``decode_shape`` that uses it."""
        check_tensor(vertex_index, "vertex_index", ("V",))
        if vertex_index.dtype != torch.int64:
            raise ValueError(f"vertex_index must be int64, got {vertex_index.dtype}")
        count, device = self.num_verts, vertex_index.device
        if vertex_index.numel() and (int(vertex_index.min()) < 0 or int(vertex_index.max()) >= count):
            raise ValueError(f"vertex_index must hold template vertices in [0, {count}), got values outside")
        position = torch.full((count,), -1, dtype=torch.int64, device=device)
        position[vertex_index] = torch.arange(vertex_index.numel(), device=device)
        mirrored = position[self.mirror.to(device).index_select(0, vertex_index)]
        if self.config.symmetric and bool((mirrored < 0).any()):
            raise ValueError("vertex_index must hold the mirror image of each of its vertices, got a set without")
        rows = (vertex_index[:, None] * 3 + torch.arange(3, device=device)).reshape(-1)
        return VertexSubset(vertex_index, rows, mirrored)

    def decode_texture(self, texture: torch.Tensor) -> torch.Tensor:
        """texture: (B, D) float latents (projected onto the sphere here). Returns (B, 6, T, T, 3)."""
        check_tensor(texture, "texture", ("B", self.config.latent_size), floating=True)
        batch, base, size = texture.shape[0], self.config.texture_base, self.config.texture_size
        x = self.texture_in(normalize(texture)).reshape(batch, self.config.texture_widths[0], base, 6 * base)
        x = torch.relu(x)
        upsample = False
        for layer in self.texture_net:
            if isinstance(layer, nn.Upsample):
                upsample = True  # folded into the convolution that follows
            elif upsample:
                x, upsample = upsampled_conv(x, layer.weight, layer.bias), False
            else:
                x = layer(x)
        x = torch.sigmoid(x)  # (B, 3, T, 6T)
        tiles = x.reshape(batch, 3, size, 6, size).permute(0, 3, 2, 4, 1)  # (B, 6, T(v), T(u), 3)
        if self.config.symmetric:
            # x and y tiles: v runs along z, so the mirror reverses rows; the z tiles swap.
            own = 0.5 * (tiles[:, :4] + tiles[:, :4].flip(2))
            side = 0.5 * (tiles[:, 4] + tiles[:, 5])
            tiles = torch.cat([own, side[:, None], side[:, None]], dim=1)
        return tiles

    def forward(self, shape: torch.Tensor, texture: torch.Tensor) -> Decoded:
        """shape, texture: (B, D) float latents (any norm > 0: projected onto the sphere here)."""
        if shape.shape[0] != texture.shape[0]:
            raise ValueError(
                f"shape and texture must have the same batch size, got {tuple(shape.shape)} and {tuple(texture.shape)}"
            )
        return Decoded(verts=self.decode_shape(shape), textures=self.decode_texture(texture))
