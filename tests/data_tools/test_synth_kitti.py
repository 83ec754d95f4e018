import json
import math

import cv2
import numpy as np
import pytest

from data_tools.kitti import projected_boxes, read_calibration, read_frame_ids, read_labels
from fit import image_overlap
from data_tools.make_cars import write_car
from data_tools.noise import PRESETS, abs_rel, noise_from_dict, noisy_depth
from data_tools.synth_kitti import CAMERA_HEIGHT, CALIBRATION
from data_tools.synth_kitti_cli import depth_to_png, main as synth_main, png_to_depth


@pytest.fixture(scope="module")
def synth(tmp_path_factory):
    root = tmp_path_factory.mktemp("synth")
    cars = root / "cars"
    for i in range(6):
        write_car(cars, 0, i)
    out_none = root / "none"
    out_default = root / "default"
    assert (
        synth_main(["--out", str(out_none), "--frames", "3", "--seed", "4", "--noise", "none", "--cars", str(cars)])
        == 0
    )
    assert synth_main(["--out", str(out_default), "--frames", "2", "--seed", "4", "--cars", str(cars)]) == 0
    return out_none, out_default, cars


def _frame(out, frame_id):
    training = out / "training"
    labels = read_labels(training / "label_2" / f"{frame_id}.txt")
    calib = read_calibration(training / "calib" / f"{frame_id}.txt")
    detections = np.load(training / "detections" / f"{frame_id}.npz")
    return labels, calib, detections


@pytest.mark.slow
def test_layout_and_split(synth):
    out, _, cars = synth
    ids = read_frame_ids(out / "ImageSets" / "val.txt")
    assert ids == ["000000", "000001", "000002"]
    for sub in ("image_2", "calib", "label_2", "depth", "depth_gt", "detections"):
        assert len([p for p in (out / "training" / sub).iterdir() if p.is_file()]) == 3, sub
    preview = cv2.imread(str(out / "training" / "depth" / "preview" / "000000.png"))
    assert preview.shape == (375, 1242, 3) and preview.std() > 10  # a coloured picture, not a blank one
    image = cv2.imread(str(out / "training" / "image_2" / "000000.png"))
    assert image.shape == (375, 1242, 3)
    coco = json.loads((out / "training" / "detections.json").read_text())
    assert {d["category_id"] for d in coco} == {3} and {d["image_id"] for d in coco} <= {0, 1, 2}
    # One model id a label row, None exactly on the DontCare rows, every id one of the cars'.
    models = json.loads((out / "training" / "label_models.json").read_text())
    assert sorted(models) == ids
    car_ids = {p.name for p in (cars / "02958343").iterdir()}
    for frame_id in ids:
        labels = read_labels(out / "training" / "label_2" / f"{frame_id}.txt")
        assert len(models[frame_id]) == len(labels)
        for kind, model in zip(labels.type, models[frame_id]):
            assert (model is None) == (kind == "DontCare") and (model is None or model in car_ids)


def test_labels_alpha_projection_and_visible_boxes(synth):
    out, _, _ = synth
    cars_checked = 0
    ious, close = [], []
    for frame_id in ("000000", "000001", "000002"):
        labels, calib, detections = _frame(out, frame_id)
        assert np.allclose(calib.P2, CALIBRATION.P2, atol=1e-9)
        objects = labels.select(labels.type != "DontCare")
        assert len(objects) > 0
        wrapped = (
            objects.alpha - (objects.rotation_y - np.arctan2(objects.location[:, 0], objects.location[:, 2])) + math.pi
        ) % (2 * math.pi) - math.pi
        assert np.abs(wrapped).max() < 0.011
        assert np.allclose(objects.location[:, 1], CAMERA_HEIGHT)  # standing on the road
        # With --noise none every car is detected with its exact visible mask, in label order.
        assert len(detections["masks"]) == len(objects)
        projected_iou = image_overlap(projected_boxes(objects, calib), objects.bbox)
        for i in range(len(objects)):
            mask = detections["masks"][i]
            ys, xs = np.nonzero(mask)
            assert np.allclose(
                objects.bbox[i], [xs.min() - 0.5, ys.min() - 0.5, xs.max() + 0.5, ys.max() + 0.5], atol=0.005
            )
            assert np.allclose(detections["boxes"][i], objects.bbox[i])
            if objects.truncated[i] == 0 and objects.occluded[i] == 0:
                # The 3D box projected through the full P2 (camera 2's offset included) bounds the
                # visible car tightly. Close up, the box's bottom corners (ahead of the wheels'
                # ground contact) project well below the visible car, so the tight check is for
                # cars beyond 15 m.
                (ious if objects.location[i, 2] > 15 else close).append(projected_iou[i])
                cars_checked += 1
    assert cars_checked >= 3
    # A rounded body sits a little inside its box, and the box spans the mirrors, which stand
    # out of the body only at the beltline.
    assert len(ious) >= 3 and np.mean(ious) >= 0.86 and min(ious) >= 0.8, ious
    assert min(close, default=1.0) >= 0.75, close


def test_road_depth_is_analytic(synth):
    out, _, _ = synth
    depth = png_to_depth(cv2.imread(str(out / "training" / "depth_gt" / "000000.png"), cv2.IMREAD_UNCHANGED))
    K = CALIBRATION.P2[:, :3]
    offset = np.linalg.solve(K, CALIBRATION.P2[:, 3])  # camera 2 sits at -offset in the label frame
    # Bottom rows at the image centre are the road plane y = 1.65 m: z = fy * h / (v - cy).
    for row in (360, 340, 300):
        expected = K[1, 1] * (CAMERA_HEIGHT + offset[1]) / (row - K[1, 2])
        assert depth[row, 620] == pytest.approx(expected, abs=1 / 256 + 1e-3 * expected)


def test_depth_png_and_rle_round_trips(synth):
    from pycocotools import mask as mask_utils

    depth = np.array([[0.0, 1.0, 80.123], [255.9, 300.0, -1.0]], dtype=np.float32)
    back = png_to_depth(depth_to_png(depth))
    assert back[0, 0] == 0 and back[1, 2] == 0
    assert np.abs(back[0, 1:] - depth[0, 1:]).max() <= 0.5 / 256
    assert back[1, 1] == pytest.approx(65535 / 256)
    out, _, _ = synth
    coco = json.loads((out / "training" / "detections.json").read_text())
    detections = np.load(out / "training" / "detections" / "000000.npz")
    frame0 = [d for d in coco if d["image_id"] == 0]
    for det, mask in zip(frame0, detections["masks"]):
        rle = {"size": det["segmentation"]["size"], "counts": det["segmentation"]["counts"].encode()}
        assert np.array_equal(mask_utils.decode(rle).astype(bool), mask)


@pytest.mark.slow
def test_default_noise_degrades_inputs_and_is_deterministic(synth, tmp_path):
    out_none, out_default, cars = synth
    gt = png_to_depth(cv2.imread(str(out_default / "training" / "depth_gt" / "000000.png"), cv2.IMREAD_UNCHANGED))
    est = png_to_depth(cv2.imread(str(out_default / "training" / "depth" / "000000.png"), cv2.IMREAD_UNCHANGED))
    assert 0.03 < abs_rel(est, gt) < 0.2
    summary = json.loads((out_default / "synth_summary.json").read_text())
    assert summary["noise"] == "default" and summary["depth_abs_rel"] > 0.03
    exact = png_to_depth(cv2.imread(str(out_none / "training" / "depth" / "000000.png"), cv2.IMREAD_UNCHANGED))
    exact_gt = png_to_depth(cv2.imread(str(out_none / "training" / "depth_gt" / "000000.png"), cv2.IMREAD_UNCHANGED))
    assert np.array_equal(exact, exact_gt)
    again = tmp_path / "again"
    assert synth_main(["--out", str(again), "--frames", "2", "--seed", "4", "--cars", str(cars)]) == 0
    for sub in ("image_2/000001.png", "label_2/000001.txt", "depth/000001.png"):
        assert (again / "training" / sub).read_bytes() == (out_default / "training" / sub).read_bytes()


def test_noise_config_is_strict(tmp_path):
    assert noise_from_dict("none", None).depth is None
    custom = noise_from_dict("default", {"depth": {"field_sigma": 0.2}})
    assert custom.depth.field_sigma == 0.2 and custom.detector == PRESETS["default"].detector
    with pytest.raises(ValueError, match="unknown key 'fild_sigma'"):
        noise_from_dict("default", {"depth": {"fild_sigma": 0.2}})
    with pytest.raises(ValueError, match="noise preset"):
        noise_from_dict("extreme", None)
    config = tmp_path / "bad.yaml"
    config.write_text("scene:\n  cars_per_frame: 3\n  flying_cars: 2\n")
    assert synth_main(["--out", str(tmp_path / "x"), "--frames", "1", "--config", str(config)]) == 2
    assert not (tmp_path / "x").exists()  # nothing is written before the config is known to be good
    rng = np.random.default_rng(0)
    depth = np.full((20, 30), 10.0, np.float32)
    depth[:, :5] = 0
    noisy = noisy_depth(depth, PRESETS["harsh"].depth, rng)
    assert (noisy[:, :5] == 0).all() and (noisy[:, 5:] > 0).all()


def test_depth_bleed_acts_at_discontinuities_only():
    from dataclasses import replace

    from data_tools.noise import DepthNoise

    quiet = DepthNoise(scale_sigma=0.0, field_sigma=0.0, pixel_sigma=0.0, far_dropout=0.0, bleed_px=3)
    # A road seen from 1.65 m: 4-8 % deeper each row up, no discontinuity anywhere.
    rows = np.arange(40, 0, -1, dtype=np.float32)[:, None]
    road = np.repeat(700 * 1.65 / (rows + 20), 60, axis=1).astype(np.float32)
    assert np.array_equal(
        noisy_depth(road, quiet, np.random.default_rng(0)),
        noisy_depth(road, replace(quiet, bleed_px=0), np.random.default_rng(0)),
    )
    # A car 10 m away in front of a wall 30 m away: the wall's depth near the car is pulled
    # nearer, the car itself and the wall far from it are untouched.
    scene = np.full((40, 60), 30.0, np.float32)
    scene[10:30, 20:40] = 10.0
    bled = noisy_depth(scene, quiet, np.random.default_rng(0))
    assert np.array_equal(bled[10:30, 20:40], scene[10:30, 20:40])
    assert (bled[10:30, 17:20] < 30.0).all() and (bled[10:30, 17:20] >= 10.0).all()
    assert np.array_equal(bled[:, :16], scene[:, :16])


def test_bundled_config_lists_every_default():
    import yaml
    from pathlib import Path

    from data_tools.noise import PRESETS
    from data_tools.synth_kitti import SceneConfig, scene_from_dict

    values = yaml.safe_load((Path(__file__).resolve().parents[2] / "configs" / "synth_kitti.yaml").read_text())
    assert scene_from_dict(values["scene"]) == SceneConfig()
    assert noise_from_dict("default", values["noise"]) == PRESETS["default"]


def test_ground_is_closed_below_the_horizon(synth):
    out, _, _ = synth
    K = CALIBRATION.P2[:, :3]
    for frame_id in ("000000", "000001", "000002"):
        depth = png_to_depth(cv2.imread(str(out / "training" / "depth_gt" / f"{frame_id}.png"), cv2.IMREAD_UNCHANGED))
        # Every pixel a few rows below the horizon sees road, pavement, verge, a building or a car.
        below = depth[int(K[1, 2]) + 12 :]  # nearer than about 100 m (the scene ends at 150 m)
        # (A stray pixel where two ground quads meet can fall through; the old gap was a strip
        # of thousands.)
        assert (below == 0).sum() <= 5, f"frame {frame_id}: {(below == 0).sum()} empty ground pixels"


@pytest.mark.slow
def test_rerun_into_its_own_folder_cleans_stale_frames(synth, tmp_path):
    _, _, cars = synth
    out = tmp_path / "s"
    assert synth_main(["--out", str(out), "--frames", "2", "--seed", "1", "--noise", "none", "--cars", str(cars)]) == 0
    assert synth_main(["--out", str(out), "--frames", "1", "--seed", "1", "--noise", "none", "--cars", str(cars)]) == 0
    assert sorted(p.name for p in (out / "training" / "image_2").iterdir()) == ["000000.png"]
    assert read_frame_ids(out / "ImageSets" / "val.txt") == ["000000"]


def test_depth_family_errors_have_their_structure():
    from dataclasses import replace

    from data_tools.noise import DEPTH_FAMILY, PRESETS, DepthNoise

    exact = DepthNoise(scale_sigma=0.0, field_sigma=0.0, pixel_sigma=0.0, far_dropout=0.0, bleed_px=0)
    scene = np.full((32, 48), 30.0, np.float32)
    instances = np.zeros(scene.shape, np.int32)
    scene[8:20, 8:20], instances[8:20, 8:20] = 10.0, 1
    scene[10:24, 28:44], instances[10:24, 28:44] = 15.0, 2
    # Per-object offsets: one factor per object, the background untouched.
    out = noisy_depth(scene, replace(exact, object_sigma=0.05), np.random.default_rng(0), instances)
    ratio = out / scene
    assert np.array_equal(out[instances == 0], scene[instances == 0])
    for k in (1, 2):
        assert np.ptp(ratio[instances == k]) < 1e-6 and abs(ratio[instances == k][0] - 1) < 0.2
    assert ratio[instances == 1][0] != ratio[instances == 2][0]
    with pytest.raises(ValueError, match="object_sigma needs instances"):
        noisy_depth(scene, replace(exact, object_sigma=0.05), np.random.default_rng(0))
    # A frame-wide scale within the bound.
    out = noisy_depth(scene, replace(exact, scale_bias=0.1), np.random.default_rng(1))
    assert np.ptp(out / scene) < 1e-6 and 0.9 <= (out / scene)[0, 0] <= 1.1
    # Holes come in 8 x 8 blocks; a sparse map keeps its share of pixels, exactly.
    holes = noisy_depth(scene, replace(exact, hole_fraction=0.3), np.random.default_rng(2)) == 0
    blocks = holes.reshape(4, 8, 6, 8).transpose(0, 2, 1, 3).reshape(24, 64)
    assert 0 < holes.mean() < 0.7 and ((blocks.all(axis=1)) | (~blocks.any(axis=1))).all()
    big = np.full((200, 300), 20.0, np.float32)
    sparse = noisy_depth(big, replace(exact, sparse_fraction=0.05), np.random.default_rng(3))
    assert 0.04 < (sparse > 0).mean() < 0.06 and np.array_equal(sparse[sparse > 0], big[sparse > 0])
    # The three presets draw nothing new: passing the instance map changes none of them.
    for name in ("default", "harsh"):
        with_map = noisy_depth(scene, PRESETS[name].depth, np.random.default_rng(4), instances)
        assert np.array_equal(with_map, noisy_depth(scene, PRESETS[name].depth, np.random.default_rng(4)))
    assert set(DEPTH_FAMILY) <= set(PRESETS) and all(
        PRESETS[n].detector == PRESETS["default"].detector for n in DEPTH_FAMILY
    )


DEFAULT_SUM, DEFAULT_ZEROS = 23987.14, 60  # recorded before the depth family's fields existed


def test_default_depth_noise_is_unchanged():
    # A known answer recorded from the default preset on a small scene (seed 0): the depth
    # family's new fields must leave the presets' maps as they were.
    from data_tools.noise import PRESETS

    scene = np.linspace(5.0, 70.0, 24 * 32, dtype=np.float32).reshape(24, 32)
    out = noisy_depth(scene, PRESETS["default"].depth, np.random.default_rng(0))
    assert round(float(out.sum()), 2) == DEFAULT_SUM and int((out == 0).sum()) == DEFAULT_ZEROS


@pytest.mark.slow
def test_a_tall_model_without_a_body_type_is_labelled_van(tmp_path):
    import trimesh

    # A ShapeNet-layout box the size of an ambulance, its json without a "type".
    folder = tmp_path / "cars" / "02958343" / "boxvan" / "models"
    folder.mkdir(parents=True)
    trimesh.creation.box(extents=(0.4, 0.4, 1.0)).export(folder / "model_normalized.obj")
    (folder / "model_normalized.json").write_text(json.dumps({"metric_dimensions_hwl": [2.9, 2.4, 7.0]}))
    out = tmp_path / "out"
    assert (
        synth_main(
            ["--out", str(out), "--frames", "2", "--seed", "3", "--noise", "none", "--cars", str(tmp_path / "cars")]
        )
        == 0
    )
    kinds = [k for f in ("000000", "000001") for k in read_labels(out / "training" / "label_2" / f"{f}.txt").type]
    assert kinds and set(kinds) <= {"Van", "DontCare"} and "Van" in kinds


def test_length_scale_stretches_each_car_along_its_length_only():
    import trimesh

    from data_tools.shapenet import CarModel
    from data_tools.synth_kitti import SceneConfig, _place_cars, scene_from_dict

    model = CarModel("box", "gazebo", (trimesh.creation.box(extents=(1.0, 0.4, 0.4)),), np.array([1.5, 1.6, 4.0]))

    def dims(scale):
        config = SceneConfig(cars_per_frame=6.0, far_cars=0.0, length_scale=scale)
        placed = _place_cars(np.random.default_rng(3), [model], ["Car"], config, 9.0, 2)
        return np.array([p.dims for p in placed])

    assert np.allclose(dims((1.0, 1.0)), [1.5, 1.6, 4.0])  # the default: the model's own size
    assert np.allclose(dims((1.25, 1.25)), [1.5, 1.6, 5.0])
    spread = dims((0.8, 1.25))
    assert np.allclose(spread[:, :2], [1.5, 1.6]) and spread[:, 2].min() >= 3.2 and spread[:, 2].max() <= 5.0
    assert spread[:, 2].std() > 0.1
    assert scene_from_dict({"length_scale": [0.9, 1.1]}).length_scale == (0.9, 1.1)
    with pytest.raises(ValueError, match=r"scene.length_scale must be \[low, high\].*got \[1.2, 0.9\]"):
        SceneConfig(length_scale=(1.2, 0.9))
    with pytest.raises(ValueError, match="scene.length_scale must be"):
        scene_from_dict({"length_scale": 1.1})


def test_rough_masks_keep_the_car_but_move_its_outline():
    from data_tools.noise import DetectorNoise, coarse_mask, noisy_mask, wobbly_mask

    mask = np.zeros((80, 120), bool)
    mask[20:60, 20:100] = True
    mask[52:60, 35:45] = False  # the gap between a wheel and the body's bottom
    coarse = coarse_mask(mask, 4)
    assert coarse[40, 60] and not coarse[5, 5]
    assert coarse[55, 40]  # four cells across an 80 px box cannot draw a 10 px gap
    assert np.array_equal(coarse_mask(mask, 80), mask)  # a cell a pixel: the mask itself
    wobbly = wobbly_mask(mask, 1.5, np.random.default_rng(0))
    changed = wobbly != mask
    assert 0 < changed.sum() < 0.15 * mask.sum()
    inner = mask.copy()
    inner[:26], inner[46:], inner[:, :26], inner[:, 94:] = False, False, False, False
    assert wobbly[inner].all() and not wobbly[:10].any()  # only pixels near the outline move
    assert np.array_equal(wobbly, wobbly_mask(mask, 1.5, np.random.default_rng(0)))  # seeded
    # Off by default: the default detector's masks draw only their offset from the random stream.
    plain = noisy_mask(mask, DetectorNoise(), np.random.default_rng(4))
    assert np.array_equal(plain, noisy_mask(mask, PRESETS["default"].detector, np.random.default_rng(4)))
    rough = PRESETS["rough-masks"].detector
    assert rough.mask_grid == 28 and rough.mask_wobble_px == 1.5 and rough.mask_px == 2
    with pytest.raises(ValueError, match="detector.mask_grid must be 0 \\(off\\) or at least 4 cells, got 2"):
        DetectorNoise(mask_grid=2)
    with pytest.raises(ValueError, match="detector.mask_wobble_px"):
        DetectorNoise(mask_wobble_px=-1.0)


def test_grown_known_answers():
    from data_tools.masks import grown

    mask = np.zeros((9, 9), bool)
    mask[3:6, 3:6] = True
    assert grown(mask, 1).sum() == 25 and grown(mask, -1).sum() == 1 and grown(mask, 0).sum() == 9
    assert grown(mask, -2).sum() == 0
