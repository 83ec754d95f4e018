import cv2
import numpy as np
import pytest
import torch

from fit.config import FitConfig
from fit.fitter import FrameFitter
from fit.observe import observe
from fit.evidence.inputs import FrameInputs
from fit.objective.losses import ground_loss
from fit.evidence.road import (
    LEVEL,
    band_scatters,
    band_spreads,
    blend_contacts,
    contact_depths,
    fit_road_plane,
    ground_depths,
    road_depth,
    road_ratios,
    silhouette_depths,
)
from prior.decoder import Decoder
from fit.cues.size_net import SizeEstimate

from tests.fit.synthetic_frame import P2, make_frame, two_cars
from tests.fit.test_fitter import SMALL


def slow_road_depth(P2, size, camera_height, normal=LEVEL):
    """Per pixel: intersect the pixel's ray with the plane normal . X = camera_height of the label frame."""
    K, offset = P2[:, :3], np.linalg.solve(P2[:, :3], P2[:, 3])
    normal = np.asarray(normal) / np.linalg.norm(normal)
    out = np.zeros(size)
    for v in range(size[0]):
        for u in range(0, size[1], 37):
            ray = np.linalg.solve(K, [u, v, 1.0])  # camera-2 frame, z = 1
            if normal @ ray * K[1, 1] > 2:
                # camera-2 point s * ray; label frame X = s * ray - offset on the plane
                out[v, u] = (camera_height + normal @ offset) / (normal @ ray)
    return out


def test_road_depth_known_answer_against_ray_plane_intersection():
    fast = road_depth(P2, (160, 480), 1.65)
    slow = slow_road_depth(P2, (160, 480), 1.65)
    sampled = slow > 0
    assert sampled.sum() > 500
    assert np.allclose(fast[sampled], slow[sampled], rtol=1e-5)
    assert (fast[: int(P2[1, 2]) + 2] == 0).all()  # at and above the horizon
    tilted = (0.03, 0.999, 0.02)  # a road that rises ahead and falls to the right
    fast, slow = road_depth(P2, (160, 480), 1.65, tilted), slow_road_depth(P2, (160, 480), 1.65, tilted)
    sampled = slow > 0
    assert sampled.sum() > 500 and np.allclose(fast[sampled], slow[sampled], rtol=1e-5)
    assert not np.allclose(fast[sampled], road_depth(P2, (160, 480), 1.65)[sampled], rtol=0.01)
    with pytest.raises(ValueError, match="normal must be 3 finite numbers with y > 0"):
        road_depth(P2, (160, 480), 1.65, (0.0, -1.0, 0.0))


def test_road_plane_fit_finds_the_tilt_whatever_the_maps_scale():
    size = (160, 480)
    tilted = np.array([0.02, 1.0, 0.03]) / np.linalg.norm([0.02, 1.0, 0.03])
    truth = road_depth(P2, size, 1.65, tilted)
    masks = np.zeros((1, *size), bool)
    masks[0, 100:130, 200:260] = True
    observed = truth.copy()
    observed[100:130, 200:260] = 7.0  # a car under its mask: never road
    observed[130:160, 0:30] = truth[130:160, 0:30] * 0.8  # a kerb: off the plane, rejected
    for scale in (1.0, 1.15):
        plane = fit_road_plane(scale * observed, masks, P2)
        assert np.allclose(plane.normal, tilted, atol=2e-3) and plane.height == 1.65 and plane.inliers > 1000
    assert fit_road_plane(np.zeros(size, np.float32), masks, P2).normal == LEVEL  # no road: level
    wall = np.where(truth > 0, 5.0 + 0.05 * np.arange(size[1])[None, :], 0).astype(np.float32)
    assert fit_road_plane(wall, masks, P2, max_ratio=100.0).inliers == 0  # far from level: not trusted
    with pytest.raises(ValueError, match=r"masks must be \(M, 160, 480\)"):
        fit_road_plane(observed, masks[:, :10], P2)


def test_ground_loss_measures_the_distance_to_a_tilted_road():
    normal = torch.tensor([0.0, 0.8, 0.6])
    location = torch.tensor([[0.0, 1.65 / 0.8, 0.0], [1.0, 0.0, 1.65 / 0.6 + 1.0]])
    assert torch.allclose(ground_loss(location, 1.65, normal), torch.tensor([0.0, 0.6]), atol=1e-6)
    assert torch.equal(ground_loss(location, 1.65, torch.tensor(LEVEL)), ground_loss(location, 1.65))
    point = location.double().requires_grad_(True)
    assert torch.autograd.gradcheck(lambda x: ground_loss(x + 0.1, 1.65, normal.double()), (point,))
    with pytest.raises(ValueError, match=r"normal must be \(3\), got \(2\)"):
        ground_loss(location, 1.65, normal[:2])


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
    biased = FrameInputs(
        inputs.frame_id, inputs.image, inputs.calib, inputs.detections, (1.25 * true_depth).astype(np.float32)
    )
    plain = FrameFitter(
        exact, decoder, FitConfig(steps=1, depth_init="median", depth_calibration="none", lifter="none")
    )
    calibrated = FrameFitter(
        biased, decoder, FitConfig(steps=1, depth_init="median", depth_calibration="road", lifter="none")
    )
    uncalibrated = FrameFitter(
        biased, decoder, FitConfig(steps=1, depth_init="median", depth_calibration="none", lifter="none")
    )
    assert np.allclose(calibrated.depth_ratio, 1.25, atol=1e-3)
    assert torch.allclose(calibrated.crops.depth, plain.crops.depth, rtol=1e-3)
    assert torch.allclose(calibrated.hypothesis_crops.depth, plain.hypothesis_crops.depth, rtol=1e-3)
    assert torch.allclose(calibrated.boxes().location, plain.boxes().location, atol=0.02)
    assert not torch.allclose(uncalibrated.boxes().location, plain.boxes().location, atol=1.0)
    assert calibrated.run().cars[0].depth_ratio == pytest.approx(1.25, abs=1e-3)


def test_fitter_fits_the_road_plane_only_when_asked():
    torch.manual_seed(0)
    decoder = Decoder(SMALL).eval()
    inputs, _ = make_frame(decoder, two_cars(decoder))
    tilted = (0.0, np.cos(0.03), np.sin(0.03))
    road = road_depth(inputs.calib.P2, inputs.depth.shape, 1.65, tilted)
    depth = np.where(inputs.detections.masks.any(axis=0), inputs.depth, road).astype(np.float32)
    frame = FrameInputs(inputs.frame_id, inputs.image, inputs.calib, inputs.detections, depth)
    level = FrameFitter(frame, decoder, FitConfig(steps=1, ground_weight=1.0))
    fitted = FrameFitter(frame, decoder, FitConfig(steps=1, ground_weight=1.0, road_plane="fitted"))
    unused = FrameFitter(
        frame, decoder, FitConfig(steps=1, road_plane="fitted", ground_weight=0.0, depth_calibration="none")
    )  # nothing uses the road
    assert level.road.normal == LEVEL and unused.road.normal == LEVEL
    assert np.allclose(fitted.road.normal, tilted, atol=2e-3)
    assert fitted.run().cars[0].road_normal == pytest.approx(list(fitted.road.normal))
    with pytest.raises(ValueError, match="road_plane must be one of level, fitted"):
        FitConfig(road_plane="tilted")


def test_contact_depth_known_answer_and_hidden_contacts():
    size = (160, 480)
    masks = np.zeros((4, *size), bool)
    masks[0, 100:131, 40:120] = True  # bottom row 130, columns 40..119
    masks[0, 131, 200:201] = True  # one stray pixel below: a row needs 2 pixels to count
    masks[1, 95:120, 300:360] = True  # its bottom is hidden by car 2 just below it
    masks[2, 120:150, 280:380] = True
    masks[3, 140:160, 400:470] = True  # touches the image's lower edge
    got = contact_depths(masks, np.array([0, 1, 2, 3]), P2)
    K, offset = P2[:, :3], np.linalg.solve(P2[:, :3], P2[:, 3])
    ray = np.linalg.solve(K, [np.median(np.arange(40, 120)), 130.5, 1.0])
    expected = (1.65 + offset[1]) / ray[1]  # the slow way: where the pixel's ray meets the level road
    assert got[0] == pytest.approx(expected, rel=1e-6)
    assert np.isnan(got[1]) and np.isnan(got[3])
    assert got[2] == pytest.approx((1.65 + offset[1]) / np.linalg.solve(K, [329.5, 149.5, 1.0])[1], rel=1e-6)


def test_blend_trusts_a_near_cars_contact_more_than_a_far_ones():
    size = (160, 480)
    truth = road_depth(P2, size, 1.65)
    masks = np.zeros((2, *size), bool)
    masks[0, 110:151, 40:120] = True  # near: its contact 70 rows below the horizon
    masks[1, 88:97, 300:330] = True  # far: 16 rows below it
    contacts = contact_depths(masks, np.array([0, 1]), P2)
    depth = truth.copy()
    depth[masks[0]] = 1.1 * contacts[0]  # the map puts both cars 10 % too far, their road right
    depth[masks[1]] = 1.1 * contacts[1]
    ratios = road_ratios(depth, masks, np.array([[40.0, 110, 120, 151], [300, 88, 330, 97]]), P2)
    assert ratios == pytest.approx([1.0, 1.0], abs=1e-3)
    ground = ground_depths(masks, np.array([0, 1]), P2)
    assert ground.depth == pytest.approx(contacts)
    blended = blend_contacts(ratios, depth, masks, np.array([0, 1]), ground, 0.03)
    weight = np.log(blended) / np.log(1.1)  # the share of the contact in the car's depth
    rows = 360.0 * 1.65 / contacts  # below the horizon: the contact's error is 1.5 px of these
    expected = 0.03**2 / (0.03**2 + (1.5 / rows) ** 2)
    assert weight == pytest.approx(expected, abs=1e-3)
    assert weight[0] > 0.6 and weight[1] < 0.15
    assert blend_contacts(ratios, depth, masks, np.array([0, 1]), ground, 1e-6) == pytest.approx(ratios)


def test_contact_bad_inputs():
    size = (160, 480)
    masks = np.zeros((1, *size), bool)
    with pytest.raises(ValueError, match=r"own must be \(N,\) positions in masks \(0..0\), got \[1\]"):
        contact_depths(masks, np.array([1]), P2)
    with pytest.raises(ValueError, match=r"masks must be \(M, H, W\), got \(160, 480\)"):
        contact_depths(masks[0], np.array([0]), P2)
    ground = ground_depths(masks, np.array([0]), P2)
    with pytest.raises(ValueError, match=r"ratios and ground must be one per car of own \(1,\), got \(2,\) and \(1,\)"):
        blend_contacts(np.ones(2), np.ones(size, np.float32), masks, np.array([0]), ground, 0.03)
    with pytest.raises(ValueError, match=r"map_sigma must be positive, got \[0.0\]"):
        blend_contacts(np.ones(1), np.ones(size, np.float32), masks, np.array([0]), ground, 0.0)
    with pytest.raises(ValueError, match="edge_px must be positive, got 0.0"):
        ground_depths(masks, np.array([0]), P2, edge_px=0.0)
    with pytest.raises(ValueError, match="height_sigmas must be positive"):
        ground_depths(masks, np.array([0]), P2, np.array([1.5]), 0.0)
    with pytest.raises(ValueError, match=r"heights must be \(1,\) metres in \(0, 2 camera_height = 3.3\), got \[3.5\]"):
        silhouette_depths(masks, np.array([0]), P2, np.array([3.5]))
    with pytest.raises(ValueError, match="parts must be an integer >= 2, got 1"):
        band_spreads(np.ones(size, np.float32), masks, np.zeros((0, 4)), P2, parts=1)
    with pytest.raises(ValueError, match=r"boxes must be \(N, 4\), got \(4,\)"):
        band_spreads(np.ones(size, np.float32), masks, np.zeros(4), P2)
    with pytest.raises(ValueError, match="contact_map_sigma"):
        FitConfig(contact_map_sigma=0.0)


def test_fitter_road_and_contact_sees_a_car_off_its_road():
    torch.manual_seed(0)
    decoder = Decoder(SMALL).eval()
    inputs, _ = make_frame(decoder, two_cars(decoder))
    road = road_depth(inputs.calib.P2, inputs.depth.shape, 1.65)
    cars = inputs.detections.masks.any(axis=0)
    depth = np.where(cars, 1.1 * inputs.depth, road).astype(np.float32)  # the cars 10 % too far, the road exact
    frame = FrameInputs(inputs.frame_id, inputs.image, inputs.calib, inputs.detections, depth)
    road_only = FrameFitter(frame, decoder, FitConfig(steps=1, depth_calibration="road"))
    # The road is exact along each band, so the band's ratio is trusted to contact_map_sigma.
    trusting = FrameFitter(frame, decoder, FitConfig(steps=1, depth_calibration="road+contact"))
    both = FrameFitter(frame, decoder, FitConfig(steps=1, depth_calibration="road+contact", contact_map_sigma=0.05))
    assert np.allclose(road_only.depth_ratio, 1.0, atol=1e-3)
    assert (trusting.depth_ratio > 1.003).all() and (trusting.depth_ratio < 1.03).all()
    assert (both.depth_ratio > 1.04).all()  # part of the way: the contact counts by its reliability
    assert torch.allclose(
        both.crops.depth * torch.tensor(both.depth_ratio, dtype=torch.float32)[:, None, None],
        road_only.crops.depth,
        rtol=1e-4,
    )


def test_fitter_leaves_a_cars_depth_tilt_unpaid_where_the_road_shows_the_map_changing():
    torch.manual_seed(0)
    decoder = Decoder(SMALL).eval()
    inputs, _ = make_frame(decoder, two_cars(decoder))
    road = road_depth(inputs.calib.P2, inputs.depth.shape, 1.65)
    true_depth = np.where(inputs.detections.masks.any(axis=0), inputs.depth, road).astype(np.float32)
    # the map's error swings by 8 % over 40 columns: across each car and along the road under it
    swing = np.exp(0.08 * np.sin(np.arange(true_depth.shape[1]) * 2 * np.pi / 80))[None].astype(np.float32)

    def fitter(depth, **change):
        frame = FrameInputs(inputs.frame_id, inputs.image, inputs.calib, inputs.detections, depth)
        settings = {"steps": 1, "depth_calibration": "road+contact", "depth_tilt_spread": 0.02, **change}
        return FrameFitter(frame, decoder, FitConfig(**settings))

    exact, swinging = fitter(true_depth), fitter(true_depth * swing)
    assert exact.observation.tilt_share == pytest.approx([0, 0], abs=1e-6) and exact.tilt_share is None
    assert (swinging.observation.tilt_share > 0.5).all()
    assert torch.allclose(swinging.tilt_share, torch.tensor(swinging.observation.tilt_share, dtype=torch.float32))
    assert [car.depth_tilt_share for car in swinging.run().cars] == pytest.approx(swinging.observation.tilt_share)
    assert (fitter(true_depth * swing, depth_tilt_spread=0.0).observation.tilt_share == 0).all()
    with pytest.raises(ValueError, match="depth_tilt_spread"):
        FitConfig(depth_tilt_spread=-0.01)


def test_band_spread_sees_an_error_that_changes_under_a_car_not_one_scale():
    size = (160, 480)
    truth = road_depth(P2, size, 1.65)
    boxes = np.array([[100.0, 100, 180, 120], [300, 100, 380, 120]])
    none = np.zeros((0, *size), bool)
    assert band_spreads(1.2 * truth, none, boxes, P2) == pytest.approx([0, 0], abs=1e-6)
    # 3 % steps every 30 columns: each band (160 px wide, 4 sections of 40) spans about 4 steps
    steps = truth * 1.03 ** (np.arange(size[1]) // 30)[None]
    spread = band_spreads(steps, none, boxes, P2)
    assert ((spread > 1.0 * np.log(1.03)) & (spread < 2.5 * np.log(1.03))).all()


def test_band_scatter_sees_noise_of_each_pixel_not_a_slow_change_along_the_band():
    size = (160, 480)
    truth = road_depth(P2, size, 1.65)
    boxes = np.array([[100.0, 100, 180, 120], [300, 100, 380, 120], [200, 0, 220, 10]])  # the last: no road under it
    none = np.zeros((0, *size), bool)
    ramp = truth * np.exp(np.linspace(0, 0.1, size[1]))[None]  # 10 % across the frame, under 1 % a section
    noise = np.exp(np.random.default_rng(1).normal(0, 0.02, size))
    assert band_scatters(1.2 * truth, none, boxes, P2) == pytest.approx([0, 0, 0], abs=1e-6)
    assert (band_scatters(ramp, none, boxes, P2) < 0.004).all()
    scatter = band_scatters(ramp * noise, none, boxes, P2)
    assert scatter[:2] == pytest.approx([0.02, 0.02], rel=0.15)
    assert scatter[2] == pytest.approx(np.median(scatter[:2]))  # the others' median
    masked = np.ones((1, *size), bool)  # every pixel a detection's: no road anywhere
    assert band_scatters(ramp * noise, masked, boxes, P2).tolist() == [0.0, 0.0, 0.0]
    with pytest.raises(ValueError, match="parts must be an integer >= 2, got 1"):
        band_scatters(truth, none, boxes, P2, parts=1)


def board_mask(size, P2, depth, height, x=(-0.8, 0.8), grow=0):
    """(H, W) mask of a flat board facing the camera ``depth`` m away, standing ``height`` m high
    on the level road 1.65 m below the camera, its pixels those whose centres it covers; grown
    (or shrunk, grow < 0) by ``grow`` pixels as a detector's mask would be."""
    corners = np.array([[x[0], 1.65 - height, depth, 1.0], [x[1], 1.65, depth, 1.0]])
    projected = corners @ P2.T
    (u0, v0), (u1, v1) = projected[:, :2] / projected[:, 2:]
    rows, columns = np.arange(size[0])[:, None], np.arange(size[1])[None, :]
    mask = (rows >= v0) & (rows <= v1) & (columns >= u0) & (columns <= u1)
    kernel = np.ones((2 * abs(grow) + 1,) * 2, np.uint8)
    if grow:
        mask = (cv2.dilate if grow > 0 else cv2.erode)(mask.astype(np.uint8), kernel).astype(bool)
    return mask


def test_silhouette_depth_known_answer_and_blind_to_a_grown_mask():
    size = (160, 480)
    depth = 9.0
    masks = [board_mask(size, P2, depth, 1.5, grow=g)[None] for g in (0, 2, -2)]  # one frame each
    truth = depth + P2[2, 3]  # the camera's z of the board
    silhouette = np.concatenate([silhouette_depths(m, np.array([0]), P2, np.array([1.5])) for m in masks])
    contact = np.concatenate([contact_depths(m, np.array([0]), P2) for m in masks])
    assert silhouette == pytest.approx(truth, rel=0.015)  # edges within a pixel
    assert np.ptp(silhouette) < 0.005 * truth  # growing or shrinking the mask moves neither sum
    assert np.ptp(contact) > 0.05 * truth  # ... while the contact moves with the bottom edge
    # A height off by 10 % moves the depth by 10 % of height / (2 H - height).
    taller = silhouette_depths(masks[0], np.array([0]), P2, np.array([1.65]))
    plane = 1.65 + np.linalg.solve(P2[:, :3], P2[:, 3])[1]  # the road's distance from the camera centre
    assert taller[0] / silhouette[0] == pytest.approx((2 * plane - 1.65) / (2 * plane - 1.5), rel=1e-6)


def test_silhouette_needs_both_edges_and_ground_falls_back_to_the_contact():
    size = (160, 480)
    masks = np.stack([board_mask(size, P2, 9.0, 1.5, x=(-3.0, -1.4)), board_mask(size, P2, 9.0, 1.5, x=(1.4, 3.0))])
    rows = np.nonzero(masks[1].any(axis=1))[0]
    top_hider = np.zeros(size, bool)
    top_hider[rows.min() - 3 : rows.min(), 200:480] = True  # hides car 1's top edge, not its contact
    masks = np.concatenate([masks, top_hider[None]])
    silhouette = silhouette_depths(masks, np.array([0, 1]), P2, np.array([1.5, 1.5]))
    assert np.isfinite(silhouette[0]) and np.isnan(silhouette[1])
    ground = ground_depths(masks, np.array([0, 1]), P2, np.array([1.5, 1.5]), 0.03)
    contact = ground_depths(masks, np.array([0, 1]), P2)
    assert ground.depth[1] == pytest.approx(contact.depth[1]) and ground.sigma[1] == pytest.approx(contact.sigma[1])
    assert ground.sigma[0] < contact.sigma[0]  # two independent estimates beat one
    assert min(silhouette[0], contact.depth[0]) <= ground.depth[0] <= max(silhouette[0], contact.depth[0])
    empty = ground_depths(np.zeros((1, *size), bool), np.array([0]), P2, np.array([1.5]))
    assert np.isnan(empty.depth[0]) and empty.sigma[0] == np.inf


def test_checked_ground_sigma_grows_where_contact_and_silhouette_disagree():
    size = (160, 480)
    # side by side: one mask right, one 6 px too small all round
    masks = np.stack(
        [board_mask(size, P2, 9.0, 1.5, x=(-3.0, -1.4)), board_mask(size, P2, 9.0, 1.5, x=(1.4, 3.0), grow=-6)]
    )
    own = np.array([0, 1])
    stated = ground_depths(masks, own, P2, np.array([1.5, 1.5]), 0.03)
    checked = ground_depths(masks, own, P2, np.array([1.5, 1.5]), 0.03, checked=True)
    assert checked.depth == pytest.approx(stated.depth)  # the depth itself is unchanged
    assert checked.sigma[0] == pytest.approx(stated.sigma[0])  # a right mask agrees with itself
    assert checked.sigma[1] > 1.5 * stated.sigma[1]  # a shrunk one's contact is 6 px off, its silhouette not
    # one estimate alone has nothing to disagree with
    contact_only = ground_depths(masks, own, P2, checked=True)
    assert contact_only.sigma == pytest.approx(ground_depths(masks, own, P2).sigma)


def test_road_and_contact_takes_each_cars_height_from_the_size_cue():
    torch.manual_seed(0)
    decoder = Decoder(SMALL).eval()
    inputs, _ = make_frame(decoder, two_cars(decoder))
    config = FitConfig(steps=1, depth_calibration="road+contact")
    fitter = FrameFitter(inputs, decoder, config)
    assert fitter.sizes is not None  # the bundled size cue is on by default
    assert fitter.depth_ratio == pytest.approx(observe(inputs, config, sizes=fitter.sizes).depth_ratio)
    count = fitter.num_cars
    tall = SizeEstimate(torch.full((count, 3), 1.9), torch.full((count, 3), 0.01))
    short = SizeEstimate(torch.full((count, 3), 1.2), torch.full((count, 3), 0.01))
    # A taller car whose mask spans the same rows stands nearer: its ground depth falls, so the
    # map's depth over it (the ratio) rises.
    assert (observe(inputs, config, sizes=tall).depth_ratio > observe(inputs, config, sizes=short).depth_ratio).all()
    no_cue = FitConfig(steps=1, depth_calibration="road+contact", size_cue="none")
    mean = observe(inputs, no_cue).depth_ratio  # without a cue: mean_dims' height
    assert observe(inputs, config).sizes is not None  # with none given, observe runs the cue
    assert not np.allclose(mean, observe(inputs, config, sizes=tall).depth_ratio)
