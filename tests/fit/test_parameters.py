import math

import numpy as np
import pytest
import torch

from data_tools.kitti import box_corners as kitti_box_corners
from data_tools.kitti import read_calibration, read_labels
from prior.render.camera import perspective
from fit.parameters import (
    Priors,
    alpha_to_ry,
    translation_shift,
    back_project,
    boxes_from_variables,
    normalise_extent,
    place_mesh,
    reference_pixel,
)

P = torch.tensor([[721.5, 0, 609.6, 44.9], [0, 721.5, 172.9, 0.2], [0, 0, 1, 0.003]], dtype=torch.float64)


def test_back_project_inverts_projection_with_the_translation_column(generator):
    points = torch.rand(5, 3, generator=generator, dtype=torch.float64) * torch.tensor([20.0, 3, 40]) + torch.tensor(
        [-10.0, 0, 5]
    )
    pixels = perspective(points[None], P)[0]
    assert torch.allclose(back_project(pixels, points[:, 2], P), points, atol=1e-9)
    with pytest.raises(ValueError, match=r"depth must be \(B\) with B=5, got \(2\)"):
        back_project(pixels, points[:2, 2], P)


def test_reference_pixel_starts_below_the_box_centre():
    boxes = torch.tensor([[100.0, 50.0, 200.0, 90.0]])
    assert torch.allclose(reference_pixel(torch.zeros(1, 2), boxes), torch.tensor([[150.0, 80.0]]))
    assert torch.allclose(reference_pixel(torch.tensor([[1.0, -1.0]]), boxes), torch.tensor([[200.0, 60.0]]))


def test_box_corners_match_the_kitti_helper(generator):
    location = torch.tensor([[2.0, 1.6, 15.0], [-4.0, 1.7, 30.0]], dtype=torch.float64)
    dims = torch.tensor([[1.5, 1.6, 3.9], [1.4, 1.7, 4.2]], dtype=torch.float64)
    ry = torch.tensor([0.3, -2.0], dtype=torch.float64)
    expected = kitti_box_corners(dims.numpy(), location.numpy(), ry.numpy())
    # The unit cube placed as a car's mesh is: place_mesh and the one box_corners agree.
    cube = torch.tensor(kitti_box_corners(np.ones((1, 3)), np.array([[0.0, 0.5, 0.0]]), np.zeros(1)))
    assert np.allclose(place_mesh(cube.expand(2, 8, 3), location, dims, ry).numpy(), expected)


def test_place_mesh_spans_exactly_the_box(generator):
    verts = torch.randn(2, 50, 3, generator=generator, dtype=torch.float64)
    unit = normalise_extent(verts)
    assert torch.allclose(unit.amin(1), torch.full((2, 3), -0.5, dtype=torch.float64))
    assert torch.allclose(unit.amax(1), torch.full((2, 3), 0.5, dtype=torch.float64))
    location = torch.tensor([[1.0, 1.5, 10.0], [0.0, 1.6, 20.0]], dtype=torch.float64)
    dims = torch.tensor([[1.5, 1.6, 4.0], [1.2, 1.8, 3.0]], dtype=torch.float64)
    placed = place_mesh(unit, location, dims, torch.zeros(2, dtype=torch.float64))
    # ry = 0: length along x, height up from the bottom centre (y down), width along z.
    assert torch.allclose(placed.amax(1) - placed.amin(1), dims[:, [2, 0, 1]])
    assert torch.allclose(placed[..., 1].amax(1), location[:, 1])
    with pytest.raises(ValueError, match=r"ry must be \(B\) with B=2, got \(3\)"):
        place_mesh(unit, location, dims, torch.zeros(3, dtype=torch.float64))


def test_alpha_and_ry_on_the_real_labels(shared_dir):
    for frame in ("000000", "000001", "000002", "000003"):
        labels = read_labels(shared_dir / "kitti_sample/training/label_2" / f"{frame}.txt")
        cars = labels.select(labels.type == "Car")
        if not len(cars):
            continue
        ry = alpha_to_ry(torch.tensor(cars.alpha), torch.tensor(cars.location))
        difference = torch.remainder(ry - torch.tensor(cars.rotation_y) + math.pi, 2 * math.pi) - math.pi
        assert difference.abs().max() < 0.011


def test_projected_label_boxes_match_the_2d_boxes(shared_dir):
    ious = []
    for frame in ("000000", "000001", "000002", "000003", "000004", "000005"):
        root = shared_dir / "kitti_sample/training"
        labels = read_labels(root / "label_2" / f"{frame}.txt")
        calib = read_calibration(root / "calib" / f"{frame}.txt")
        cars = labels.select((labels.type == "Car") & (labels.truncated < 0.05))
        if not len(cars):
            continue
        corners = torch.tensor(kitti_box_corners(cars.dimensions, cars.location, cars.rotation_y))
        uv = perspective(corners, torch.tensor(calib.P2))
        box = torch.cat([uv.amin(1), uv.amax(1)], 1).numpy()
        gt = cars.bbox
        inter = np.clip(np.minimum(box[:, 2:], gt[:, 2:]) - np.maximum(box[:, :2], gt[:, :2]), 0, None).prod(1)
        union = (box[:, 2:] - box[:, :2]).prod(1) + (gt[:, 2:] - gt[:, :2]).prod(1) - inter
        ious += list(inter / union)
    assert len(ious) >= 3 and min(ious) >= 0.9


def test_boxes_from_variables_at_the_initialisation_and_gradcheck(generator):
    priors = Priors()
    boxes = torch.tensor([[500.0, 150.0, 600.0, 200.0]], dtype=torch.float64)
    out = boxes_from_variables(
        torch.zeros(1, 2, dtype=torch.float64),
        torch.zeros(1, dtype=torch.float64),
        torch.zeros(1, 3, dtype=torch.float64),
        torch.tensor([[0.0, 1.0]], dtype=torch.float64),
        boxes,
        P,
        priors,
    )
    assert out.location[0, 2] == pytest.approx(28.01)
    assert torch.allclose(out.dims, torch.tensor([[1.53, 1.63, 3.88]], dtype=torch.float64))
    assert torch.allclose(perspective(out.location[None], P)[0], torch.tensor([[550.0, 187.5]], dtype=torch.float64))
    variables = [
        torch.randn(s, generator=generator, dtype=torch.float64, requires_grad=True)
        for s in ((2, 2), (2,), (2, 3), (2, 2))
    ]
    two = boxes.expand(2, 4)
    assert torch.autograd.gradcheck(lambda *v: boxes_from_variables(*v, two, P, priors).location, variables)
    assert torch.autograd.gradcheck(lambda *v: boxes_from_variables(*v, two, P, priors).ry, variables)


def test_translation_shift_makes_K_project_like_P(generator):
    points = torch.rand(1, 6, 3, generator=generator, dtype=torch.float64) * 10 + torch.tensor([-5.0, 0, 5])
    shifted = perspective(
        points + translation_shift(P), torch.cat([P[:, :3], torch.zeros(3, 1, dtype=torch.float64)], 1)
    )
    assert torch.allclose(shifted, perspective(points, P), atol=1e-9)
    with pytest.raises(ValueError, match=r"P must be \(3, 4\), got \(3, 3\)"):
        translation_shift(P[:, :3])
