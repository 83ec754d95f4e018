"""The cube-grid mesh template that the decoder deforms into cars.

The surface of a G x G x G grid of points on the cube [-s, s]^3 (s = ``half_size``): every grid
point with at least one index on the border, G^3 - (G-2)^3 vertices, 6 * (G-1)^2 * 2 triangles.
Edge and corner vertices are shared by the cube faces that meet there, so the surface is
watertight; triangles are wound counter-clockwise seen from outside (outward normals).

Texture layout: one T x T RGB texture per cube face ("tile"), six in all, tile index
``axis * 2 + side`` with axis 0/1/2 = x/y/z and side 0/1 = negative/positive. A tile's (u, v)
run along the two remaining axes in increasing order (for the x tiles: u along y, v along z;
for y tiles: u along x, v along z; for z tiles: u along x, v along y), in [0, 1]. Because a
shared vertex has a different (u, v) in each tile, UVs are given per face corner.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch


@dataclass(frozen=True)
class MeshTemplate:
    """A template mesh with its texture layout.

    verts: (V, 3) float32, object frame, half-size ``half_size``.
    faces: (F, 3) int64 vertex indices, outward (counter-clockwise from outside) winding.
    face_uvs: (F, 3, 2) float32 per-corner texture coordinates in [0, 1] within the tile.
    face_tiles: (F,) int64 tile (cube face) index in [0, 6).
    """

    verts: torch.Tensor
    faces: torch.Tensor
    face_uvs: torch.Tensor
    face_tiles: torch.Tensor
    grid_size: int
    texture_size: int

    @property
    def num_verts(self) -> int:
        return int(self.verts.shape[0])

    @property
    def num_faces(self) -> int:
        return int(self.faces.shape[0])


def cube_template(grid_size: int = 17, texture_size: int = 128, half_size: float = 0.5) -> MeshTemplate:
    """Build the cube-grid template.

    >>> t = cube_template()
    >>> t.num_verts, t.num_faces
    (1538, 3072)
    """
    if int(grid_size) != grid_size or grid_size < 2:
        raise ValueError(f"grid_size must be an int >= 2, got {grid_size!r}")
    if int(texture_size) != texture_size or texture_size < 1:
        raise ValueError(f"texture_size must be a positive int, got {texture_size!r}")
    if not half_size > 0:
        raise ValueError(f"half_size must be positive, got {half_size!r}")
    grid = int(grid_size)
    idx = torch.arange(grid)
    i, j, k = torch.meshgrid(idx, idx, idx, indexing="ij")
    on_surface = (i == 0) | (i == grid - 1) | (j == 0) | (j == grid - 1) | (k == 0) | (k == grid - 1)
    vertex_id = torch.full((grid, grid, grid), -1, dtype=torch.long)
    vertex_id[on_surface] = torch.arange(int(on_surface.sum()))
    coords = torch.stack([i, j, k], dim=-1)[on_surface].to(torch.float32)
    verts = (coords / (grid - 1) * 2.0 - 1.0) * half_size

    faces, uvs, tiles = [], [], []
    a, b = torch.meshgrid(torch.arange(grid - 1), torch.arange(grid - 1), indexing="ij")
    a, b = a.reshape(-1), b.reshape(-1)
    for axis in range(3):
        in_plane = [d for d in range(3) if d != axis]
        for side in range(2):
            fixed = 0 if side == 0 else grid - 1

            def vid(ua: torch.Tensor, vb: torch.Tensor) -> torch.Tensor:
                index = [None, None, None]
                index[axis] = torch.full_like(ua, fixed)
                index[in_plane[0]] = ua
                index[in_plane[1]] = vb
                return vertex_id[index[0], index[1], index[2]]

            corners = [(a, b), (a + 1, b), (a + 1, b + 1), (a, b + 1)]
            quad = torch.stack([vid(u, v) for u, v in corners], dim=1)
            quad_uv = torch.stack([torch.stack([u, v], dim=-1).float() / (grid - 1) for u, v in corners], dim=1)
            tri = torch.cat([quad[:, [0, 1, 2]], quad[:, [0, 2, 3]]])
            tri_uv = torch.cat([quad_uv[:, [0, 1, 2]], quad_uv[:, [0, 2, 3]]])
            # (u, v) then the fixed axis is right-handed for some tiles and left-handed for the
            # others; flip the winding where the normal would point inwards.
            outward = 1.0 if side == 1 else -1.0
            p = verts[tri]
            normal = torch.linalg.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
            flip = normal[:, axis] * outward < 0
            tri[flip] = tri[flip][:, [0, 2, 1]]
            tri_uv[flip] = tri_uv[flip][:, [0, 2, 1]]
            faces.append(tri)
            uvs.append(tri_uv)
            tiles.append(torch.full((tri.shape[0],), axis * 2 + side, dtype=torch.long))
    return MeshTemplate(
        verts=verts,
        faces=torch.cat(faces),
        face_uvs=torch.cat(uvs),
        face_tiles=torch.cat(tiles),
        grid_size=grid,
        texture_size=int(texture_size),
    )


def grid_coordinates(template: MeshTemplate) -> torch.Tensor:
    """(V, 3) int64: each vertex's integer position on the template's own grid, 0..G-1 an axis."""
    steps = template.grid_size - 1
    # Template vertices lie on an exact grid; rounding makes the coordinates exact.
    return torch.round((template.verts / template.verts.abs().max() + 1) * steps / 2).long()


def find_vertices(template: MeshTemplate, coords: torch.Tensor, missing: str) -> torch.Tensor:
    """(M,) int64: the template vertex at each of ``coords (M, 3)``, integer positions on its grid
    (``grid_coordinates``); ``ValueError(missing)`` when one is not a vertex."""
    grid = template.grid_size

    def keys(c: torch.Tensor) -> torch.Tensor:
        return (c[:, 0] * grid + c[:, 1]) * grid + c[:, 2]

    known, wanted = keys(grid_coordinates(template)), keys(coords)
    order = torch.argsort(known)
    index = order[torch.searchsorted(known[order], wanted).clamp(max=len(order) - 1)]
    if not torch.equal(known[index], wanted):
        raise ValueError(missing)
    return index


def subgrid_index(fine: MeshTemplate, coarse: MeshTemplate) -> torch.Tensor:
    """(V_coarse,) int64: the vertex of ``fine`` at each vertex of ``coarse``, a template of the
    same cube whose grid lines are every k-th of ``fine``'s (``(G_fine - 1) = k (G_coarse - 1)``).

    Deformed verts of the fine template, indexed by it, are a coarser mesh of the same surface
    that the coarse template's faces, UVs and tiles describe: a level of detail for small renders.

    >>> fine, coarse = cube_template(5), cube_template(3)
    >>> index = subgrid_index(fine, coarse)
    >>> index.shape, bool(torch.equal(fine.verts[index], coarse.verts))
    (torch.Size([26]), True)
    """
    steps_fine, steps_coarse = fine.grid_size - 1, coarse.grid_size - 1
    if steps_fine % steps_coarse:
        raise ValueError(
            "coarse.grid_size - 1 must divide fine.grid_size - 1, "
            f"got grid sizes {coarse.grid_size} and {fine.grid_size}"
        )
    if not torch.isclose(coarse.verts.abs().max(), fine.verts.abs().max()):
        raise ValueError("fine and coarse must be templates of the same cube (half_size)")
    coords = grid_coordinates(coarse) * (steps_fine // steps_coarse)
    return find_vertices(fine, coords, "coarse's vertices are not on fine's grid")
