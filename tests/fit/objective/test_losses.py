"""fit.objective.losses: known answers, bad input, shapes, and gradcheck in float64."""

import pytest
import torch

from fit.objective.losses import box_iou, box_loss, depth_loss, dimension_loss, ground_loss, mask_loss, pixel_loss


def test_mask_loss_known_answer_and_gradient():
    alpha = torch.zeros(2, 4, 4)
    alpha[0, :2] = 1
    foreground = torch.zeros(2, 4, 4)
    foreground[:, :2] = 1
    loss = mask_loss(alpha, foreground)
    assert loss.shape == (2,)
    assert torch.allclose(loss, torch.tensor([0.0, 1.0]), atol=1e-5)
    soft = torch.rand(2, 4, 4, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(lambda a: mask_loss(a, foreground.double()), (soft,))
    with pytest.raises(ValueError, match="foreground"):
        mask_loss(alpha, foreground[:, :3])


def test_box_loss_known_answer_margin_and_gradient():
    a = torch.tensor([[0.0, 0, 2, 2], [0, 0, 2, 2]])
    b = torch.tensor([[0.0, 0, 2, 2], [1, 0, 3, 2]])
    assert torch.allclose(box_iou(a, b), torch.tensor([1.0, 1 / 3]))
    assert torch.allclose(box_loss(a, b, 0.1), torch.tensor([0.0, 2 / 3 - 0.1]))
    assert torch.allclose(box_loss(a, b, 0.9), torch.zeros(2))  # within the margin: no pull
    boxes = torch.tensor([[0.1, 0.2, 2.3, 2.1]], dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(lambda x: box_loss(x, b[1:].double(), 0.1), (boxes,))
    with pytest.raises(ValueError, match="detected_boxes"):
        box_loss(a, b[:1], 0.1)


def test_depth_loss_counts_valid_covered_foreground_only():
    rendered = torch.full((2, 2, 2), 10.0)
    observed = torch.tensor([[[12.0, 0.0], [10.0, 50.0]], [[0.0, 0.0], [0.0, 0.0]]])
    foreground = torch.tensor([[[1.0, 1.0], [1.0, 0.0]], [[1.0, 1.0], [1.0, 1.0]]])
    coverage = torch.ones(2, 2, 2)
    loss = depth_loss(rendered, observed, foreground, coverage)
    # car 0: pixels (0,0) |10-12| and (1,0) |10-10|; (0,1) is invalid depth, (1,1) background.
    assert torch.allclose(loss, torch.tensor([1.0, 0.0]))  # car 1 has no valid pixel: 0
    depth = (10 + torch.rand(2, 2, 2, dtype=torch.float64)).requires_grad_(True)
    assert torch.autograd.gradcheck(
        lambda d: depth_loss(d, observed.double(), foreground.double(), coverage.double()), (depth,)
    )
    with pytest.raises(ValueError, match="coverage"):
        depth_loss(rendered, observed, foreground, coverage[0])


def test_centred_depth_loss_ignores_a_per_car_offset_but_not_shape():
    rendered = torch.tensor([[[10.0, 11.0], [12.0, 13.0]], [[20.0, 20.0], [20.0, 20.0]]])
    foreground, coverage = torch.ones(2, 2, 2), torch.ones(2, 2, 2)
    shifted = rendered + torch.tensor([3.0, -5.0])[:, None, None]  # each car off by its own constant
    assert torch.allclose(depth_loss(rendered, shifted, foreground, coverage, centred=True), torch.zeros(2))
    assert torch.allclose(depth_loss(rendered, shifted, foreground, coverage), torch.tensor([3.0, 5.0]))
    # a tilted surface against a flat one: shape errors still cost, the observed centre is its median
    flat = torch.full((1, 2, 2), 30.0)
    loss = depth_loss(rendered[:1], flat, foreground[:1], coverage[:1], centred=True)
    assert torch.allclose(loss, torch.tensor([1.0]))  # |-1|, |0|, |1|, |2| around the median 11
    # an offset with one outlier (a bleeding edge): the median removes the offset, only the outlier costs
    bleed = torch.tensor([[[13.0, 14.0], [15.0, 60.0]]])
    centred = depth_loss(rendered[:1], bleed, foreground[:1], coverage[:1], centred=True)
    assert torch.allclose(centred, torch.tensor([44.0 / 4]))
    depth = (10 + torch.rand(2, 2, 2, dtype=torch.float64)).requires_grad_(True)
    assert torch.autograd.gradcheck(
        lambda d: depth_loss(d, shifted.double(), foreground.double(), coverage.double(), centred=True), (depth,)
    )


def test_depth_loss_leaves_its_share_of_a_tilt_unpaid_and_keeps_the_offset():
    rendered = torch.full((3, 2, 4), 20.0)
    columns = torch.arange(4.0) - 1.5
    tilted = rendered + 0.4 * columns  # deeper to the right: the map's error changes across the car
    ones = torch.ones(3, 2, 4)
    plain = depth_loss(rendered, tilted, ones, ones)
    share = torch.tensor([0.0, 0.5, 1.0])
    # a zero-mean tilt costs (1 - share) of itself; all of it unpaid costs nothing
    assert torch.allclose(depth_loss(rendered, tilted, ones, ones, tilt_share=share), plain * (1 - share), atol=1e-6)
    # the offset always costs: 2 m too far is 2 m, tilted or not
    far = depth_loss(rendered, tilted + 2.0, ones, ones, tilt_share=torch.ones(3))
    assert torch.allclose(far, torch.full((3,), 2.0), atol=1e-5)
    # slope and offset are the compared pixels': without the invalid first column (observed 0)
    # the residual is 0.2, -0.2, -0.6 m, whose tilt goes and whose mean, -0.2 m, stays
    holed = tilted.clone()
    holed[:, :, 0] = 0.0
    unpaid = depth_loss(rendered, holed, ones, ones, tilt_share=torch.ones(3))
    assert torch.allclose(unpaid, torch.full((3,), 0.2), atol=1e-5)
    depth = (20 + torch.rand(3, 2, 4, dtype=torch.float64)).requires_grad_(True)
    assert torch.autograd.gradcheck(
        lambda d: depth_loss(d, tilted.double(), ones.double(), ones.double(), tilt_share=share.double()), (depth,)
    )
    with pytest.raises(ValueError, match=r"tilt_share must lie in \[0, 1\]"):
        depth_loss(rendered, tilted, ones, ones, tilt_share=torch.tensor([0.0, 0.5, 1.5]))
    with pytest.raises(ValueError, match="tilt_share"):
        depth_loss(rendered, tilted, ones, ones, tilt_share=torch.ones(2))


def test_pixel_loss_background_costs_nothing():
    observed = torch.rand(1, 3, 3, 3)
    assert torch.allclose(pixel_loss(torch.zeros(1, 3, 3, 3), torch.zeros(1, 3, 3), observed), torch.zeros(1))
    white = torch.ones(1, 3, 3, 3)
    loss = pixel_loss(white, torch.ones(1, 3, 3), torch.zeros(1, 3, 3, 3))
    assert torch.allclose(loss, torch.ones(1))
    rgb = torch.rand(1, 3, 3, 3, dtype=torch.float64, requires_grad=True)
    alpha = torch.rand(1, 3, 3, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(lambda c, a: pixel_loss(c * a[..., None], a, observed.double()), (rgb, alpha))
    with pytest.raises(ValueError, match="observed_rgb"):
        pixel_loss(white, torch.ones(1, 3, 3), torch.zeros(1, 3, 3))


def test_dimension_and_ground_losses():
    mean = torch.tensor([1.53, 1.63, 3.88])
    assert torch.allclose(dimension_loss(torch.tensor([[1.53, 1.73, 3.58]]), mean), torch.tensor([0.4]))
    location = torch.tensor([[2.0, 1.65, 30.0], [-1.0, 1.35, 10.0], [0.0, 2.0, 5.0]])
    assert torch.allclose(ground_loss(location, 1.65), torch.tensor([0.0, 0.3, 0.35]))
    point = torch.tensor([[0.3, 1.2, 20.0]], dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(lambda x: ground_loss(x, 1.65), (point,))
    with pytest.raises(ValueError, match=r"location must be \(B, 3\)"):
        ground_loss(location[:, :2], 1.65)
    with pytest.raises(ValueError, match="camera_height"):
        ground_loss(location, 0.0)
    with pytest.raises(ValueError, match="dims"):
        dimension_loss(mean, mean)


def test_gaussian_dimension_prior_fades_at_the_mean():
    mean, std = torch.tensor([1.53, 1.63, 3.88]), torch.tensor([0.14, 0.10, 0.43])
    # One standard deviation of length costs 0.5; its gradient is 1 / std there and 0 at the mean.
    assert torch.allclose(dimension_loss(torch.tensor([[1.53, 1.63, 4.31]]), mean, std), torch.tensor([0.5]))
    dims = torch.tensor([[1.53, 1.63, 3.88], [1.53, 1.63, 4.31]], dtype=torch.float64, requires_grad=True)
    dimension_loss(dims, mean.double(), std.double()).sum().backward()
    assert torch.allclose(dims.grad[:, 2], torch.tensor([0.0, 1 / 0.43], dtype=torch.float64), atol=1e-5)
    l1 = torch.tensor([[1.53, 1.63, 3.8801]], requires_grad=True)
    dimension_loss(l1, mean).sum().backward()
    assert l1.grad[0, 2] == 1.0  # the paper's L1 pulls as hard a millimetre from the mean as a metre
    assert torch.autograd.gradcheck(lambda d: dimension_loss(d, mean.double(), std.double()), (dims,))
    with pytest.raises(ValueError, match=r"std_dims must be \(3\), got \(2\)"):
        dimension_loss(dims.detach(), mean.double(), std[:2].double())


def test_student_dimension_prior_is_the_gaussian_near_the_mean_and_lets_go_far_from_it():
    from fit.objective.losses import STUDENT_DOF

    mean, std = torch.tensor([1.53, 1.63, 3.88], dtype=torch.float64), torch.tensor([0.14, 0.10, 0.43]).double()
    z = torch.tensor([0.01, 1.0, 2.0**0.5, 4.0], dtype=torch.float64)
    dims = (mean + torch.zeros(4, 3, dtype=torch.float64)).clone()
    dims[:, 2] = mean[2] + z * std[2]
    dims.requires_grad_(True)
    loss = dimension_loss(dims, mean, std, dof=STUDENT_DOF)
    assert torch.allclose(loss, torch.log1p(z**2 / 2))  # the known answer, dof 2
    loss.sum().backward()
    pull = dims.grad[:, 2] * std[2]  # d loss / d z
    gaussian = z
    assert torch.allclose(pull, z / (1 + z**2 / 2))
    assert float(pull[0]) == pytest.approx(float(gaussian[0]), rel=1e-3)  # the Gaussian near the mean
    assert float(pull.max()) == pytest.approx(2.0**0.5 / 2) and pull[3] < 0.25 * gaussian[3]  # lets a 4-sd car go
    assert torch.autograd.gradcheck(lambda d: dimension_loss(d, mean, std, dof=STUDENT_DOF), (dims,))
    with pytest.raises(ValueError, match="dof must be > 0, got 0.0"):
        dimension_loss(dims.detach(), mean, std, dof=0.0)
