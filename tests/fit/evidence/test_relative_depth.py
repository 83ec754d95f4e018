import numpy as np
import pytest

from fit.evidence.inputs import DepthSource, load_frame
from fit.evidence.relative_depth import RelativeDepthError, metric_from_inverse
from fit.evidence.road import road_depth

P2 = np.array([[700.0, 0, 600, 0], [0, 700, 170, 0], [0, 0, 1, 0]])
SIZE = (300, 1200)


def street(seed=0):
    """A level road with a wall on the right (outliers) and a car's mask; true metres and mask."""
    rng = np.random.default_rng(seed)
    depth = road_depth(P2, SIZE, 1.65).astype(np.float64)
    depth[depth == 0] = 150.0  # above the horizon: far away
    depth[:, 1000:] = np.minimum(depth[:, 1000:], 6.0)  # a wall 6 m away covers the right sixth
    masks = np.zeros((1, *SIZE), bool)
    masks[0, 180:260, 400:600] = True
    depth[masks[0]] = 9.0  # the car, nearer than the road behind it
    return depth * (1 + 0.02 * rng.standard_normal(SIZE)), masks


@pytest.mark.parametrize("scale, shift", [(3.0, 0.2), (0.05, -0.001), (400.0, 25.0)])
def test_scale_and_shift_come_back_through_outliers_and_noise(scale, shift):
    metres, masks = street()
    fit = metric_from_inverse(scale / metres + shift, masks, P2)
    assert fit.scale == pytest.approx(scale, rel=0.02) and fit.shift == pytest.approx(shift, abs=0.02 * scale / 20)
    car = fit.depth[masks[0]]
    assert np.median(car) == pytest.approx(9.0, rel=0.02)  # the car comes out in metres too
    assert fit.inliers > 0.5 * fit.candidates


def test_a_map_without_road_is_refused():
    metres, masks = street()
    with pytest.raises(RelativeDepthError, match="too little road in view"):
        metric_from_inverse(np.full(SIZE, 0.3), masks, P2)  # one value everywhere: no road
    with pytest.raises(RelativeDepthError, match="too little road in view"):
        metric_from_inverse(np.where(np.arange(SIZE[0])[:, None] > 40, np.nan, 1.0) * np.ones(SIZE), masks, P2)


def test_bad_shapes():
    with pytest.raises(ValueError, match=r"masks must be \(M, 300, 1200\)"):
        metric_from_inverse(np.ones(SIZE), np.zeros((1, 10, 10), bool), P2)
    with pytest.raises(ValueError, match="inverse must be"):
        metric_from_inverse(np.ones(10), np.zeros((0, 10, 10), bool), P2)


def test_load_frame_reads_an_inverse_relative_map_in_metres(tmp_path):
    import cv2

    from data_tools.kitti import Calibration, format_calibration

    metres, masks = street()
    for sub in ("image_2", "calib", "detections", "depth"):
        (tmp_path / sub).mkdir()
    cv2.imwrite(str(tmp_path / "image_2" / "000004.png"), np.zeros((*SIZE, 3), np.uint8))
    eye = np.hstack([np.eye(3), np.zeros((3, 1))])
    (tmp_path / "calib" / "000004.txt").write_text(format_calibration(Calibration(P2, P2, P2, P2, np.eye(3), eye)))
    np.savez(
        tmp_path / "detections" / "000004.npz",
        masks=masks,
        boxes=np.array([[400.0, 180, 600, 260]]),
        scores=np.array([0.9]),
    )
    np.save(tmp_path / "depth" / "000004.npy", (7.0 / metres + 0.4).astype(np.float32))
    inputs = load_frame(
        tmp_path, "000004", tmp_path / "detections", DepthSource(tmp_path / "depth", "inverse-relative")
    )
    near = (metres < 60) & (inputs.depth > 0)
    assert near.mean() > 0.4
    assert np.median(np.abs(inputs.depth[near] / metres[near] - 1)) < 0.01
