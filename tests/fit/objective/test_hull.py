from dataclasses import replace

import numpy as np
import pytest
import torch

from fit.config import FitConfig
from fit.fitter import FrameFitter
from fit.objective.hull import HullPoints, hull_loss
from fit.evidence.lifted_points import hull_points, map_trust
from fit.parameters import place_mesh
from fit.evidence.road import road_depth

from tests.fit.synthetic_frame import make_frame, two_cars
from tests.fit.test_fitter import decoder  # noqa: F401  (the module's small decoder fixture)


def slow_hull(location, dims, ry, points, valid, trust, cap, slack=None):
    """Point by point: each point taken into the box's own frame by the inverse rotation."""
    out = []
    for b in range(location.shape[0]):
        c, s = np.cos(ry[b]), np.sin(ry[b])
        inverse = np.array([[c, 0, -s], [0, 1, 0], [s, 0, c]])  # rotation_y(ry) transposed
        total, count = 0.0, 0
        for k in range(points.shape[1]):
            if not valid[b, k]:
                continue
            local = inverse @ (points[b, k] - location[b])
            outside = max(abs(local[0]) - dims[b, 2] / 2, 0) + max(abs(local[2]) - dims[b, 1] / 2, 0)
            if slack is not None:
                outside = max(outside - slack[b] * np.linalg.norm(points[b, k]), 0)
            total += min(outside, cap)
            count += 1
        out.append(trust[b] * total / max(count, 1))
    return np.array(out)


def random_case(dtype=torch.float32, seed=0):
    g = torch.Generator().manual_seed(seed)
    location = torch.tensor([[2.0, 1.6, 15.0], [-3.0, 1.7, 25.0]], dtype=dtype)
    dims = torch.tensor([[1.5, 1.7, 4.0], [1.6, 1.8, 4.6]], dtype=dtype)
    ry = torch.tensor([0.4, -2.0], dtype=dtype)
    points = location[:, None] + 3.0 * (torch.rand(2, 40, 3, generator=g, dtype=dtype) - 0.5)
    valid = (torch.rand(2, 40, generator=g) > 0.2).to(dtype)
    trust = torch.tensor([1.0, 0.3], dtype=dtype)
    return location, dims, ry, HullPoints(points, valid, trust)


def test_hull_loss_matches_the_point_by_point_reference():
    location, dims, ry, hull = random_case()
    fast = hull_loss(location, dims, ry, hull, cap=0.4)
    slow = slow_hull(*(t.numpy() for t in (location, dims, ry, hull.points, hull.valid, hull.trust)), cap=0.4)
    assert fast.numpy() == pytest.approx(slow, abs=1e-5)
    assert (fast > 0).all()


def test_hull_loss_with_margins_matches_the_reference_and_a_point_within_its_margin_pulls_not():
    location, dims, ry, hull = random_case(seed=3)
    slack = torch.tensor([0.01, 0.005])  # 15 and 12.5 cm at 15 and 25 m
    fast = hull_loss(location, dims, ry, replace(hull, slack=slack), cap=0.4)
    slow = slow_hull(*(t.numpy() for t in (location, dims, ry, hull.points, hull.valid, hull.trust)), 0.4, slack)
    assert fast.numpy() == pytest.approx(slow, abs=1e-5)
    assert (fast < hull_loss(location, dims, ry, hull, cap=0.4)).all()
    # 0.5 m past the front, 10.3 m away: a slack of 0.03 m / m leaves 0.19 m of pull, 0.05 none.
    box = torch.tensor([[0.0, 1.6, 10.0]]), torch.tensor([[1.5, 1.6, 4.0]]), torch.zeros(1)
    point = HullPoints(torch.tensor([[[2.5, 1.0, 10.0]]]), torch.ones(1, 1), torch.ones(1))
    reach = float(np.linalg.norm([2.5, 1.0, 10.0]))
    pull = hull_loss(*box, replace(point, slack=torch.tensor([0.03])), cap=1.0).item()
    assert pull == pytest.approx(0.5 - 0.03 * reach, abs=1e-6)
    assert hull_loss(*box, replace(point, slack=torch.tensor([0.05])), cap=1.0).item() == 0.0
    with pytest.raises(ValueError, match="hull.slack"):
        hull_loss(*box, replace(point, slack=torch.zeros(2)), cap=1.0)
    assert replace(point, slack=torch.tensor([0.5])).expand(3).slack.tolist() == [0.5] * 3


def test_a_box_holding_its_own_mesh_costs_nothing_and_a_short_one_pays():
    unit = torch.rand(1, 300, 3, generator=torch.Generator().manual_seed(1)) - 0.5
    location, dims, ry = torch.tensor([[3.0, 1.6, 20.0]]), torch.tensor([[1.5, 1.7, 4.2]]), torch.tensor([0.7])
    hull = HullPoints(place_mesh(unit, location, dims, ry), torch.ones(1, 300), torch.ones(1))
    assert hull_loss(location, dims, ry, hull, cap=0.5).item() == 0.0
    short = dims * torch.tensor([1.0, 1.0, 0.8])
    assert hull_loss(location, short, ry, hull, cap=0.5).item() > 0.02
    # A car without points and a car of trust 0 cost nothing.
    empty = HullPoints(hull.points, torch.zeros(1, 300), torch.ones(1))
    distrusted = replace(hull, trust=torch.zeros(1))
    assert (
        hull_loss(location, short, ry, empty, 0.5).item() == hull_loss(location, short, ry, distrusted, 0.5).item() == 0
    )


def test_hull_loss_pulls_the_length_out_and_a_point_beyond_the_cap_not_at_all():
    location, ry = torch.tensor([[0.0, 1.6, 10.0]]), torch.zeros(1)
    dims = torch.tensor([[1.5, 1.6, 4.0]], requires_grad=True)
    near = HullPoints(torch.tensor([[[2.3, 1.0, 10.0]]]), torch.ones(1, 1), torch.ones(1))  # 0.3 m past the front
    hull_loss(location, dims, ry, near, cap=0.5).sum().backward()
    assert dims.grad.tolist() == [[0.0, 0.0, -0.5]]
    dims.grad = None
    far = replace(near, points=torch.tensor([[[5.0, 1.0, 10.0]]]))  # 3 m past it: a bleeding edge
    hull_loss(location, dims, ry, far, cap=0.5).sum().backward()
    assert dims.grad.abs().sum().item() == 0.0


def test_hull_loss_gradcheck_in_float64():
    location, dims, ry, hull = random_case(torch.float64, seed=2)
    inputs = [t.clone().requires_grad_(True) for t in (location, dims, ry)]
    assert torch.autograd.gradcheck(lambda a, b, c: hull_loss(a, b, c, hull, cap=10.0), inputs)
    slack = replace(hull, slack=torch.tensor([0.01, 0.002], dtype=torch.float64))
    assert torch.autograd.gradcheck(lambda a, b, c: hull_loss(a, b, c, slack, cap=10.0), inputs)


def test_hull_loss_rejects_bad_inputs():
    location, dims, ry, hull = random_case()
    with pytest.raises(ValueError, match="cap must be > 0, got 0"):
        hull_loss(location, dims, ry, hull, cap=0)
    with pytest.raises(ValueError, match="hull.points"):
        hull_loss(location, dims, ry, replace(hull, points=hull.points[:, :, :2]), cap=1.0)
    with pytest.raises(ValueError, match="ry"):
        hull_loss(location, dims, ry[:1], hull, cap=1.0)


def test_map_trust_known_answers_and_bad_inputs():
    trust = map_trust(np.array([1.0, np.exp(0.005)]), np.array([0.0, 0.0]), 0.005)
    assert trust.tolist() == pytest.approx([1.0, np.exp(-0.5)])
    assert map_trust(np.array([0.9]), np.array([0.05]), 0.005)[0] < 1e-20  # a monocular map, off by 10 %
    with pytest.raises(ValueError, match="road_ratio and spread must have one shape"):
        map_trust(np.ones(2), np.zeros(3), 0.005)
    with pytest.raises(ValueError, match="road_ratio must be positive"):
        map_trust(np.array([0.0]), np.zeros(1), 0.005)
    with pytest.raises(ValueError, match="sigma must be > 0, got -1"):
        map_trust(np.ones(1), np.zeros(1), -1)


def test_hull_points_lift_the_eroded_mask_through_the_calibrated_depth():
    P = np.array([[700.0, 0, 600, 0], [0, 700, 180, 0], [0, 0, 1, 0]])
    depth = np.full((300, 1200), 20.0, np.float32)
    masks = np.zeros((2, 300, 1200), bool)
    masks[1, 200:205, 650:660] = True
    hull = hull_points(depth, masks, np.array([1, 0]), P, np.array([2.0, 1.0]), np.array([0.7, 1.0]), count=1000)
    assert hull.points.shape == (2, 1000, 3) and hull.valid.shape == (2, 1000)
    assert hull.valid[0].sum().item() == 3 * 8 and hull.valid[1].sum().item() == 0  # eroded by 1 px; no pixels
    first = hull.points[0, 0].tolist()  # pixel (651, 201) at 20 / 2 = 10 m
    assert first == pytest.approx([(651 - 600) * 10 / 700, (201 - 180) * 10 / 700, 10.0], rel=1e-6)
    assert hull.trust.tolist() == pytest.approx([0.7, 1.0])
    thin = hull_points(depth, masks, np.array([1]), P, np.ones(1), np.ones(1), count=5, erode_px=0)
    assert thin.valid.sum().item() == 5  # 50 pixels, 5 kept evenly
    assert thin.slack is None
    slack = hull_points(depth, masks, np.array([1]), P, np.ones(1), np.ones(1), np.array([0.02]), count=5)
    assert slack.slack.tolist() == pytest.approx([0.02])
    with pytest.raises(ValueError, match=r"slack must be \(1,\) and >= 0"):
        hull_points(depth, masks, np.array([1]), P, np.ones(1), np.ones(1), np.array([-0.1]))
    with pytest.raises(ValueError, match=r"depth_ratio and trust must be \(1,\)"):
        hull_points(depth, masks, np.array([1]), P, np.ones(2), np.ones(1))
    with pytest.raises(ValueError, match="masks must be"):
        hull_points(depth, masks[:, :10], np.array([1]), P, np.ones(1), np.ones(1))


def test_the_fitter_weighs_the_hull_by_the_maps_trust(decoder):  # noqa: F811
    inputs, _ = make_frame(decoder, two_cars(decoder))
    cars = inputs.detections.masks.any(axis=0)
    road = road_depth(inputs.calib.P2, cars.shape, 1.6)  # the cars stand on y = 1.6
    inputs = replace(inputs, depth=np.where(cars, inputs.depth, np.where(road > 0, road, 60.0)).astype(np.float32))
    config = FitConfig(
        camera_height=1.6, steps=2, hypotheses=("h",), size_cue="none", heading_cue="none", hull_weight=1.0
    )
    exact = FrameFitter(inputs, decoder, config)
    assert exact.observation.hull.trust.tolist() == pytest.approx([1.0, 1.0], abs=1e-3)
    assert exact.observation.hull.valid.sum(dim=1).min().item() > 50
    bent = replace(
        inputs, depth=(inputs.depth * np.exp(np.linspace(0, 0.2, inputs.depth.shape[1]))[None]).astype(np.float32)
    )
    assert FrameFitter(bent, decoder, config).observation.hull.trust.max().item() < 0.5
    noise = np.exp(np.random.default_rng(0).normal(0, 0.01, inputs.depth.shape))  # 1 % a pixel: a slack of 1 %
    noisy = FrameFitter(replace(inputs, depth=(inputs.depth * noise).astype(np.float32)), decoder, config)
    assert noisy.observation.hull.slack.numpy() == pytest.approx([0.01, 0.01], rel=0.2)
    fit = exact.run()
    assert all(car.hull_trust == pytest.approx(1.0, abs=1e-3) and "hull" in car.losses for car in fit.cars)
    assert all(car.hull_slack == pytest.approx(0.0, abs=1e-4) for car in fit.cars)
    assert FrameFitter(inputs, decoder, replace(config, hull_weight=0.0)).observation.hull is None
