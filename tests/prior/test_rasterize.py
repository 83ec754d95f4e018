import math

import numpy as np
import pytest
import torch

from prior import RasterSettings, cube_template, face_neighbours, rasterize, silhouette
from prior.render.camera import project

from tests.prior.reference import reference_rasterize

pytestmark = pytest.mark.usefixtures("selection_path")  # every test on both selection paths


def rotation_y(angle, dtype=torch.float64):
    c, s = math.cos(angle), math.sin(angle)
    return torch.tensor([[c, 0, s], [0, 1, 0], [-s, 0, c]], dtype=dtype)


def posed_mesh(generator, grid=4, deform=0.0, dtype=torch.float64, distance=4.0):
    t = cube_template(grid_size=grid)
    verts = t.verts.to(dtype) * torch.tensor([1.0, 0.6, 1.8], dtype=dtype)
    if deform:
        verts = verts * (1 + deform * torch.rand(verts.shape, generator=generator, dtype=dtype))
    angle = float(torch.rand((), generator=generator)) * 2 * math.pi
    shift = (torch.rand(3, generator=generator, dtype=dtype) - 0.5) * torch.tensor([0.8, 0.4, 1.0], dtype=dtype)
    verts = verts @ rotation_y(angle, dtype).T + shift + torch.tensor([0.0, 0.0, distance], dtype=dtype)
    return verts, t.faces


def intrinsics(height, width, dtype=torch.float64):
    return torch.tensor(
        [[0.9 * width, 0, (width - 1) / 2 + 1.3], [0, 1.1 * width, (height - 1) / 2 - 0.7], [0, 0, 1]], dtype=dtype
    )


@pytest.mark.parametrize("grid, deform", [(17, 0.0), (17, 0.3), (9, 0.5)])
def test_matches_pyrender_osmesa(generator, grid, deform):
    from data_tools.offscreen import OffscreenRenderer

    height, width = 60, 92
    K = intrinsics(height, width)
    with OffscreenRenderer((height, width)) as renderer:
        for _ in range(3):
            verts, faces = posed_mesh(generator, grid, deform)
            theirs = renderer.render_mesh(
                verts.numpy(), faces.numpy(), K.numpy(), depth_only=True, double_sided=False
            ).depth
            fragments = rasterize(verts[None], faces, K[None], (height, width))
            ours = fragments.covered[0].numpy()
            seen = theirs > 0
            iou = (ours & seen).sum() / (ours | seen).sum()
            assert iou >= 0.99
            both = ours & seen
            relative = np.abs(fragments.depth[0].numpy()[both] - theirs[both]) / theirs[both]
            assert relative.max() <= 1e-3


def test_matches_slow_reference_forward_and_backward(generator):
    height, width = 20, 28
    K = intrinsics(height, width)[None].repeat(2, 1, 1)
    meshes = [posed_mesh(generator, grid=3, deform=0.2) for _ in range(2)]
    faces = meshes[0][1]
    verts = torch.stack([m[0] for m in meshes]).requires_grad_()
    settings = RasterSettings(sigma=0.7)
    fragments = rasterize(verts, faces, K, (height, width), settings)
    ref_depth, ref_signed = reference_rasterize(verts, faces, K, (height, width), settings.radius)
    assert torch.equal(fragments.covered, ref_depth.detach() > 0)
    assert torch.allclose(fragments.depth, ref_depth, atol=1e-9)
    finite = torch.isfinite(ref_signed)
    assert torch.equal(finite, torch.isfinite(fragments.signed_distance))
    assert torch.allclose(fragments.signed_distance[finite], ref_signed[finite], atol=1e-9)
    assert int(finite.sum()) > 20
    weights = torch.randn(fragments.depth.shape, generator=generator, dtype=torch.float64)
    ours = torch.autograd.grad(((fragments.depth + silhouette(fragments, 0.7)) * weights).sum(), verts)[0]
    ref_alpha = torch.sigmoid(ref_signed / 0.7)
    theirs = torch.autograd.grad(((ref_depth + ref_alpha) * weights).sum(), verts)[0]
    assert torch.allclose(ours, theirs, atol=1e-8)
    assert ours.abs().sum() > 0


def test_faces_larger_than_any_tile_match_the_reference(generator):
    # A coarse box close to the camera: faces span up to ~40 pixel centres, so the coverage
    # test uses every tile shape and the pair-by-pair path for the faces beyond 16 x 16.
    height, width = 48, 64
    K = intrinsics(height, width)[None]
    verts, faces = posed_mesh(generator, grid=2, deform=0.1, distance=3.0)
    fragments = rasterize(verts[None], faces, K, (height, width))
    ref_depth, _ = reference_rasterize(verts[None], faces, K, (height, width), RasterSettings().radius)
    uv = project(verts[None], K)[0]
    corners = uv[faces]  # (F, 3, 2)
    spans = corners.amax(1) - corners.amin(1)
    assert float(spans.max()) > 17
    assert torch.equal(fragments.covered, ref_depth > 0)
    assert torch.allclose(fragments.depth, ref_depth, atol=1e-9)
    assert int(fragments.covered.sum()) > 500


def _small_scene(generator):
    verts, faces = posed_mesh(generator, grid=2, deform=0.1, distance=3.0)
    height, width = 14, 18
    return (
        verts[None],
        faces,
        intrinsics(height, width)[None] * torch.tensor([0.5, 0.5, 1.0], dtype=torch.float64)[:, None],
        (height, width),
    )


def test_gradcheck_depth_and_silhouette(generator):
    # On the numba path this checks the compiled recompute's hand-written backward.
    verts, faces, K, size = _small_scene(generator)
    settings = RasterSettings(sigma=0.8)
    base = rasterize(verts, faces, K, size, settings)
    assert base.covered.sum() > 10 and torch.isfinite(base.signed_distance).sum() > 10

    def depth(v):
        return rasterize(v, faces, K, size, settings).depth

    def alpha(v):
        return silhouette(rasterize(v, faces, K, size, settings), settings.sigma)

    v = verts.clone().requires_grad_()
    assert torch.autograd.gradcheck(depth, (v,), eps=1e-6, atol=1e-5)
    assert torch.autograd.gradcheck(alpha, (v,), eps=1e-6, atol=1e-5)

    def depth_wrt_K(top_rows):
        return rasterize(verts, faces, torch.cat([top_rows, K[:, 2:]], 1), size, settings).depth

    assert torch.autograd.gradcheck(depth_wrt_K, (K[:, :2].clone().requires_grad_(),), eps=1e-6, atol=1e-5)


def test_silhouette_gradient_is_signed_at_the_boundary(generator):
    verts, faces, K, size = _small_scene(generator)
    shift = torch.zeros(1, 1, 3, dtype=torch.float64, requires_grad=True)
    fragments = rasterize(verts + shift, faces, K, size)
    alpha = silhouette(fragments, 0.5)
    # Pixels in the soft band right of the object's centre gain coverage as it moves right.
    centre_u = project(verts, K)[0, :, 0].mean()
    band = torch.isfinite(fragments.signed_distance) & (torch.arange(size[1], dtype=torch.float64) > centre_u + 2)
    assert band.sum() > 0
    grad = torch.autograd.grad((alpha * band).sum(), shift)[0]
    assert grad[0, 0, 0] > 0
    # Moving towards the camera grows the silhouette: coverage rises everywhere in the band.
    band_all = torch.isfinite(fragments.signed_distance)
    grad = torch.autograd.grad((silhouette(rasterize(verts + shift, faces, K, size), 0.5) * band_all).sum(), shift)[0]
    assert grad[0, 0, 2] < 0


def assert_iou_gradient_matches_finite_differences(verts, faces, K, size, settings):
    """Central differences of the 1 - IoU loss against a fixed target, for an offset of the mesh."""
    target = silhouette(rasterize(verts, faces, K, size, settings), settings.sigma).detach()

    def loss(offset):
        alpha = silhouette(rasterize(verts + offset, faces, K, size, settings), settings.sigma)
        return 1 - (alpha * target).sum() / (alpha + target - alpha * target).sum()

    start = torch.tensor([0.15, -0.05, 0.2], dtype=torch.float64)
    for axis in range(3):
        offset = start.clone().requires_grad_()
        analytic = torch.autograd.grad(loss(offset), offset)[0][axis].item()
        step = torch.zeros(3, dtype=torch.float64)
        step[axis] = 0.01
        numeric = ((loss(start + step) - loss(start - step)) / 0.02).item()
        assert math.copysign(1, analytic) == math.copysign(1, numeric)
        assert abs(analytic - numeric) <= 0.2 * abs(numeric)


def test_finite_difference_of_iou_loss_matches_autograd(generator):
    t = cube_template(grid_size=6)
    verts = (t.verts.double() * torch.tensor([1.2, 0.8, 1.6], dtype=torch.float64))[None] @ rotation_y(
        0.5
    ).T + torch.tensor([0.0, 0.0, 5.0], dtype=torch.float64)
    assert_iou_gradient_matches_finite_differences(
        verts, t.faces, intrinsics(40, 56)[None], (40, 56), RasterSettings(sigma=1.0)
    )


def test_recovers_translation_and_scale_from_silhouette_and_depth():
    height, width = 48, 64
    t = cube_template(grid_size=8)
    base = t.verts[None] * torch.tensor([1.6, 1.5, 3.9]) @ rotation_y(0.6, torch.float32).T
    K = intrinsics(height, width, torch.float32)[None] * torch.tensor([0.12, 0.12, 1.0])[:, None]
    true_shift, true_scale = torch.tensor([0.3, 0.2, 12.0]), 1.1
    settings = RasterSettings(sigma=0.7)
    target = rasterize(base * true_scale + true_shift, t.faces, K, (height, width), settings)
    target_alpha = target.covered.float()
    shift = torch.tensor([-0.4, -0.1, 13.5], requires_grad=True)
    log_scale = torch.tensor(math.log(0.85), requires_grad=True)
    optimiser = torch.optim.Adam([shift, log_scale], lr=0.05)
    for _ in range(100):
        fragments = rasterize(base * log_scale.exp() + shift, t.faces, K, (height, width), settings)
        alpha = silhouette(fragments, settings.sigma)
        iou_loss = 1 - (alpha * target_alpha).sum() / (alpha + target_alpha - alpha * target_alpha).sum()
        both = fragments.covered & target.covered
        depth_loss = (fragments.depth - target.depth)[both].abs().mean() if both.any() else alpha.sum() * 0
        optimiser.zero_grad()
        (iou_loss + 0.1 * depth_loss).backward()
        optimiser.step()
    final = rasterize(base * log_scale.exp() + shift, t.faces, K, (height, width), settings).covered
    iou = (final & target.covered).sum() / (final | target.covered).sum()
    assert iou >= 0.95


def test_near_plane_culls_whole_faces(generator):
    verts, faces, K, size = _small_scene(generator)
    behind = verts - torch.tensor([0.0, 0.0, 10.0], dtype=torch.float64)
    fragments = rasterize(behind, faces, K, size)
    assert not fragments.covered.any()
    assert bool((fragments.depth == 0).all())
    assert bool((silhouette(fragments, 0.5) == 0).all())


def test_empty_image_is_background():
    t = cube_template(grid_size=2)
    K = intrinsics(8, 8)[None]
    fragments = rasterize(
        t.verts.double()[None] + torch.tensor([50.0, 0.0, 5.0], dtype=torch.float64),
        t.faces,
        K,
        (8, 8),
        RasterSettings(background_depth=-1.0),
    )
    assert fragments.face_index.shape == (1, 8, 8) and bool((fragments.face_index == -1).all())
    assert bool((fragments.depth == -1).all())
    assert fragments.bary.shape == (1, 8, 8, 3)


def test_face_neighbours_of_the_template():
    t = cube_template(grid_size=3)
    neighbours = face_neighbours(t.faces)
    assert bool((neighbours >= 0).all())
    faces = t.faces
    for f in (0, 7, 40):
        for k in range(3):
            g = int(neighbours[f, k])
            edge = {int(faces[f, k]), int(faces[f, (k + 1) % 3])}
            assert edge <= set(faces[g].tolist()) and g != f


@pytest.mark.parametrize(
    "verts, faces, K, size, match",
    [
        (
            torch.zeros(2, 5),
            torch.zeros(1, 3, dtype=torch.long),
            torch.eye(3)[None],
            (4, 4),
            r"verts must be \(B, V, 3\), got \(2, 5\)",
        ),
        (
            torch.full((1, 3, 3), float("nan")),
            torch.zeros(1, 3, dtype=torch.long),
            torch.eye(3)[None],
            (4, 4),
            "verts must be finite",
        ),
        (
            torch.ones(1, 3, 3),
            torch.tensor([[0, 1, 3]]),
            torch.eye(3)[None],
            (4, 4),
            r"faces must index vertices in \[0, 2\]",
        ),
        (
            torch.ones(1, 3, 3),
            torch.tensor([[0.0, 1, 2]]),
            torch.eye(3)[None],
            (4, 4),
            "faces must be an integer tensor",
        ),
        (torch.ones(0, 3, 3), torch.tensor([[0, 1, 2]]), torch.eye(3)[None][:0], (4, 4), "empty batch"),
        (torch.ones(1, 3, 3), torch.tensor([[0, 1, 2]]), torch.zeros(1, 3, 3), (4, 4), "K must have last row"),
        (
            torch.ones(1, 3, 3),
            torch.tensor([[0, 1, 2]]),
            torch.diag(torch.tensor([1.0, 0.0, 1.0]))[None],
            (4, 4),
            "K must be invertible",
        ),
        (
            torch.ones(1, 3, 3),
            torch.tensor([[0, 1, 2]]),
            torch.eye(3)[None].repeat(2, 1, 1),
            (4, 4),
            r"K must be \(B, 3, 3\) with B=1",
        ),
        (torch.ones(1, 3, 3), torch.tensor([[0, 1, 2]]), torch.eye(3)[None], (0, 4), "image_size"),
    ],
)
def test_bad_input_raises(verts, faces, K, size, match):
    with pytest.raises(ValueError, match=match):
        rasterize(verts, faces, K, size)


def test_a_face_seen_edge_on_keeps_every_gradient_finite():
    """A triangle in a plane through the camera centre projects to a line; rounding let one pass
    the candidates' area test with zero area in the weight planes, whose inf then turned the
    whole batch's backward into NaN (found fitting a synth-kitti frame)."""
    edge_on = [
        [0.7515179514884949, 0.16515882313251495, 10.010285377502441],
        [-0.3371313810348511, -0.0722365602850914, 10.017477989196777],
        [-0.041066743433475494, -0.00818624161183834, 6.018171787261963],
    ]
    visible = [[-1.0, -1.0, 9.0], [1.0, -1.0, 9.0], [0.0, 1.0, 9.0]]
    verts = torch.tensor([edge_on + visible], requires_grad=True)
    faces = torch.tensor([[0, 1, 2], [3, 5, 4]])
    K = torch.tensor([[[60.0, 0, 31.5], [0, 60, 31.5], [0, 0, 1]]])
    fragments = rasterize(verts, faces, K, (64, 64), RasterSettings(double_sided=True))
    assert fragments.covered.any()
    (fragments.depth.sum() + fragments.bary.sum() + fragments.signed_distance.clamp(-3, 3).sum()).backward()
    assert torch.isfinite(verts.grad).all()
    assert verts.grad[0, 3:].abs().sum() > 0  # the visible face still gets its gradient
