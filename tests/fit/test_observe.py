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


def test_a_sparse_map_is_a_ranging_sensors():
    dense = np.full((100, 60), 12.0, np.float32)
    ranging, why = choose_road(dense, FitConfig())
    assert not ranging and why["map"].startswith("estimate (valid on 100 %")
    ranging, why = choose_road(sparse(dense), FitConfig())
    assert ranging and why == {
        "map": "ranging (valid on 5 % of the lower image, under ranging_share 30 %)",
        "plane": "level",
        "depth_calibration": "road+contact",
    }
    assert not choose_road(sparse(dense), FitConfig(ranging_share=0.0))[0]  # every map an estimate
    with pytest.raises(ValueError, match=r"ranging_share must be in \[0, 1\], got 1.5"):
        FitConfig(ranging_share=1.5)


def test_the_observation_records_the_choice_and_a_fallen_back_plane():
    torch.manual_seed(0)
    decoder = Decoder(DecoderConfig(texture_size=16, texture_widths=(8, 8, 4), shape_widths=(32, 64))).eval()
    inputs, _ = make_frame(decoder, two_cars(decoder))
    # The frame's map shows no road (a wall 30 m away): the fitted plane falls back to level.
    observation = observe(replace(inputs, depth=sparse(inputs.depth)), FitConfig(road_plane="fitted"))
    assert observation.road_choice["plane"].startswith("level (the fitted plane fell back")
    # No road in this map: its band disagrees with the road plane, so the cars are taken as measured.
    assert observation.road_choice["taken as measured"].startswith("2 of 2 cars")
    assert np.allclose(observation.depth_ratio, 1.0)
    assert observe(inputs, FitConfig()).road_choice["plane"] == "level"


def test_a_ranging_map_whose_road_agrees_with_the_plane_is_calibrated():
    torch.manual_seed(0)
    decoder = Decoder(DecoderConfig(texture_size=16, texture_widths=(8, 8, 4), shape_widths=(32, 64))).eval()
    inputs, _ = make_frame(decoder, two_cars(decoder), road=1.65)
    observation = observe(replace(inputs, depth=sparse(inputs.depth, 7)), FitConfig())
    assert observation.road_choice["taken as measured"].startswith("0 of 2 cars")
