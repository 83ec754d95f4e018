import numpy as np
import pytest

from fit.evidence.occluders import hidden_edges, occluder_masks


def frame():
    depth = np.full((30, 40), 30.0, np.float32)
    masks = np.zeros((2, 30, 40), bool)
    masks[0, 10:20, 5:30] = True
    depth[masks[0]] = 20.0
    masks[1, 12:22, 26:36] = True  # a detected car in front, overlapping the right end
    depth[masks[1]] = 12.0
    masks[0, 12:22, 26:30] = False
    return depth, masks


def test_an_undetected_occluder_is_found_and_the_road_and_detections_are_not():
    depth, masks = frame()
    masks[0, 19, 8:12] = False
    depth[19, 8:12] = 19.5  # road at the box's bottom row, between the wheels: as far as the car
    depth[10:19, 15:17] = 6.0  # a pole, no detection
    masks[0, 10:19, 15:17] = False
    found = occluder_masks(depth, masks, np.array([0]), np.array([[4.5, 9.5, 29.5, 19.5]]), 0.1)
    assert found[0, 10:19, 15:17].all()
    assert found.sum() == 18  # neither the detected car in front nor the road
    boxes = np.array([[4.5, 9.5, 29.5, 19.5], [25.5, 11.5, 35.5, 21.5]])
    both = occluder_masks(depth, masks, np.array([0, 1]), boxes, 0.1)
    assert not both[1].any()  # nothing stands in front of the nearest car


def test_bad_arguments_are_named():
    depth, masks = frame()
    box = np.array([[4.5, 9.5, 29.5, 19.5]])
    with pytest.raises(ValueError, match=r"margin must lie in \(0, 1\), got 1.5"):
        occluder_masks(depth, masks, np.array([0]), box, 1.5)
    with pytest.raises(ValueError, match=r"boxes must be \(2, 4\), one per kept car, got \(1, 4\)"):
        occluder_masks(depth, masks, np.array([0, 1]), box, 0.1)
    with pytest.raises(ValueError, match=r"masks must be \(M, H, W\) over depth's"):
        occluder_masks(depth[:10], masks, np.array([0]), box, 0.1)


def test_hidden_edges_bad_arguments_are_named():
    depth, masks = frame()
    box = np.array([[4.5, 9.5, 29.5, 19.5]])
    with pytest.raises(ValueError, match=r"boxes must be \(2, 4\), one per kept car, got \(1, 4\)"):
        hidden_edges(depth, masks, np.array([0, 1]), box, 0.1)
    with pytest.raises(ValueError, match=r"margin must lie in \(0, 1\), got 0.0"):
        hidden_edges(depth, masks, np.array([0]), box, 0.0)


def test_a_box_edge_ended_by_a_car_in_front_is_not_charged_beyond_it():
    import torch

    from fit.config import FitConfig
    from fit.fitter import FrameFitter
    from prior.decoder import Decoder, DecoderConfig
    from tests.fit.synthetic_frame import decoder_car, make_frame

    torch.manual_seed(0)
    decoder = Decoder(DecoderConfig(texture_size=16, texture_widths=(8, 8, 4), shape_widths=(32, 64))).eval()
    cars = [
        decoder_car(decoder, 1, location=[-1.0, 1.65, 20.0], dims=[1.5, 1.7, 4.2], alpha=1.5),
        decoder_car(decoder, 2, location=[0.6, 1.65, 12.0], dims=[1.5, 1.7, 4.0], alpha=1.5),
    ]
    inputs, _ = make_frame(decoder, cars, road=1.65)
    fitter = FrameFitter(inputs, decoder, FitConfig(steps=1, occluder_margin=0.1))
    far = int(np.flatnonzero(fitter.keep == 0)[0])
    assert fitter.observation.open_edges[far].tolist() == [False, False, True, False]
    assert not FrameFitter(inputs, decoder, FitConfig(steps=1)).observation.open_edges.any()
    detected = fitter.crops.boxes
    beyond = detected + torch.tensor([-5.0, -5.0, 5.0, 5.0])  # a render 5 px past every edge
    charged = fitter._charged_boxes(beyond, detected, fitter.every_car, 1)
    assert torch.equal(charged[far], torch.cat([beyond[far, :2], torch.stack([detected[far, 2], beyond[far, 3]])]))
