"""The compiled selection step (numba) against the vectorised PyTorch one: equal fragments."""

import dataclasses
import math

import pytest
import torch

from prior import RasterSettings, cube_template, rasterize

from tests.prior.test_rasterize import intrinsics, posed_mesh


def _fields(fragments):
    return {field.name: getattr(fragments, field.name) for field in dataclasses.fields(fragments)}


def _scene(generator, batch, grid, distances):
    meshes = [posed_mesh(generator, grid=grid, deform=0.3, distance=d) for d in distances[:batch]]
    return torch.stack([m[0] for m in meshes]), meshes[0][1]


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize(
    "size, sigma, double_sided",
    [((32, 32), 0.5, False), ((20, 44), 1.5, False), ((48, 64), 0.7, True), ((16, 16), 0.5, True)],
)
def test_numba_selection_gives_the_torch_fragments_and_gradients(generator, dtype, size, sigma, double_sided):
    # Distances from 1 m (big faces, every tile shape and the pair path) to 30 m (sub-pixel
    # faces), one mesh crossing the near plane and one off-screen.
    verts, faces = _scene(generator, 6, 9, [1.0, 3.0, 8.0, 30.0, 4.0, 5.0])
    verts = verts.to(dtype)
    verts[4] -= torch.tensor([0.0, 0.0, 4.3], dtype=dtype)  # straddles z = near
    verts[5] += torch.tensor([40.0, 0.0, 0.0], dtype=dtype)  # off-screen
    K = intrinsics(*size, dtype=dtype)[None].repeat(6, 1, 1)
    results = {}
    for selection in ("torch", "numba"):
        leaf = verts.clone().requires_grad_()
        settings = RasterSettings(sigma=sigma, double_sided=double_sided, selection=selection)
        fragments = rasterize(leaf, faces, K, size, settings)
        finite = torch.isfinite(fragments.signed_distance)
        loss = (
            fragments.depth.sum()
            + fragments.bary.square().sum()
            + torch.where(finite, fragments.signed_distance, 0).sum()
        )
        results[selection] = (_fields(fragments), torch.autograd.grad(loss, leaf)[0])
    (ours, our_grad), (theirs, their_grad) = results["numba"], results["torch"]
    # The selection is the same to the bit; the recompute (``recompute_kernels``) evaluates the
    # same formulas in compiled loops, so values agree to rounding and gradients, written out
    # by hand there, to rounding of the float64 accumulation.
    assert torch.equal(ours["face_index"], theirs["face_index"]) and torch.equal(ours["covered"], theirs["covered"])
    tolerance = {"rtol": 1e-12, "atol": 1e-12} if dtype == torch.float64 else {"rtol": 1e-5, "atol": 1e-5}
    for name in ("bary", "depth", "signed_distance"):
        torch.testing.assert_close(ours[name], theirs[name], **tolerance, msg=name)
    scale = float(their_grad.abs().max())
    torch.testing.assert_close(our_grad / scale, their_grad / scale, **tolerance)
    assert (
        int(ours["covered"].sum()) > 100
        and int(torch.isfinite(ours["signed_distance"]).sum()) > int(ours["covered"].sum()) // 10
    )


def test_numba_selection_without_blur_and_with_nothing_on_screen():
    t = cube_template(grid_size=5)
    verts = (t.verts.double() + torch.tensor([0.0, 0.0, 4.0], dtype=torch.float64))[None]
    K = intrinsics(24, 24)[None]
    hard = rasterize(verts, t.faces, K, (24, 24), RasterSettings(blur_radius=0.0, selection="numba"))
    reference = rasterize(verts, t.faces, K, (24, 24), RasterSettings(blur_radius=0.0, selection="torch"))
    assert torch.equal(hard.covered, reference.covered) and torch.equal(hard.depth, reference.depth)
    assert int(hard.covered.sum()) > 30
    assert bool(torch.isinf(hard.signed_distance).all())
    away = rasterize(
        verts + torch.tensor([50.0, 0.0, 0.0], dtype=torch.float64),
        t.faces,
        K,
        (24, 24),
        RasterSettings(selection="numba"),
    )
    assert not bool(away.covered.any()) and bool((away.face_index == -1).all())
    assert math.isinf(float(away.signed_distance.max()))


def test_bad_selection_raises():
    with pytest.raises(ValueError, match="selection must be one of auto, torch, numba, got 'cuda'"):
        RasterSettings(selection="cuda")


def _one_and_two_threads(run):
    """``run()`` with torch (and so the kernels, ``match_torch_threads``) on one thread, then
    two; checks torch keeps each count through the kernels."""
    before = torch.get_num_threads()
    results = []
    try:
        for threads in (1, 2):
            torch.set_num_threads(threads)
            results.append(run())
            assert torch.get_num_threads() == threads
    finally:
        torch.set_num_threads(before)
    return results


@pytest.mark.parametrize("double_sided", [False, True])
def test_kernels_shared_over_threads_give_the_same_bits(generator, double_sided):
    # Each image goes to one thread and keeps its order of candidates, edges and pixels, so the
    # fragments and the float64-accumulated gradients are those of one thread to the bit.
    verts, faces = _scene(generator, 5, 9, [1.0, 3.0, 8.0, 30.0, 4.0])
    K = intrinsics(40, 36)[None].repeat(5, 1, 1)

    def run():
        leaf = verts.clone().requires_grad_()
        settings = RasterSettings(sigma=0.7, double_sided=double_sided, selection="numba")
        fragments = rasterize(leaf, faces, K, (40, 36), settings)
        finite = torch.isfinite(fragments.signed_distance)
        loss = (
            fragments.depth.sum()
            + fragments.bary.square().sum()
            + torch.where(finite, fragments.signed_distance, 0).sum()
        )
        return _fields(fragments), torch.autograd.grad(loss, leaf)[0]

    (one, one_grad), (two, two_grad) = _one_and_two_threads(run)
    for name in one:
        assert torch.equal(one[name], two[name]), name
    assert torch.equal(one_grad, two_grad) and float(one_grad.abs().sum()) > 0


def test_the_per_image_coverage_loop_matches_the_whole_batch_loop():
    from prior.render import selection_kernels as kernels

    generator = torch.Generator().manual_seed(3)
    batch, height, width, count = 3, 12, 10, 40
    weights = torch.randn(3, 3, count, generator=generator).numpy()
    tolerance = torch.rand(3, count, generator=generator).numpy() * 1e-3
    corners = [
        torch.zeros(count),
        torch.full((count,), width - 1.0),
        torch.zeros(count),
        torch.full((count,), height - 1.0),
    ]
    box = torch.stack(corners).numpy()
    image_of = torch.sort(torch.randint(0, batch, (count,), generator=generator)).values.numpy()
    whole = kernels.coverage_keys(weights, tolerance, box, image_of, batch, height, width)
    for shared in _one_and_two_threads(
        lambda: kernels.coverage_keys_by_image(weights, tolerance, box, image_of, batch, height, width)
    ):
        assert (whole == shared).all() and (whole > 0).sum() > 20
