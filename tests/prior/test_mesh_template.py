import pytest
import torch

from prior import cube_template, subgrid_index


def _edge_counts(faces):
    edges = torch.cat([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    edges = torch.sort(edges, dim=1).values
    _, counts = torch.unique(edges, dim=0, return_counts=True)
    return counts


def test_default_template_has_the_documented_size():
    t = cube_template()
    assert t.num_verts == 1538 == 17**3 - 15**3
    assert t.num_faces == 3072 == 6 * 16 * 16 * 2
    assert t.verts.shape == (1538, 3) and t.verts.dtype == torch.float32
    assert t.faces.shape == (3072, 3) and t.faces.dtype == torch.int64
    assert t.face_uvs.shape == (3072, 3, 2)
    assert t.face_tiles.shape == (3072,)


@pytest.mark.parametrize("grid", [2, 3, 17])
def test_template_is_watertight_with_shared_vertices(grid):
    t = cube_template(grid_size=grid)
    assert t.num_verts == grid**3 - (grid - 2) ** 3
    counts = _edge_counts(t.faces)
    assert bool((counts == 2).all()), "every edge must join exactly two faces"
    # Shared edge/corner vertices: no two vertices at the same position.
    assert torch.unique(t.verts, dim=0).shape[0] == t.num_verts
    assert int(t.faces.max()) == t.num_verts - 1


def test_winding_is_outward():
    t = cube_template(grid_size=5, half_size=0.5)
    p = t.verts[t.faces]
    normals = torch.linalg.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
    centroids = p.mean(1)
    assert bool(((normals * centroids).sum(1) > 0).all())
    volume = (p[:, 0] * torch.linalg.cross(p[:, 1], p[:, 2])).sum() / 6
    assert volume.item() == pytest.approx(1.0, rel=1e-5)


def test_uv_layout_is_per_tile_and_in_range():
    t = cube_template(grid_size=4, texture_size=32)
    assert t.texture_size == 32
    assert float(t.face_uvs.min()) == 0.0 and float(t.face_uvs.max()) == 1.0
    assert sorted(torch.unique(t.face_tiles).tolist()) == [0, 1, 2, 3, 4, 5]
    # Tile index = axis * 2 + side: the +x tile sits at x = +half_size.
    xs = t.verts[t.faces[t.face_tiles == 1]][..., 0]
    assert bool((xs == 0.5).all())
    # Within a tile, u runs along y for x tiles.
    corners = t.faces[t.face_tiles == 1]
    assert torch.allclose(t.face_uvs[t.face_tiles == 1][..., 0], t.verts[corners][..., 1] + 0.5)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"grid_size": 1}, "grid_size"),
        ({"grid_size": 2.5}, "grid_size"),
        ({"texture_size": 0}, "texture_size"),
        ({"half_size": -1.0}, "half_size"),
    ],
)
def test_bad_parameters_raise(kwargs, match):
    with pytest.raises(ValueError, match=match):
        cube_template(**kwargs)


def test_subgrid_index_picks_the_coarse_grid_and_its_faces_draw_the_same_surface():
    fine, coarse = cube_template(17), cube_template(9)
    index = subgrid_index(fine, coarse)
    assert index.shape == (coarse.num_verts,) and len(set(index.tolist())) == coarse.num_verts
    assert torch.equal(fine.verts[index], coarse.verts)
    # The same deformation, indexed: coarse faces over the fine mesh's own (deformed) vertices.
    bent = fine.verts * (1 + 0.2 * torch.sin(3 * fine.verts[:, :1]))
    assert torch.equal(bent[index], coarse.verts * (1 + 0.2 * torch.sin(3 * coarse.verts[:, :1])))


@pytest.mark.parametrize(
    "fine, coarse, match",
    [(17, 6, "must divide"), (9, 9, None), (5, 3, None)],
)
def test_subgrid_index_grid_sizes(fine, coarse, match):
    if match is None:
        index = subgrid_index(cube_template(fine), cube_template(coarse))
        assert index.max() < cube_template(fine).num_verts
    else:
        with pytest.raises(ValueError, match=match):
            subgrid_index(cube_template(fine), cube_template(coarse))


def test_subgrid_index_needs_the_same_cube():
    with pytest.raises(ValueError, match="same cube"):
        subgrid_index(cube_template(5), cube_template(3, half_size=1.0))
