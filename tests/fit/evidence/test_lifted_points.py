import numpy as np
import pytest
import torch

from fit.evidence.lifted_points import hull_points
from fit.parameters import back_project, back_project_unchecked, translation_shift, translation_shift_unchecked

P2 = np.array([[700.0, 0, 600, 35], [0, 700, 180, 0.2], [0, 0, 1, 0.004]])


def test_hull_points_lift_each_mask_pixel_to_its_depth():
    depth = np.full((40, 60), 10.0, np.float32)
    masks = np.zeros((1, 40, 60), bool)
    masks[0, 10:20, 20:30] = True
    points = hull_points(depth, masks, np.array([0]), P2, np.array([2.0]), np.array([1.0]), count=16, erode_px=0)
    assert points.valid.sum() == 16
    assert np.allclose(points.points[0, :, 2].numpy(), 5.0, atol=1e-5)  # 10 m read / a 2x ratio


def test_hull_points_reject_a_camera_that_is_not_3x4():
    depth = np.ones((4, 4), np.float32)
    with pytest.raises(ValueError, match=r"P2 must be a finite \(3, 4\) projection, got shape \(3, 3\)"):
        hull_points(depth, np.zeros((1, 4, 4), bool), np.array([0]), P2[:, :3], np.ones(1), np.ones(1))


def test_unchecked_kernels_give_the_checked_answers():
    P = torch.from_numpy(P2)
    pixel, z = torch.tensor([[650.0, 250.0]], dtype=torch.float64), torch.tensor([14.0], dtype=torch.float64)
    assert torch.equal(back_project_unchecked(pixel, z, P), back_project(pixel, z, P))
    assert torch.equal(translation_shift_unchecked(P), translation_shift(P))
