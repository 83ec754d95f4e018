import numpy as np
import pytest
import torch

from fit.config import FitConfig
from fit.fitter import FrameFitter
from fit.inputs import FrameInputs
from fit.road import road_depth, road_ratios
from prior.decoder import Decoder

from .synthetic_frame import P2, make_frame, two_cars
from .test_fitter import SMALL


def slow_road_depth(P2, size, camera_height):
    """Per pixel: intersect the pixel's ray with the plane y = camera_height of the label frame."""
    K, offset = P2[:, :3], np.linalg.solve(P2[:, :3], P2[:, 3])
    out = np.zeros(size)
    for v in range(size[0]):
        for u in range(0, size[1], 37):
            ray = np.linalg.solve(K, [u, v, 1.0])  # camera-2 frame, z = 1
            if v - K[1, 2] > 2:
                # camera-2 point s * ray; label frame y = s * ray_y - offset_y = camera_height
                out[v, u] = (camera_height + offset[1]) / ray[1]
    return out


def test_road_depth_known_answer_against_ray_plane_intersection():
    fast = road_depth(P2, (160, 480), 1.65)
    slow = slow_road_depth(P2, (160, 480), 1.65)
    sampled = slow > 0
    assert sampled.sum() > 500
    assert np.allclose(fast[sampled], slow[sampled], rtol=1e-5)
    assert (fast[: int(P2[1, 2]) + 2] == 0).all()  # at and above the horizon


def test_ratios_find_a_local_scale_and_ignore_masks_and_outliers():
    size = (160, 480)
    truth = road_depth(P2, size, 1.65)
    # The map is 20 % too far on the left half and 10 % too near on the right half.
    scale = np.where(np.arange(size[1])[None] < 240, 1.2, 0.9)
    observed = truth * scale
    boxes = np.array([[60.0, 100, 120, 120], [330, 100, 400, 120]])
    masks = np.zeros((2, *size), bool)
    masks[1, 120:140, 300:420] = True  # a mask covers the second band: its pixels are not road
    observed[125:160, 60:120] = 500.0  # a wall in the first band: far from the road, rejected
    ratios = road_ratios(observed, masks, boxes, P2)
    assert ratios[0] == pytest.approx(1.2, abs=1e-4)
    assert ratios[1] == pytest.approx(0.9, abs=1e-4)  # the band's unmasked road beside the mask


def test_ratios_fall_back_to_the_frame_and_then_to_one():
    size = (160, 480)
    truth = road_depth(P2, size, 1.65)
    far_box = np.array([[200.0, 90, 260, 159.5]])  # its band runs off the image
    assert road_ratios(1.1 * truth, np.zeros((0, *size), bool), far_box, P2)[0] == pytest.approx(1.1, abs=1e-4)
    assert road_ratios(np.zeros(size, np.float32), np.zeros((0, *size), bool), far_box, P2)[0] == 1.0


def test_bad_inputs():
    size = (160, 480)
    depth = np.ones(size, np.float32)
    with pytest.raises(ValueError, match=r"P2 must be \(3, 4\), got \(3, 3\)"):
        road_depth(P2[:, :3], size, 1.65)
    with pytest.raises(ValueError, match="camera_height must be positive"):
        road_depth(P2, size, 0.0)
    with pytest.raises(ValueError, match=r"depth must be \(H, W\), got \(160,\)"):
        road_ratios(depth[:, 0], np.zeros((0, *size), bool), np.zeros((0, 4)), P2)
    with pytest.raises(ValueError, match=r"masks must be \(M, 160, 480\), got \(1, 10, 10\)"):
        road_ratios(depth, np.zeros((1, 10, 10), bool), np.zeros((0, 4)), P2)
    with pytest.raises(ValueError, match=r"boxes must be \(N, 4\), got \(2,\)"):
        road_ratios(depth, np.zeros((0, *size), bool), np.zeros(2), P2)
    with pytest.raises(ValueError, match="depth_calibration must be one of none, road"):
        FitConfig(depth_calibration="lidar")


def test_fitter_switch_divides_each_cars_depth_by_its_ratio():
    torch.manual_seed(0)
    decoder = Decoder(SMALL).eval()
    inputs, _ = make_frame(decoder, two_cars(decoder))
    road = road_depth(inputs.calib.P2, inputs.depth.shape, 1.65)
    cars = inputs.detections.masks.any(axis=0)
    true_depth = np.where(cars, inputs.depth, road).astype(np.float32)
    exact = FrameInputs(inputs.frame_id, inputs.image, inputs.calib, inputs.detections, true_depth)
    biased = FrameInputs(inputs.frame_id, inputs.image, inputs.calib, inputs.detections, (1.25 * true_depth).astype(np.float32))
    plain = FrameFitter(exact, decoder, FitConfig(steps=0, depth_init="median"))
    calibrated = FrameFitter(biased, decoder, FitConfig(steps=0, depth_init="median", depth_calibration="road"))
    uncalibrated = FrameFitter(biased, decoder, FitConfig(steps=0, depth_init="median"))
    assert np.allclose(calibrated.depth_ratio, 1.25, atol=1e-3)
    assert torch.allclose(calibrated.crops.depth, plain.crops.depth, rtol=1e-3)
    assert torch.allclose(calibrated.hypothesis_crops.depth, plain.hypothesis_crops.depth, rtol=1e-3)
    assert torch.allclose(calibrated.boxes().location, plain.boxes().location, atol=0.02)
    assert not torch.allclose(uncalibrated.boxes().location, plain.boxes().location, atol=1.0)
    assert calibrated.run().cars[0]["depth_ratio"] == pytest.approx(1.25, abs=1e-3)
