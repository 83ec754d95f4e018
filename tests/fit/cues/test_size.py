"""fit.cues.size: the starting sizes, the settings, the fitter's use of them."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from configs import config_path
from fit.config import FitConfig, load_fit_config
from fit.fitter import FrameFitter, init_variables
from fit.evidence.inputs import Detections, FrameInputs
from fit.cues.size import cue_sizes, size_net, size_weights, start_dims
from fit.cues.size_net import BUNDLED_SIZE, SizeConfig, SizeEstimate

from tests.fit.synthetic_frame import calibration


def _inputs():
    masks = np.zeros((2, 160, 480), bool)
    masks[0, 60:100, 100:200] = True
    masks[1, 70:95, 300:340] = True
    depth = np.where(masks[0], 12.0, np.where(masks[1], 25.0, 0.0)).astype(np.float32)
    detections = Detections(masks, np.array([[99.5, 59.5, 199.5, 99.5], [299.5, 69.5, 339.5, 94.5]]), np.full(2, 0.9))
    return FrameInputs("000004", np.full((160, 480, 3), 0.5, np.float32), calibration(), detections, depth)


def test_start_dims_take_the_cues_length_only():
    estimate = SizeEstimate(torch.tensor([[1.4, 1.7, 4.5], [1.6, 1.8, 3.5]]), torch.full((2, 3), 0.1))
    start = start_dims(estimate, 2)
    assert np.isnan(start[:, :2]).all() and start[:, 2].tolist() == pytest.approx([4.5, 3.5])
    assert np.isnan(start_dims(None, 3)).all() and start_dims(None, 3).shape == (3, 3)
    with pytest.raises(ValueError, match=r"estimate must hold \(3, 3\) sizes, got \(2, 3\)"):
        start_dims(estimate, 3)


def test_settings_name_the_bundled_net_none_or_a_file(tmp_path):
    assert size_weights("bundled") == BUNDLED_SIZE and size_weights("none") is None
    assert size_net("none", "cpu") is None
    assert size_net("bundled", "cpu").config == SizeConfig()
    with pytest.raises(ValueError, match="no such weights file"):
        size_net(str(tmp_path / "missing.safetensors"), "cpu")


def test_config_rejects_a_bad_size_cue_setting():
    with pytest.raises(ValueError, match="size_cue must be bundled, none or a .safetensors path, got 'cue.pt'"):
        FitConfig(size_cue="cue.pt")


def test_the_default_uses_the_size_cue_and_the_paper_does_not():
    assert FitConfig().size_cue == "bundled" and load_fit_config(config_path("fit.yaml")).size_cue == "bundled"
    assert load_fit_config(config_path("fit_paper.yaml")).size_cue == "none"


def test_cue_sizes_give_one_positive_size_a_listed_detection():
    estimate = cue_sizes(_inputs(), [1, 0], size_net("bundled", "cpu"))
    assert estimate.dims.shape == (2, 3) and (estimate.dims > 0).all() and (estimate.sigma > 0).all()
    assert cue_sizes(_inputs(), [], size_net("bundled", "cpu")).dims.shape == (0, 3)


def test_init_variables_start_at_the_given_sizes():
    from prior.decoder import Decoder, DecoderConfig

    decoder = Decoder(DecoderConfig(texture_size=8, texture_widths=(4, 4), shape_widths=(16,), grid_size=5))
    inputs, config = _inputs(), FitConfig(size_cue="none")
    fitter = FrameFitter(inputs, decoder, config)
    sizes = np.array([[np.nan, np.nan, 4.74], [1.67, np.nan, np.nan]])
    variables = init_variables(fitter.observation, decoder, config, fitter.generators, sizes)
    expected = [[0.0, 0.0, (4.74 - 3.88) / 0.43], [(1.67 - 1.53) / 0.14, 0.0, 0.0]]
    assert variables.dims.detach().numpy() == pytest.approx(np.array(expected, np.float32), abs=1e-5)
    assert variables.dims.requires_grad and variables.dims.is_leaf


def test_the_fitter_starts_each_length_at_the_cues_and_records_it():
    from prior.decoder import Decoder, DecoderConfig

    decoder = Decoder(DecoderConfig(texture_size=8, texture_widths=(4, 4), shape_widths=(16,), grid_size=5))
    inputs = _inputs()
    fitter = FrameFitter(inputs, decoder, FitConfig(steps=1, depth_calibration="none", lifter="none"))
    length = fitter.boxes().dims[:, 2].detach()
    assert torch.allclose(length, fitter.sizes.dims[:, 2], atol=1e-5)
    assert torch.allclose(fitter.boxes().dims[:, :2].detach(), torch.tensor([[1.53, 1.63]] * 2), atol=1e-6)
    cars = fitter.run().cars
    assert cars[0].size_cue == pytest.approx(fitter.sizes.dims[0].tolist())
    assert len(cars[1].size_cue_sigma) == 3
    off = FrameFitter(inputs, decoder, FitConfig(steps=1, depth_calibration="none", size_cue="none", lifter="none"))
    assert off.sizes is None and torch.allclose(off.boxes().dims[:, 2].detach(), torch.full((2,), 3.88))
    assert off.run().cars[0].size_cue is None


def test_the_bundled_cue_tells_a_long_car_from_a_short_one():
    # Exact mask and depth of a 5.4 m and a 3.4 m car rendered from the bundled decoder (a shape
    # the cue never trained on), turned alike: the cue must read the long one clearly longer, as
    # a cue that recalls body types instead of reading lengths would not.
    from prior.weights import load_decoder

    from tests.fit.synthetic_frame import decoder_car, make_frame

    decoder = load_decoder()
    cars = [
        decoder_car(decoder, 7, location=[-3.0, 1.6, 15.0], dims=[1.5, 1.7, 5.4], alpha=0.3),
        decoder_car(decoder, 8, location=[4.0, 1.6, 18.0], dims=[1.5, 1.7, 3.4], alpha=0.3),
    ]
    inputs, _ = make_frame(decoder, cars)
    long, short = cue_sizes(inputs, [0, 1], size_net("bundled", "cpu")).dims[:, 2].tolist()
    assert long - short > 0.3, (long, short)
