"""fit.cues.heading_net: the heading cue's crops, bins, mirror, turn probability, net and weights."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from fit.cues.heading_net import (
    DEPTH_SPAN,
    HeadingConfig,
    HeadingNet,
    bin_centres,
    heading_crop,
    load_heading_net,
    mirror_alpha,
    save_heading_net,
    turn_probability,
)
from prior.weights import WeightsError


def _scene():
    depth = np.zeros((60, 120), np.float32)
    depth[20:40, 30:90] = 10.0
    depth[20:40, 60:90] = 11.0  # the far half of the car, one metre deeper
    mask = depth > 0
    return depth, mask


def test_crop_is_square_centred_and_keeps_proportions():
    depth, mask = _scene()
    crop = heading_crop(depth, mask, (30, 20, 90, 40), size=32)
    assert crop.shape == (32, 32, 3) and crop.dtype == np.float32
    # side 60 * MARGIN = 72 px -> 32: the 20 px tall car covers about 9 rows around the centre
    rows = np.flatnonzero(crop[:, 16, 0] > 0.5)
    assert 7 <= len(rows) <= 10 and abs(rows.mean() - 15.5) < 1
    cols = np.flatnonzero(crop[16, :, 0] > 0.5)
    assert 25 <= len(cols) <= 28


def test_crop_depth_is_offset_from_the_cars_median_in_depth_span_units():
    depth, mask = _scene()
    crop = heading_crop(depth, mask, (30, 20, 90, 40), size=32)
    near, far = crop[16, 8, 1], crop[16, 24, 1]
    # median of 10 and 11 over equal areas is 10.5
    assert near == pytest.approx(-0.5 / DEPTH_SPAN) and far == pytest.approx(0.5 / DEPTH_SPAN)
    assert crop[0, 0, 2] == 0.0 and crop[0, 0, 1] == 0.0  # no depth there: invalid, offset 0


def test_crop_falls_back_to_the_box_when_the_mask_has_no_depth():
    depth, mask = _scene()
    empty = np.zeros_like(mask)
    crop = heading_crop(depth, empty, (30, 20, 90, 40), size=32)
    assert crop[:, :, 0].max() == 0.0
    assert crop[16, 8, 1] == pytest.approx(-0.5 / DEPTH_SPAN)


@pytest.mark.parametrize(
    "depth, mask, box, match",
    [
        (np.zeros(5), np.zeros(5, bool), (0, 0, 1, 1), r"image_depth must be \(H, W\)"),
        (np.zeros((4, 4)), np.zeros((4, 5), bool), (0, 0, 1, 1), "mask must be"),
        (np.zeros((4, 4)), np.zeros((4, 4)), (0, 0, 1, 1), "mask must be .* bool"),
        (np.zeros((4, 4)), np.zeros((4, 4), bool), (2, 0, 1, 1), "box must be finite"),
        (np.zeros((4, 4)), np.zeros((4, 4), bool), (0, 0, float("nan"), 1), "box must be finite"),
    ],
)
def test_crop_rejects_bad_inputs(depth, mask, box, match):
    with pytest.raises(ValueError, match=match):
        heading_crop(depth, mask, box)


def test_bins_cover_the_circle_evenly():
    centres = bin_centres(24)
    assert centres.shape == (24,)
    assert torch.allclose(centres[1:] - centres[:-1], torch.full((23,), 2 * math.pi / 24))
    assert centres[0] == pytest.approx(-math.pi + math.pi / 24)


def test_mirror_alpha_is_its_own_inverse_and_mirrors_the_view():
    alpha = torch.linspace(-3.1, 3.1, 13)
    twice = mirror_alpha(mirror_alpha(alpha))
    assert torch.allclose(torch.cos(twice), torch.cos(alpha), atol=1e-6)
    assert torch.allclose(torch.sin(twice), torch.sin(alpha), atol=1e-6)
    # a car seen from behind (alpha -pi/2) stays seen from behind; one facing right faces left
    assert mirror_alpha(torch.tensor([-math.pi / 2])).item() == pytest.approx(-math.pi / 2)
    assert abs(mirror_alpha(torch.tensor([0.0])).item()) == pytest.approx(math.pi)


def test_turn_probability_counts_the_far_half_circle():
    probabilities = torch.zeros(2, 8)
    probabilities[0, 0] = 1.0  # all mass at centre -pi + pi / 8
    probabilities[1] = 1 / 8
    alpha = torch.tensor([0.0, 0.3])
    turn = turn_probability(probabilities, alpha)
    assert turn.tolist() == pytest.approx([1.0, 0.5])
    assert turn_probability(probabilities[:1], torch.tensor([math.pi])).item() == pytest.approx(0.0)


def test_turn_probability_rejects_mismatched_shapes():
    with pytest.raises(ValueError, match=r"alpha must be \(N\) with N=2"):
        turn_probability(torch.full((2, 4), 0.25), torch.zeros(3))


def test_net_shapes_and_bad_crops():
    net = HeadingNet(HeadingConfig(crop_size=32, bins=8, width=4))
    assert net(torch.zeros(3, 32, 32, 3)).shape == (3, 8)
    assert net.turn_probability(torch.zeros(0, 32, 32, 3), torch.zeros(0)).shape == (0,)
    with pytest.raises(ValueError, match=r"crops must be \(N, 32, 32, 3\)"):
        net(torch.zeros(3, 3, 32, 32))


@pytest.mark.parametrize(
    "values, match",
    [
        ({"crop_size": 40}, "crop_size must be a multiple of 16"),
        ({"bins": 5}, "bins must be an even int"),
        ({"width": 0}, "width must be a positive int"),
    ],
)
def test_config_rejects_bad_values(values, match):
    with pytest.raises(ValueError, match=match):
        HeadingConfig(**values)


def test_weights_round_trip_and_refuse_foreign_files(tmp_path):
    torch.manual_seed(0)
    net = HeadingNet(HeadingConfig(crop_size=16, bins=4, width=2)).eval()
    path = save_heading_net(net, tmp_path / "cue.safetensors", {"note": "test"})
    loaded = load_heading_net(path)
    crops = torch.rand(2, 16, 16, 3)
    assert torch.equal(loaded(crops), net(crops))
    with pytest.raises(ValueError, match="must end in .safetensors"):
        save_heading_net(net, tmp_path / "cue.pt")
    torch.save(net.state_dict(), tmp_path / "pickled.safetensors")
    with pytest.raises(WeightsError, match="is a pickle / torch.save file"):
        load_heading_net(tmp_path / "pickled.safetensors")
    (tmp_path / "other.safetensors").write_bytes(path.read_bytes())
    (tmp_path / "other.json").write_text('{"format": "monodr-decoder", "format_version": 1}')
    with pytest.raises(WeightsError, match="not a monodr-heading config"):
        load_heading_net(tmp_path / "other.safetensors")


def test_bundled_net_loads():
    net = load_heading_net()
    assert not net.training and net.config == HeadingConfig()


def test_a_windowed_crop_equals_the_whole_image_crop():
    """The fast path (the crop's window only) against the slow one (the whole image)."""
    rng = np.random.default_rng(3)
    depth = (rng.random((150, 400)) * 40).astype(np.float32)
    depth[rng.random((150, 400)) < 0.2] = 0
    mask = np.zeros((150, 400), bool)
    mask[60:110, 0:90] = True
    for box in [(0.0, 60.2, 89.4, 109.6), (150.3, 20.0, 260.7, 90.1), (300.0, 100.0, 399.0, 149.0)]:
        whole = heading_crop(depth, mask, box, 32)
        windowed = heading_crop(depth, mask, box, 32, window=True)
        assert np.abs(whole - windowed).max() < 1e-3
