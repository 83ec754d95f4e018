"""fit.cues.size_net: the size cue's scalars, net, estimate and weights."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from fit.cues.heading_net import MARGIN, car_depth
from fit.cues.size_net import (
    MEAN_SIZE,
    SizeConfig,
    SizeNet,
    load_size_net,
    save_size_net,
    size_scalars,
)
from prior.weights import WeightsError


def test_scalars_give_the_cars_depth_and_the_crops_side_in_metres():
    depth = np.zeros((60, 120), np.float32)
    depth[20:40, 30:90] = 10.0
    depth[20:40, 60:90] = 30.0  # median of equal halves at 10 and 30 m: 20 m
    scalars = size_scalars(depth, depth > 0, (30, 20, 90, 40), 600.0)
    assert scalars.dtype == np.float32 and scalars.shape == (2,)
    assert scalars[0] == pytest.approx(0.0, abs=1e-6)
    assert math.exp(scalars[1]) * 5 == pytest.approx(60 * MARGIN * 20 / 600, rel=1e-5)


def test_scalars_without_depth_take_the_car_at_one_metre():
    depth = np.zeros((10, 10), np.float32)
    assert car_depth(depth, depth > 0, (0, 0, 9, 9)) == 0.0
    assert size_scalars(depth, depth > 0, (0, 0, 9, 9), 100.0)[0] == pytest.approx(math.log(1 / 20))


@pytest.mark.parametrize("fx", [0.0, -3.0, float("nan")])
def test_scalars_reject_a_bad_focal_length(fx):
    depth = np.ones((10, 10), np.float32)
    with pytest.raises(ValueError, match="fx must be a positive focal length"):
        size_scalars(depth, depth > 0, (0, 0, 9, 9), fx)


def test_net_shapes_and_bad_inputs():
    net = SizeNet(SizeConfig(crop_size=32, width=4))
    assert net(torch.zeros(3, 32, 32, 3), torch.zeros(3, 2)).shape == (3, 6)
    with pytest.raises(ValueError, match=r"crops must be \(N, 32, 32, 3\)"):
        net(torch.zeros(3, 3, 32, 32), torch.zeros(3, 2))
    with pytest.raises(ValueError, match=r"scalars must be \(N, 2\) with N=3"):
        net(torch.zeros(3, 32, 32, 3), torch.zeros(4, 2))
    empty = net.estimate(torch.zeros(0, 32, 32, 3), torch.zeros(0, 2))
    assert empty.dims.shape == (0, 3) and empty.sigma.shape == (0, 3)


def test_estimate_is_the_same_for_a_crop_and_its_mirror():
    torch.manual_seed(0)
    net = SizeNet(SizeConfig(crop_size=16, width=2))
    crops, scalars = torch.rand(4, 16, 16, 3), torch.randn(4, 2)
    straight, mirrored = net.estimate(crops, scalars), net.estimate(crops.flip(2), scalars)
    assert torch.allclose(straight.dims, mirrored.dims, rtol=1e-5)
    assert torch.allclose(straight.sigma, mirrored.sigma, rtol=1e-5)
    assert (straight.dims > 0).all() and (straight.sigma > 0).all()


def test_estimate_reads_log_sizes_around_the_mean():
    """A net whose last layer outputs zeros estimates the mean size with unit log-variance."""
    net = SizeNet(SizeConfig(crop_size=16, width=2))
    with torch.no_grad():
        net.head[-1].weight.zero_()
        net.head[-1].bias.zero_()
    estimate = net.estimate(torch.rand(2, 16, 16, 3), torch.zeros(2, 2))
    assert torch.allclose(estimate.dims, torch.tensor([MEAN_SIZE, MEAN_SIZE]))
    assert torch.allclose(estimate.sigma, torch.ones(2, 3))


@pytest.mark.parametrize(
    "values, match",
    [({"crop_size": 40}, "crop_size must be a multiple of 16"), ({"width": 0}, "width must be a positive int")],
)
def test_config_rejects_bad_values(values, match):
    with pytest.raises(ValueError, match=match):
        SizeConfig(**values)


def test_weights_round_trip_and_refuse_foreign_files(tmp_path):
    torch.manual_seed(0)
    net = SizeNet(SizeConfig(crop_size=16, width=2)).eval()
    path = save_size_net(net, tmp_path / "size.safetensors", {"note": "test"})
    loaded = load_size_net(path)
    crops, scalars = torch.rand(2, 16, 16, 3), torch.randn(2, 2)
    assert torch.equal(loaded(crops, scalars), net(crops, scalars))
    with pytest.raises(ValueError, match="must end in .safetensors"):
        save_size_net(net, tmp_path / "size.pt")
    (tmp_path / "other.safetensors").write_bytes(path.read_bytes())
    (tmp_path / "other.json").write_text('{"format": "monodr-heading", "format_version": 1}')
    with pytest.raises(WeightsError, match="not a monodr-size config"):
        load_size_net(tmp_path / "other.safetensors")
    with pytest.raises(WeightsError, match="no such weights file"):
        load_size_net(tmp_path / "missing.safetensors")


def test_bundled_net_loads():
    net = load_size_net()
    assert not net.training and net.config == SizeConfig()
