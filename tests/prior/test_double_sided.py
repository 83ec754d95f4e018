"""The double-sided rasteriser path on open and inside-out meshes (real car models are both)."""

import numpy as np
import pytest
import torch

from prior import RasterSettings, cube_template, rasterize, silhouette

from tests.prior.test_rasterize import assert_iou_gradient_matches_finite_differences, intrinsics, rotation_y

DOUBLE = RasterSettings(double_sided=True)

pytestmark = pytest.mark.usefixtures("selection_path")  # every test on both selection paths


def open_box(grid=5, dtype=torch.float64, angle=0.4, distance=5.0, inside_out=False, drop_side=4):
    """The cube template with the faces of one side removed, posed in front of the camera."""
    t = cube_template(grid_size=grid)
    faces = t.faces[t.face_tiles != drop_side]
    if inside_out:
        faces = faces[:, [0, 2, 1]]
    verts = (t.verts.to(dtype) * torch.tensor([1.6, 0.8, 1.2], dtype=dtype)) @ rotation_y(angle, dtype).T
    return verts[None] + torch.tensor([0.0, 0.1, distance], dtype=dtype), faces


def test_matches_pyrender_on_open_and_inside_out_meshes():
    from data_tools.offscreen import OffscreenRenderer

    height, width = 48, 64
    K = intrinsics(height, width)
    with OffscreenRenderer((height, width)) as renderer:
        for angle, inside_out, drop in (
            (0.4, False, 4),
            (2.5, True, 4),
            (0.8, False, 1),
            (1.2, True, 3),
            (0.4, True, 4),
        ):
            verts, faces = open_box(angle=angle, inside_out=inside_out, drop_side=drop)
            theirs = renderer.render_mesh(verts[0].numpy(), faces.numpy(), K.numpy(), depth_only=True).depth
            fragments = rasterize(verts, faces, K[None], (height, width), DOUBLE)
            ours = fragments.covered[0].numpy()
            seen = theirs > 0
            assert (ours & seen).sum() / (ours | seen).sum() >= 0.99
            both = ours & seen
            relative = np.abs(fragments.depth[0].numpy()[both] - theirs[both]) / theirs[both]
            assert relative.max() <= 1e-3
            if not inside_out:  # single-sided, the open side facing the camera is a hole
                culled = rasterize(verts, faces, K[None], (height, width)).covered[0].numpy()
                assert culled.sum() < 0.8 * seen.sum()


def test_closed_mesh_is_the_same_either_way(generator):
    t = cube_template(grid_size=5)
    verts = (t.verts.double() * torch.tensor([1.4, 0.7, 1.1], dtype=torch.float64))[None] @ rotation_y(
        0.9
    ).T + torch.tensor([0.0, 0.0, 5.0], dtype=torch.float64)
    K = intrinsics(30, 40)[None]
    single = rasterize(verts, t.faces, K, (30, 40))
    double = rasterize(verts, t.faces, K, (30, 40), DOUBLE)
    assert torch.equal(single.covered, double.covered)
    assert torch.allclose(single.depth, double.depth)
    assert torch.allclose(single.signed_distance, double.signed_distance)


def test_boundary_edges_are_silhouette_edges():
    # A single quad seen from its back: double-sided it is drawn, with a soft border all round.
    quad = torch.tensor([[[-0.5, -0.5, 3.0], [0.5, -0.5, 3.0], [0.5, 0.5, 3.0], [-0.5, 0.5, 3.0]]], dtype=torch.float64)
    faces = torch.tensor([[0, 1, 2], [0, 2, 3]])
    K = intrinsics(24, 24)[None]
    for winding in (faces, faces[:, [0, 2, 1]]):
        fragments = rasterize(quad, winding, K, (24, 24), DOUBLE)
        alpha = silhouette(fragments, 0.5)[0]
        assert fragments.covered.sum() > 50
        soft = (alpha > 0.02) & (alpha < 0.98)
        rows, cols = torch.nonzero(soft, as_tuple=True)
        # The soft band runs along all four sides of the quad's image.
        assert rows.min() < rows.float().mean() - 3 and rows.max() > rows.float().mean() + 3
        assert cols.min() < cols.float().mean() - 3 and cols.max() > cols.float().mean() + 3


def test_gradcheck_double_sided_open_mesh():
    verts, faces = open_box(grid=3, angle=0.6, distance=4.0, inside_out=True)
    K = intrinsics(10, 12)[None]
    settings = RasterSettings(sigma=0.8, double_sided=True)
    base = rasterize(verts, faces, K, (10, 12), settings)
    assert base.covered.sum() > 10

    v = verts.clone().requires_grad_()
    assert torch.autograd.gradcheck(
        lambda x: rasterize(x, faces, K, (10, 12), settings).depth, (v,), eps=1e-6, atol=1e-5
    )
    assert torch.autograd.gradcheck(
        lambda x: silhouette(rasterize(x, faces, K, (10, 12), settings), 0.8), (v,), eps=1e-6, atol=1e-5
    )


def test_finite_difference_of_iou_loss_double_sided():
    verts, faces = open_box(grid=6, angle=0.5, inside_out=True)
    assert_iou_gradient_matches_finite_differences(
        verts, faces, intrinsics(40, 56)[None], (40, 56), RasterSettings(sigma=1.0, double_sided=True)
    )
