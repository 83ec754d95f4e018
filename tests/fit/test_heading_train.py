"""fit.heading_train and train-heading: examples from synth-kitti sets, the loop, the command;
and the bundled cue on procedural cars it never saw."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from data_tools.make_cars import write_car
from data_tools.synth_kitti_cli import main as synth_main
from prior.heading import HeadingConfig, load_heading_net
from fit.heading_train import Examples, front_back_accuracy, set_examples, soft_targets, train_heading
from fit.heading_train_cli import main as train_heading_main


@pytest.fixture(scope="module")
def synth(tmp_path_factory):
    """Exact inputs, procedural cars of a seed the bundled prior and cue never trained on, every
    car at a random yaw (the street's own cars are mostly seen end-on)."""
    root = tmp_path_factory.mktemp("heading")
    cars = root / "cars"
    for i in range(6):
        write_car(cars, 424242, i)
    config = root / "any_yaw.yaml"
    config.write_text("scene:\n  random_yaw_fraction: 1.0\n")
    out = root / "none"
    args = [
        "--out",
        str(out),
        "--frames",
        "6",
        "--seed",
        "3",
        "--noise",
        "none",
        "--cars",
        str(cars),
        "--config",
        str(config),
    ]
    assert synth_main(args) == 0
    return out


def test_examples_are_one_crop_a_matched_car_and_its_true_alpha(synth):
    examples = set_examples(synth)
    assert examples.crops.shape[1:] == (64, 64, 3) and examples.crops.dtype == np.float16
    assert len(examples.alpha) >= 20 and np.all(np.abs(examples.alpha) <= math.pi)
    doubled = set_examples(synth, jitters=2, seed=1)
    assert len(doubled.alpha) == 2 * len(examples.alpha)
    np.testing.assert_array_equal(doubled.alpha[::2], examples.alpha)
    np.testing.assert_array_equal(doubled.crops[::2], examples.crops)  # the first copy is not jittered
    assert not np.array_equal(doubled.crops[1::2], examples.crops)


def test_examples_need_a_synth_kitti_set(tmp_path):
    with pytest.raises(ValueError, match="not a synth-kitti set"):
        set_examples(tmp_path)


def test_soft_targets_peak_at_the_angle_and_wrap():
    targets = soft_targets(torch.tensor([math.pi - 0.01]), 8)
    assert targets.sum().item() == pytest.approx(1.0)
    assert targets[0].argmax().item() == 7
    assert targets[0, 0] == pytest.approx(targets[0, 7].item(), rel=0.1)  # -7 pi/8 is about as near, across the wrap


def test_training_learns_a_toy_rule():
    """Crops whose bright half says the front: a few epochs tell front from back."""
    rng = np.random.default_rng(0)
    count = 256
    alpha = np.where(rng.uniform(size=count) < 0.5, 0.0, math.pi).astype(np.float32)
    crops = np.zeros((count, 16, 16, 3), np.float16)
    crops[alpha == 0, :, 8:, 0] = 1.0
    crops[alpha != 0, :, :8, 0] = 1.0
    examples = Examples(crops, alpha)
    config = HeadingConfig(crop_size=16, bins=8, width=4)
    losses = []
    net = train_heading(examples, config, epochs=6, batch=32, report=lambda e, loss, n: losses.append(loss))
    assert losses[-1] < losses[0]
    assert front_back_accuracy(net, examples) == 1.0


def test_training_rejects_bad_examples():
    with pytest.raises(ValueError, match="at least 2 crops"):
        train_heading(Examples(np.zeros((1, 64, 64, 3), np.float16), np.zeros(1, np.float32)))
    with pytest.raises(ValueError, match=r"crops must be \(N, 64, 64, 3\)"):
        train_heading(Examples(np.zeros((200, 32, 32, 3), np.float16), np.zeros(200, np.float32)))


def test_command_trains_and_writes_weights(synth, tmp_path, capsys):
    out = tmp_path / "cue.safetensors"
    args = ["--sets", str(synth), "--val", str(synth), "--out", str(out), "--epochs", "1", "--jitters", "4"]
    assert train_heading_main(args) == 0
    printed = capsys.readouterr().out
    assert "epoch 1/1: loss" in printed and "none " in printed and out.is_file()
    assert load_heading_net(out).config == HeadingConfig()


@pytest.mark.parametrize(
    "extra, match",
    [
        (["--out", "cue.pt"], "--out must end in .safetensors"),
        (["--out", "c.safetensors", "--epochs", "0"], "--epochs must be >= 1"),
    ],
)
def test_command_rejects_bad_arguments(synth, extra, match, capsys):
    assert train_heading_main(["--sets", str(synth), *extra]) != 0
    assert match in capsys.readouterr().err


def test_bundled_cue_tells_the_front_of_unseen_cars_seen_from_the_side(synth):
    """A car seen side-on (the view along its length's normal) shows its bonnet and boot: the
    bundled cue, told the true axis, faces it the right way."""
    examples = set_examples(synth)
    side = np.abs(np.cos(examples.alpha)) > 0.8
    assert side.sum() >= 5
    net = load_heading_net()
    crops = torch.from_numpy(examples.crops[side]).float()
    alpha = torch.from_numpy(examples.alpha[side])
    right = net.turn_probability(crops, alpha) < 0.5
    assert right.float().mean().item() >= 0.8
    assert front_back_accuracy(net, examples) >= 0.8
