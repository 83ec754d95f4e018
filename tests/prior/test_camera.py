import pytest
import torch

from prior import crop_intrinsics, project


def _K(batch=1, dtype=torch.float64):
    return (
        torch.tensor([[720.0, 0.0, 610.0], [0.0, 710.0, 175.0], [0.0, 0.0, 1.0]], dtype=dtype)
        .expand(batch, 3, 3)
        .contiguous()
    )


def test_project_known_answer():
    points = torch.tensor([[[1.0, -0.5, 10.0], [0.0, 0.0, 5.0]]], dtype=torch.float64)
    uv = project(points, _K())
    assert torch.allclose(uv, torch.tensor([[[682.0, 139.5], [610.0, 175.0]]], dtype=torch.float64))


def test_crop_intrinsics_maps_the_box_onto_the_crop(generator):
    K = _K(3)
    boxes = torch.tensor([[500.0, 120, 700, 220], [10, 10, 50, 90], [600, 150, 601, 151]], dtype=torch.float64)
    crop = (48, 96)
    Kc = crop_intrinsics(K, boxes, crop)
    points = torch.randn(3, 20, 3, generator=generator, dtype=torch.float64) + torch.tensor(
        [0.0, 0.0, 12.0], dtype=torch.float64
    )
    full = project(points, K)
    cropped = project(points, Kc)
    scale = torch.stack([crop[1] / (boxes[:, 2] - boxes[:, 0]), crop[0] / (boxes[:, 3] - boxes[:, 1])], 1)
    expected = (full - boxes[:, None, :2]) * scale[:, None] - 0.5
    assert torch.allclose(cropped, expected)
    # The box corners land on the crop's outer pixel edges.
    assert torch.allclose(Kc[:, 2], K[:, 2])


def test_crop_intrinsics_shapes_and_bad_input():
    K = _K(2)
    with pytest.raises(ValueError, match=r"boxes must be \(B, 4\) with B=2, got \(3, 4\)"):
        crop_intrinsics(K, torch.zeros(3, 4, dtype=torch.float64), (8, 8))
    with pytest.raises(ValueError, match="x2 > x1"):
        crop_intrinsics(K, torch.tensor([[5.0, 5, 5, 9], [0, 0, 1, 1]], dtype=torch.float64), (8, 8))
    with pytest.raises(ValueError, match="crop_size"):
        crop_intrinsics(K, torch.tensor([[0.0, 0, 4, 4]] * 2, dtype=torch.float64), (0, 8))
    with pytest.raises(ValueError, match="invertible"):
        singular = K.clone()
        singular[:, 0, 0] = 0.0
        crop_intrinsics(singular, torch.tensor([[0.0, 0, 4, 4]] * 2, dtype=torch.float64), (8, 8))


def test_project_rejects_bad_shapes():
    with pytest.raises(ValueError, match=r"points must be \(B, N, 3\), got \(2, 5\)"):
        project(torch.zeros(2, 5), _K())
    with pytest.raises(ValueError, match="last row"):
        bad = _K().clone()
        bad[0, 2, 2] = 2.0
        project(torch.zeros(1, 5, 3, dtype=torch.float64), bad)
