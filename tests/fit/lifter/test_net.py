import math

import numpy as np
import pytest
import torch

from fit.cues.heading_net import bin_centres, mirror_alpha
from fit.lifter.examples import reference_offset
from fit.lifter.net import (
    LifterConfig,
    LifterInputs,
    LifterNet,
    alpha_bins,
    crop_and_scalars,
    decode,
    load_lifter,
    mirror_bins,
    mirror_inputs,
    save_lifter,
)
from fit.lifter.training import lifter_loss
from fit.parameters import back_project, reference_pixel
from prior.weights import WeightsError

TINY = LifterConfig(crop_size=16, width=2, bins=4)
P2 = np.array([[700.0, 0, 600, 45], [0, 700, 180, 0.2], [0, 0, 1, 0.003]])


def test_output_shape_and_bad_inputs():
    net = LifterNet(TINY)
    assert net(torch.zeros(3, 16, 16, 6), torch.zeros(3, 11)).shape == (3, 12 + 8)
    with pytest.raises(ValueError, match="crops"):
        net(torch.zeros(3, 16, 16, 3), torch.zeros(3, 11))
    with pytest.raises(ValueError, match="scalars"):
        net(torch.zeros(3, 16, 16, 6), torch.zeros(2, 11))
    with pytest.raises(ValueError, match="bins must be an even int"):
        LifterConfig(bins=5)
    with pytest.raises(ValueError, match="crop_size must be a multiple of 16"):
        LifterConfig(crop_size=20)


def test_residuals_stay_within_half_a_bin():
    net = LifterNet(TINY)
    for p in net.parameters():
        p.data.normal_(0, 3)
    out = net.eval()(torch.randn(5, 16, 16, 6), torch.randn(5, 11))
    _, angles = alpha_bins(out, 4)
    assert (torch.abs(angles - bin_centres(4)) <= math.pi / 4 + 1e-6).all()


def test_mirror_bins_match_mirror_alpha():
    for bins in (4, 12, 24):
        centres = bin_centres(bins)
        order = mirror_bins(bins)
        assert torch.allclose(torch.cos(mirror_alpha(centres) - centres[order]), torch.ones(bins), atol=1e-5)
        assert (order[order] == torch.arange(bins)).all()


def test_mirror_inputs_negate_the_ray_and_swap_the_cuts():
    crops = torch.arange(2 * 16 * 16 * 6, dtype=torch.float32).reshape(2, 16, 16, 6)
    scalars = torch.arange(22, dtype=torch.float32).reshape(2, 11)
    flipped, mirrored = mirror_inputs(crops, scalars)
    assert torch.equal(flipped[:, :, 0], crops[:, :, -1])
    assert mirrored[0, 3] == -3 and mirrored[0, 6] == 8 and mirrored[0, 8] == 6 and mirrored[0, 7] == 7


def test_reference_offset_inverts_the_back_projection():
    location = np.array([2.0, 1.6, 18.0])
    box = np.array([640.0, 170, 720, 230])
    offset = reference_offset(location, box, P2)
    pixel = reference_pixel(torch.tensor(offset[None], dtype=torch.float64), torch.tensor(box[None]))
    back = back_project(pixel, torch.tensor([18.0], dtype=torch.float64), torch.tensor(P2))
    assert np.allclose(back.numpy()[0], location, atol=1e-9)


def test_decode_places_the_box_where_the_targets_say():
    box = np.array([640.0, 170, 720, 230])
    location = np.array([2.0, 1.6, 18.0])
    offset = reference_offset(location, box, P2)
    z_ref = 16.0
    regressed = torch.tensor([[*offset, math.log(18.0 / z_ref), 0.0, math.log(1.7 / 1.63), 0.0]], dtype=torch.float32)
    inputs = LifterInputs(
        torch.zeros(1, 16, 16, 6),
        torch.zeros(1, 11),
        torch.tensor([z_ref]),
        torch.tensor(box[None], dtype=torch.float32),
    )
    lifted = decode(regressed, torch.zeros(1, 6), torch.tensor([0.3]), torch.tensor([0.1]), inputs, torch.tensor(P2))
    assert np.allclose(lifted.boxes.location.numpy()[0], location, atol=1e-3)
    assert np.allclose(lifted.boxes.dims.numpy()[0], [1.53, 1.7, 3.88], atol=1e-5)
    assert torch.allclose(lifted.boxes.ry, torch.tensor([0.3 + math.atan2(2.0, 18.0)]))
    assert torch.allclose(lifted.sigma, torch.ones(1, 6))


def test_crop_and_scalars_reads_the_car_and_its_cut():
    image = np.random.default_rng(0).random((100, 200, 3)).astype(np.float32)
    depth = np.zeros((100, 200), np.float32)
    depth[40:60, 0:30] = 10.0
    mask = depth > 0
    crop, scalars, z_ref = crop_and_scalars(image, depth, mask, (0, 40, 29, 59), P2, np.array([1, 0, 0, 0], bool), 16)
    assert crop.shape == (16, 16, 6) and z_ref == 10.0
    assert crop[8, 8, 3] == pytest.approx(1.0) and crop[8, 8, 4] == 0.0 and crop[8, 8, 5] == 1.0
    assert scalars[1] == 1.0 and scalars[6:10].tolist() == [1, 0, 0, 0] and scalars[10] == 0.0
    # no depth in the mask: the pinhole distance of a 1.5 m tall car stands in
    _, scalars, z_ref = crop_and_scalars(image, np.zeros_like(depth), mask, (0, 40, 29, 59), P2, np.zeros(4, bool), 16)
    assert z_ref == pytest.approx(1.5 * 700 / 19) and scalars[1] == 0.0
    # the map's error on the road under the car, as a log ratio
    _, scalars, _ = crop_and_scalars(image, depth, mask, (0, 40, 29, 59), P2, np.zeros(4, bool), 16, 1.2)
    assert scalars[10] == pytest.approx(math.log(1.2))


def test_crop_window_gives_the_crop_of_the_whole_image():
    rng = np.random.default_rng(1)
    image = rng.random((120, 300, 3)).astype(np.float32)
    depth = (rng.random((120, 300)) * 30).astype(np.float32)
    mask = np.zeros((120, 300), bool)
    mask[50:80, 100:170] = True
    box = (100.3, 50.2, 169.6, 79.5)
    crop, _, _ = crop_and_scalars(image, depth, mask, box, P2, np.zeros(4, bool), 32)
    # the slow reference: the same warp applied to the whole image
    import cv2

    from fit.cues.heading_net import square_warp

    warp = square_warp(box, 32)
    colour = cv2.warpAffine(image, warp, (32, 32), flags=cv2.INTER_LINEAR)
    assert np.allclose(crop[..., :3], colour, atol=1e-5)


def test_save_and_load_round_trip(tmp_path):
    net = LifterNet(TINY).eval()
    path = save_lifter(net, tmp_path / "lifter.safetensors", {"step": 3})
    loaded = load_lifter(path)
    x, s = torch.randn(2, 16, 16, 6), torch.randn(2, 11)
    assert torch.equal(net(x, s), loaded(x, s))
    with pytest.raises(WeightsError, match="no such weights file"):
        load_lifter(tmp_path / "missing.safetensors")


def _oriented_crops(count: int, generator: torch.Generator) -> tuple[torch.Tensor, torch.Tensor]:
    """Crops whose front (a bright block) is at the left (alpha 0) or right (alpha pi) end."""
    crops = torch.rand(count, 16, 16, 6, generator=generator) * 0.1
    facing_left = torch.rand(count, generator=generator) < 0.5
    crops[facing_left, 6:10, 1:5, :3] = 1.0
    crops[~facing_left, 6:10, 11:15, :3] = 1.0
    alpha = torch.where(facing_left, torch.tensor(0.0), torch.tensor(math.pi - 1e-3))
    return crops, alpha


def test_heading_bins_tell_front_from_back():
    generator = torch.Generator().manual_seed(0)
    torch.manual_seed(0)
    net = LifterNet(LifterConfig(crop_size=16, width=4, bins=4))
    optimizer = torch.optim.Adam(net.parameters(), 3e-3)
    for _ in range(150):
        crops, alpha = _oriented_crops(32, generator)
        regressed = torch.zeros(32, 6)
        loss, _ = lifter_loss(net.train(), crops, torch.zeros(32, 11), regressed, alpha, torch.ones(32), 4, 1.0)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
    crops, alpha = _oriented_crops(40, generator)
    inputs = LifterInputs(
        crops, torch.zeros(40, 11), torch.full((40,), 20.0), torch.tensor([[600.0, 170, 680, 210]] * 40)
    )
    lifted = net.lift(inputs, torch.tensor(P2, dtype=torch.float32))
    miss = torch.abs(torch.remainder(lifted.boxes.alpha - alpha + math.pi, 2 * math.pi) - math.pi)
    assert (miss < math.pi / 2).all()
    assert (lifted.flip < 0.5).all()
