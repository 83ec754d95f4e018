from dataclasses import replace

import numpy as np
import pytest
import torch

from fit.config import FitConfig
from fit.observe import choose_road, observe
from prior.decoder import Decoder, DecoderConfig
from tests.fit.synthetic_frame import make_frame, two_cars


def sparse(depth: np.ndarray, every: int = 20) -> np.ndarray:
    out = np.zeros_like(depth)
    out.reshape(-1)[::every] = depth.reshape(-1)[::every]
    return out


def test_a_sparse_map_is_taken_as_it_is_on_its_own_road_plane():
    dense = np.full((100, 60), 12.0, np.float32)
    config, why = choose_road(dense, FitConfig())
    assert config == FitConfig() and why["map"].startswith("estimate (valid on 100 %")
    config, why = choose_road(sparse(dense), FitConfig())
    assert (config.depth_calibration, config.road_plane) == ("none", "fitted")
    assert why == {
        "map": "ranging (valid on 5 % of the lower image, under ranging_share 30 %)",
        "plane": "fitted",
        "depth_calibration": "none",
    }
    config, why = choose_road(sparse(dense), FitConfig(ranging_share=0.0))  # every map an estimate
    assert config == FitConfig(ranging_share=0.0) and why["map"].startswith("estimate")
    with pytest.raises(ValueError, match=r"ranging_share must be in \[0, 1\], got 1.5"):
        FitConfig(ranging_share=1.5)


def test_the_observation_records_the_choice_and_a_fallen_back_plane():
    torch.manual_seed(0)
    decoder = Decoder(DecoderConfig(texture_size=16, texture_widths=(8, 8, 4), shape_widths=(32, 64))).eval()
    inputs, _ = make_frame(decoder, two_cars(decoder))
    # The frame's map shows no road (a wall 30 m away): the fitted plane falls back to level.
    observation = observe(replace(inputs, depth=sparse(inputs.depth)), FitConfig())
    assert observation.road_choice["depth_calibration"] == "none"
    assert observation.road_choice["plane"].startswith("level (the fitted plane fell back")
    assert np.allclose(observation.depth_ratio, 1.0)
    assert observe(inputs, FitConfig()).road_choice["plane"] == "level"
