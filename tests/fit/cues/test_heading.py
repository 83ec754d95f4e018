"""fit.cues.heading: the turn rule, turning a frame's fits, the config keys."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
import torch

from configs import config_path
from data_tools.kitti import Labels
from fit.config import FitConfig, load_fit_config
from fit.records import EXAMPLE_CAR, CarFit, FrameFit
from fit.cues.heading import apply_heading_cue, cue_crops, cue_net, cue_weights, should_turn
from fit.evidence.inputs import Detections, FrameInputs
from fit.cues.heading_net import BUNDLED_HEADING, HeadingConfig

from tests.fit.synthetic_frame import calibration


class FixedCue(torch.nn.Module):
    """A stand-in net that answers given turn probabilities and records what it was shown."""

    def __init__(self, answers):
        super().__init__()
        self.config = HeadingConfig(crop_size=16)
        self.answers = torch.tensor(answers)
        self.dummy = torch.nn.Parameter(torch.zeros(1))
        self.seen = None

    def turn_probability(self, crops, alpha):
        self.seen = (crops, alpha)
        return self.answers


def _frame_and_fit():
    masks = np.zeros((2, 40, 80), bool)
    masks[0, 10:30, 5:35] = True
    masks[1, 10:30, 45:75] = True
    depth = np.where(masks.any(0), 10.0, 0.0).astype(np.float32)
    detections = Detections(masks, np.array([[4.5, 9.5, 34.5, 29.5], [44.5, 9.5, 74.5, 29.5]]), np.full(2, 0.9))
    inputs = FrameInputs("000003", np.zeros((40, 80, 3), np.float32), calibration(), detections, depth)
    ry, alpha = np.array([0.5, -3.0]), np.array([0.4, -2.9])
    labels = Labels(
        type=np.array(["Car", "Car"], dtype=object),
        truncated=np.full(2, -1.0),
        occluded=np.full(2, -1),
        alpha=alpha,
        bbox=detections.boxes.copy(),
        dimensions=np.ones((2, 3)),
        location=np.array([[0.0, 1.6, 10.0], [1.0, 1.6, 10.0]]),
        rotation_y=ry,
        score=np.full(2, 0.8),
    )
    example = CarFit.from_json(EXAMPLE_CAR)
    cars = [
        replace(example, detection=d, finite=True, rotation_y=float(ry[d]), alpha=float(alpha[d]), heading_margin=m)
        for d, m in ((0, 0.01), (1, 0.01))
    ]
    return inputs, FrameFit("000003", labels, cars, {"total": 1.0})


def test_rule_weighs_the_cue_against_the_fits_margin():
    p = np.array([0.9, 0.9, 0.6, 0.9, 0.1])
    margin = np.array([0.0, 0.5, 0.0, np.inf, 0.0])
    assert should_turn(p, margin, 1.0, 4.0).tolist() == [True, False, False, False, False]
    assert should_turn(p, margin, 0.0, 0.0).tolist() == [True, True, True, False, False]
    with pytest.raises(ValueError, match=r"p_turn and margin must be \(N,\) alike"):
        should_turn(p, margin[:3], 0.0, 0.0)


def test_turned_cars_keep_their_box_and_face_the_other_way():
    inputs, fit = _frame_and_fit()
    net = FixedCue([0.95, 0.2])
    turned = apply_heading_cue(fit, inputs, net, threshold=1.0, margin_weight=10.0)
    crops, alpha = net.seen
    assert crops.shape == (2, 16, 16, 3) and alpha.tolist() == pytest.approx([0.4, -2.9])
    assert turned.labels.rotation_y.tolist() == pytest.approx([0.5 - math.pi, -3.0])
    assert turned.labels.alpha.tolist() == pytest.approx([0.4 - math.pi, -2.9])
    np.testing.assert_array_equal(turned.labels.location, fit.labels.location)
    np.testing.assert_array_equal(turned.labels.dimensions, fit.labels.dimensions)
    assert [c.turned_by_cue for c in turned.cars] == [True, False]
    assert [c.heading_cue for c in turned.cars] == pytest.approx([0.95, 0.2])
    assert turned.cars[0].rotation_y == pytest.approx(0.5 - math.pi)
    assert "heading_cue" in turned.timings and turned.timings["total"] >= 1.0
    # the fit itself is untouched (frozen records are copied, not edited)
    assert fit.cars[0].rotation_y == 0.5 and fit.cars[0].heading_cue is None


def test_a_car_without_a_turned_hypothesis_or_a_finite_fit_is_left_alone():
    inputs, fit = _frame_and_fit()
    cars = [replace(fit.cars[0], heading_margin=None), replace(fit.cars[1], finite=False)]
    kept = FrameFit(fit.frame_id, fit.labels.select(np.array([True, False])), cars, fit.timings)
    turned = apply_heading_cue(kept, inputs, FixedCue([0.99, 0.99]), 0.0, 0.0)
    assert turned.labels.rotation_y.tolist() == [0.5]
    assert [c.turned_by_cue for c in turned.cars] == [False, False]


def test_crops_come_from_each_cars_own_detection():
    inputs, _ = _frame_and_fit()
    crops = cue_crops(inputs, [1, 0], 16)
    assert crops.shape == (2, 16, 16, 3)
    assert cue_crops(inputs, [], 16).shape == (0, 16, 16, 3)


def test_settings_name_the_bundled_net_none_or_a_file(tmp_path):
    assert cue_weights("bundled") == BUNDLED_HEADING and cue_weights("none") is None
    assert cue_net("none", "cpu") is None
    assert cue_net("bundled", "cpu").config == HeadingConfig()
    with pytest.raises(ValueError, match="no such weights file"):
        cue_net(str(tmp_path / "missing.safetensors"), "cpu")


@pytest.mark.parametrize(
    "values, match",
    [
        ({"heading_cue": "cue.pt"}, "heading_cue must be bundled, none or a .safetensors path"),
        ({"heading_cue_threshold": 50.0}, r"heading_cue_threshold must be in \[-20, 20\]"),
        ({"heading_cue_margin_weight": -1.0}, "heading_cue_margin_weight must be >= 0"),
    ],
)
def test_config_rejects_bad_cue_settings(values, match):
    with pytest.raises(ValueError, match=match):
        FitConfig(**values)


def test_the_default_uses_the_cue_and_the_paper_does_not():
    assert FitConfig().heading_cue == "bundled"
    assert load_fit_config(config_path("fit.yaml")) == FitConfig()
    assert load_fit_config(config_path("fit_paper.yaml")).heading_cue == "none"


@pytest.fixture(scope="module")
def unseen_frame(tmp_path_factory):
    """A synth-kitti frame with exact inputs: procedural cars of a seed the bundled prior and
    cue never trained on, at random yaws."""
    from data_tools.make_cars import write_car
    from data_tools.synth_kitti_cli import main as synth_main

    root = tmp_path_factory.mktemp("unseen")
    for i in range(4):
        write_car(root / "cars", 424242, i)
    config = root / "any_yaw.yaml"
    config.write_text("scene:\n  random_yaw_fraction: 1.0\n  cars_per_frame: 5.0\n  far_cars: 0.0\n")
    out = root / "synth"
    args = ["--out", str(out), "--frames", "1", "--seed", "12", "--noise", "none", "--cars", str(root / "cars")]
    assert synth_main([*args, "--config", str(config)]) == 0
    return out / "training"


@pytest.mark.slow
def test_a_car_seen_side_on_comes_out_facing_the_right_way(unseen_frame):
    """Fit the frame, turn every fitted car to face backwards, and let the cue decide: the whole
    cars seen side-on (their bonnet and boot in view) face the right way again."""
    from data_tools.kitti import read_labels
    from fit import image_overlap
    from fit.evaluation.box_quality import heading_error
    from fit.fitter import fit_frame
    from fit.evidence.inputs import DepthSource, load_frame
    from prior.weights import load_decoder

    inputs = load_frame(unseen_frame, "000000", unseen_frame / "detections", DepthSource(unseen_frame / "depth"))
    truth = read_labels(unseen_frame / "label_2" / "000000.txt")
    config = FitConfig(steps=40)
    fit = fit_frame(inputs, load_decoder(), config)
    side_on = []
    for row, car in enumerate(fit.cars):
        overlap = image_overlap(inputs.detections.boxes[car.detection][None], truth.bbox)
        true = int(overlap.argmax())
        # whole cars only: the cue learnt from whole cars' crops (a car the image cuts may hide
        # the end it reads)
        if overlap[true] > 0.7 and abs(math.cos(truth.alpha[true])) > 0.7 and not car.truncated:
            side_on.append((row, true))
    assert len(side_on) >= 2
    for row, true in side_on:  # the default fit, cue included, faces them the right way
        assert heading_error(fit.labels.rotation_y[row], truth.rotation_y[true]) < math.radians(90)
    backwards_cars = [
        replace(
            car,
            rotation_y=float(truth.rotation_y[true] + math.pi),
            alpha=float(truth.alpha[true] + math.pi),
            heading_margin=0.0,
        )
        for car, (_, true) in zip([fit.cars[r] for r, _ in side_on], side_on)
    ]
    rows = [r for r, _ in side_on]
    labels = fit.labels.select(np.array(rows))
    labels = Labels(**{**labels.__dict__, "rotation_y": np.array([c.rotation_y for c in backwards_cars])})
    backwards = FrameFit(fit.frame_id, labels, backwards_cars, {})
    net = cue_net("bundled", "cpu")
    turned = apply_heading_cue(backwards, inputs, net, config.heading_cue_threshold, config.heading_cue_margin_weight)
    for row, (_, true) in enumerate(side_on):
        assert turned.cars[row].turned_by_cue
        assert heading_error(turned.labels.rotation_y[row], truth.rotation_y[true]) < math.radians(90)
