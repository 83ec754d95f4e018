import math

import pytest
import torch

from prior import composite, cube_template, interpolate, rasterize, render_mesh, sample_texture, silhouette
from prior.render.rasterize import Fragments

from tests.prior.test_rasterize import intrinsics, rotation_y


def _fragments(batch=1, dtype=torch.float64, grid=3, size=(16, 20)):
    t = cube_template(grid_size=grid)
    verts = (t.verts.to(dtype) * torch.tensor([1.0, 0.7, 1.5], dtype=dtype)) @ rotation_y(0.4, dtype).T
    verts = verts + torch.tensor([0.1, 0.0, 3.0], dtype=dtype)
    K = intrinsics(*size, dtype)[None].repeat(batch, 1, 1) * torch.tensor([0.6, 0.6, 1.0], dtype=dtype)[:, None]
    return t, verts[None].repeat(batch, 1, 1), K, rasterize(verts[None].repeat(batch, 1, 1), t.faces, K, size)


def reference_bilinear(textures, uv, tile, texture_index):
    """Per-pixel loop, clamping to border texel centres as documented."""
    out = torch.zeros(*uv.shape[:3], textures.shape[-1], dtype=textures.dtype)
    size = textures.shape[2]
    for b in range(uv.shape[0]):
        for i in range(uv.shape[1]):
            for j in range(uv.shape[2]):
                u, v = (uv[b, i, j].clamp(0.5 / size, 1 - 0.5 / size) * size - 0.5).unbind()
                x0, y0 = int(math.floor(u.detach())), int(math.floor(v.detach()))
                x1, y1 = min(x0 + 1, size - 1), min(y0 + 1, size - 1)
                fx, fy = u - x0, v - y0
                img = textures[texture_index[b], tile[b, i, j]]
                out[b, i, j] = (
                    img[y0, x0] * (1 - fx) * (1 - fy)
                    + img[y0, x1] * fx * (1 - fy)
                    + img[y1, x0] * (1 - fx) * fy
                    + img[y1, x1] * fx * fy
                )
    return out


def test_sample_texture_matches_loop_reference_forward_and_backward(generator):
    textures = torch.rand(2, 6, 5, 5, 3, generator=generator, dtype=torch.float64, requires_grad=True)
    uv = torch.rand(3, 4, 6, 2, generator=generator, dtype=torch.float64, requires_grad=True)
    tile = torch.randint(0, 6, (3, 4, 6), generator=generator)
    index = torch.tensor([1, 0, 1])
    ours = sample_texture(textures, uv, tile, index)
    theirs = reference_bilinear(textures, uv, tile, index)
    assert ours.shape == (3, 4, 6, 3)
    assert torch.allclose(ours, theirs)
    weights = torch.randn(ours.shape, generator=generator, dtype=torch.float64)
    g_ours = torch.autograd.grad((ours * weights).sum(), (textures, uv))
    g_theirs = torch.autograd.grad((theirs * weights).sum(), (textures, uv))
    for a, b in zip(g_ours, g_theirs):
        assert torch.allclose(a, b)


@pytest.mark.parametrize(
    "index, threads, groups",
    [
        ([0, 0, 1, 1], 2, 2),
        ([0, 1, 2, 3], 2, 2),
        ([0, 1, 0, 1], 2, 1),
        ([1, 1, 0, 0], 2, 1),
        ([0, 0, 1, 1], 1, 1),
        ([0, 1, 2, 3], 4, 4),
        ([0, 0, 0, 0], 2, 1),
    ],
)
def test_texture_groups_split_only_ordered_disjoint_blocks(index, threads, groups):
    from prior.render.shading import _texture_groups

    before = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        assert _texture_groups(torch.tensor(index), 4 if max(index) > 1 else 2) == groups
    finally:
        torch.set_num_threads(before)


def test_grouped_texture_lookup_equals_one_atlas_forward_and_backward(generator, monkeypatch):
    import prior.render.shading

    textures = torch.rand(4, 6, 8, 8, 3, generator=generator, dtype=torch.float64, requires_grad=True)
    uv = torch.rand(6, 5, 7, 2, generator=generator, dtype=torch.float64, requires_grad=True)
    tile = torch.randint(0, 6, (6, 5, 7), generator=generator)
    index = torch.tensor([0, 0, 1, 2, 3, 3])  # two ordered halves: textures 0-1 and 2-3
    weights = torch.randn(6, 5, 7, 3, generator=generator, dtype=torch.float64)
    results = []
    for groups in (2, 1):
        monkeypatch.setattr(prior.render.shading, "_texture_groups", lambda *args, groups=groups: groups)
        out = sample_texture(textures, uv, tile, index)
        results.append((out, *torch.autograd.grad((out * weights).sum(), (textures, uv))))
    for grouped, single in zip(*results):
        assert torch.allclose(grouped, single, atol=1e-12)
    assert results[0][1].abs().sum() > 0


def test_sample_texture_known_answer_and_gradcheck(generator):
    textures = torch.zeros(1, 6, 4, 4, 3, dtype=torch.float64)
    textures[0, 2, :, :, 1] = 1.0  # tile 2 is green
    textures[0, 3, 0, 0] = torch.tensor([1.0, 0.0, 0.0], dtype=torch.float64)
    uv = torch.tensor([[[[0.5, 0.5], [0.0, 0.0]]]], dtype=torch.float64)
    out = sample_texture(textures, uv, torch.tensor([[[2, 3]]]))
    assert torch.allclose(out[0, 0, 0], torch.tensor([0.0, 1.0, 0.0], dtype=torch.float64))
    assert torch.allclose(out[0, 0, 1], torch.tensor([1.0, 0.0, 0.0], dtype=torch.float64))  # no bleeding
    tex = torch.rand(1, 6, 4, 4, 3, generator=generator, dtype=torch.float64, requires_grad=True)
    uv = (0.15 + 0.7 * torch.rand(1, 3, 3, 2, generator=generator, dtype=torch.float64)).requires_grad_()
    tile = torch.randint(0, 6, (1, 3, 3), generator=generator)
    assert torch.autograd.gradcheck(lambda t, u: sample_texture(t, u, tile), (tex, uv), eps=1e-6, atol=1e-5)


def test_interpolate_known_answer_and_gradcheck():
    t, verts, K, fragments = _fragments()
    covered = fragments.covered
    # Interpolating camera-frame positions gives back points whose z is the depth.
    points = interpolate(verts[:, t.faces], fragments)
    assert points.shape == (1, 16, 20, 3)
    assert torch.allclose(points[..., 2][covered], fragments.depth[covered])
    assert bool((points[~(fragments.face_index >= 0)] == 0).all())
    attributes = torch.rand(t.num_faces, 3, 2, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(lambda a: interpolate(a, fragments), (attributes,), eps=1e-6, atol=1e-5)

    def through_verts(v):
        return interpolate(attributes.detach(), rasterize(v, t.faces, K, (16, 20)))

    assert torch.autograd.gradcheck(through_verts, (verts.clone().requires_grad_(),), eps=1e-6, atol=1e-5)


def test_render_mesh_textured_and_vertex_coloured():
    t, verts, K, _ = _fragments(batch=2, grid=4)
    textures = torch.zeros(1, 6, 8, 8, 3, dtype=torch.float64)
    textures[..., 0] = 1.0
    out = render_mesh(
        verts,
        t.faces,
        K,
        (16, 20),
        textures=textures,
        face_uvs=t.face_uvs,
        face_tiles=t.face_tiles,
        texture_index=torch.tensor([0, 0]),
        background=torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64),
    )
    assert out.rgb.shape == (2, 16, 20, 3) and out.alpha.shape == (2, 16, 20) and out.depth.shape == (2, 16, 20)
    assert torch.allclose(out.rgb[..., 0], out.alpha)  # red texture over blue background
    assert torch.allclose(out.rgb[..., 2], 1 - out.alpha)
    colours = torch.full_like(verts, 0.25)
    out2 = render_mesh(verts, t.faces, K, (16, 20), vertex_colors=colours)
    assert torch.allclose(out2.rgb, 0.25 * out2.alpha[..., None].expand(-1, -1, -1, 3))
    assert torch.equal(out.depth, out2.depth)


def test_render_gradients_reach_vertices_and_textures(generator):
    t, verts, K, _ = _fragments(grid=3)
    textures = torch.rand(1, 6, 4, 4, 3, generator=generator, dtype=torch.float64, requires_grad=True)
    v = verts.clone().requires_grad_()
    out = render_mesh(v, t.faces, K, (16, 20), textures=textures, face_uvs=t.face_uvs, face_tiles=t.face_tiles)
    grad_v, grad_t = torch.autograd.grad(out.rgb.sum(), (v, textures))
    assert grad_v.abs().sum() > 0 and grad_t.abs().sum() > 0


def test_silhouette_and_composite():
    fragments = Fragments(
        face_index=torch.zeros(1, 1, 3, dtype=torch.long),
        bary=torch.zeros(1, 1, 3, 3),
        depth=torch.zeros(1, 1, 3),
        covered=torch.tensor([[[True, False, True]]]),
        signed_distance=torch.tensor([[[0.0, -math.inf, math.inf]]]),
    )
    assert torch.allclose(silhouette(fragments, 0.5), torch.tensor([[[0.5, 0.0, 1.0]]]))
    colours = torch.ones(1, 1, 3, 3)
    assert torch.allclose(
        composite(colours, torch.tensor([[[0.5, 0.0, 1.0]]]), 0.2)[0, 0, :, 0], torch.tensor([0.6, 0.2, 1.0])
    )


@pytest.mark.parametrize(
    "call, match",
    [
        (
            lambda: sample_texture(
                torch.zeros(1, 6, 4, 4, 3), torch.zeros(2, 3, 3, 2), torch.zeros(2, 3, 3, dtype=torch.long)
            ),
            r"textures must be \(2, tiles, T, T, C\)",
        ),
        (
            lambda: sample_texture(
                torch.zeros(1, 6, 4, 4, 3), torch.zeros(1, 3, 3), torch.zeros(1, 3, 3, dtype=torch.long)
            ),
            r"uv must be \(B, H, W, 2\)",
        ),
        (
            lambda: sample_texture(
                torch.zeros(1, 6, 4, 4, 3),
                torch.zeros(1, 3, 3, 2),
                torch.zeros(1, 3, 3, dtype=torch.long),
                torch.tensor([3]),
            ),
            "texture_index must be in",
        ),
        (lambda: silhouette(None, 0.0), "sigma must be positive"),
        (lambda: interpolate(torch.zeros(5, 3), _fragments()[3]), r"attributes must be \(1, F, 3, C\)"),
    ],
)
def test_shading_bad_input(call, match):
    with pytest.raises(ValueError, match=match):
        call()


def test_render_mesh_needs_exactly_one_colour_source():
    t, verts, K, _ = _fragments()
    with pytest.raises(ValueError, match="exactly one"):
        render_mesh(verts, t.faces, K, (16, 20))
    with pytest.raises(ValueError, match="face_uvs"):
        render_mesh(verts, t.faces, K, (16, 20), textures=torch.zeros(1, 6, 4, 4, 3, dtype=torch.float64))


def test_render_mesh_with_no_faces_returns_empty_buffers():
    from prior import render_mesh

    verts = torch.rand(2, 4, 3) + torch.tensor([0.0, 0.0, 2.0])
    K = torch.tensor([[50.0, 0, 8], [0, 50.0, 8], [0, 0, 1]]).expand(2, 3, 3)
    out = render_mesh(
        verts, torch.zeros(0, 3, dtype=torch.long), K, (16, 16), vertex_colors=torch.ones(2, 4, 3), background=0.5
    )
    assert out.rgb.shape == (2, 16, 16, 3) and torch.all(out.rgb == 0.5)
    assert torch.all(out.alpha == 0) and torch.all(out.depth == 0)
