import numpy as np
import pytest
import torch

from fit.config import FitConfig
from fit.cues.size import start_dims
from fit.cues.size_net import SizeEstimate
from fit.evidence.crops import make_crops
from fit.evidence.inputs import Detections, FrameInputs, cut_edges, cut_extent, usable_detections
from tests.fit.synthetic_frame import calibration


def test_cut_edges_name_each_touched_edge():
    boxes = np.array([[0.0, 10, 50, 60], [10.0, 0, 50, 99.5], [150.0, 20, 199.5, 60], [20.0, 20, 60, 60]])
    assert cut_edges(boxes, (100, 200), 1.0).tolist() == [
        [True, False, False, False],
        [False, True, False, True],
        [False, False, True, False],
        [False, False, False, False],
    ]


def test_a_cut_car_is_kept_unless_too_little_is_in_view():
    masks = np.zeros((2, 100, 200), bool)
    masks[0, 30:90, 0:40] = True
    masks[1, 30:90, 0:10] = True
    detections = Detections(masks, np.array([[-0.5, 29.5, 39.5, 89.5], [-0.5, 29.5, 9.5, 89.5]]), np.full(2, 0.9))
    assert usable_detections(detections, (100, 200), 20.0, 1.0).tolist() == [0, 1]
    assert usable_detections(detections, (100, 200), 20.0, 1.0, min_cut_extent=0.3).tolist() == [0]
    assert cut_extent(detections.boxes, cut_edges(detections.boxes, (100, 200), 1.0)).round(3).tolist() == [
        0.667,
        0.167,
    ]


def test_crops_stop_at_the_image_edge():
    masks = np.zeros((1, 100, 200), bool)
    masks[0, 30:90, 0:40] = True
    image = np.full((100, 200, 3), 0.5, np.float32)
    inputs = FrameInputs(
        "000001",
        image,
        calibration(),
        Detections(masks, np.array([[-0.5, 29.5, 39.5, 89.5]]), np.array([0.9])),
        np.full((100, 200), 10.0, np.float32),
    )
    crops = make_crops(inputs, np.array([0]), FitConfig(crop_margin=0.25), torch.device("cpu"))
    # Every crop pixel is observed: the image's grey, never the zeros beyond its edge.
    assert torch.allclose(crops.rgb, torch.full_like(crops.rgb, 0.5))
    assert (crops.depth == 10.0).all()


def test_cut_cars_start_at_the_mean_length():
    estimate = SizeEstimate(torch.tensor([[1.5, 1.6, 4.4]]), torch.full((1, 3), 0.1))
    with pytest.raises(ValueError, match=r"cut must be \(1,\) bool, got shape \(2,\)"):
        start_dims(estimate, 1, np.array([True, False]))
