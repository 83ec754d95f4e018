"""fit.cues.training, train-heading and train-size: examples from synth-kitti sets, the loops, the
commands; and the bundled cues on procedural cars they never saw."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from data_tools.make_cars import write_car
from data_tools.synth_kitti_cli import main as synth_main
from fit.cues.heading_net import HeadingConfig, load_heading_net
from fit.cues.size_net import MEAN_SIZE, SizeConfig, SizeNet, load_size_net
from fit.cues.training import (
    Examples,
    front_back_accuracy,
    set_examples,
    size_errors,
    soft_targets,
    train_heading,
    train_size,
)
from fit.commands.train_cues import main as train_heading_main
from fit.commands.train_cues import size_main as train_size_main

pytestmark = pytest.mark.slow  # fits or trains for real: `pytest -m 'not slow'` leaves it out


def _examples(crops: np.ndarray, alpha: np.ndarray, dims: np.ndarray | None = None) -> Examples:
    count = len(alpha)
    dims = np.tile(np.array(MEAN_SIZE, np.float32), (count, 1)) if dims is None else dims
    return Examples(crops, alpha, dims, np.zeros((count, 2), np.float32))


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


def test_examples_are_one_crop_a_matched_car_and_its_true_alpha_and_size(synth):
    from data_tools.kitti import read_labels

    examples = set_examples(synth)
    assert examples.crops.shape[1:] == (64, 64, 3) and examples.crops.dtype == np.float16
    assert len(examples.alpha) >= 20 and np.all(np.abs(examples.alpha) <= math.pi)
    assert examples.dims.shape == (len(examples.alpha), 3) and examples.scalars.shape == (len(examples.alpha), 2)
    labels = read_labels(synth / "training" / "label_2" / "000000.txt")
    first = np.flatnonzero(np.isclose(labels.alpha, examples.alpha[0]))
    assert len(first) and np.allclose(labels.dimensions[first[0]], examples.dims[0])
    # the cars stand 5-40 m away and the crops span a few metres
    z, side = np.exp(examples.scalars[:, 0]) * 20, np.exp(examples.scalars[:, 1]) * 5
    assert np.all((z > 3) & (z < 80)) and np.all((side > 1) & (side < 12))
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
    examples = _examples(crops, alpha)
    config = HeadingConfig(crop_size=16, bins=8, width=4)
    losses = []
    net = train_heading(examples, config, epochs=6, batch=32, report=lambda e, loss, n: losses.append(loss))
    assert losses[-1] < losses[0]
    assert front_back_accuracy(net, examples) == 1.0


def test_training_rejects_bad_examples():
    with pytest.raises(ValueError, match="at least 2 crops"):
        train_heading(_examples(np.zeros((1, 64, 64, 3), np.float16), np.zeros(1, np.float32)))
    with pytest.raises(ValueError, match=r"crops must be \(N, 64, 64, 3\)"):
        train_heading(_examples(np.zeros((200, 32, 32, 3), np.float16), np.zeros(200, np.float32)))
    with pytest.raises(ValueError, match=r"crops must be \(N, 64, 64, 3\)"):
        train_size(_examples(np.zeros((200, 32, 32, 3), np.float16), np.zeros(200, np.float32)))
    with pytest.raises(ValueError, match="dims must be positive"):
        train_size(
            _examples(np.zeros((4, 64, 64, 3), np.float16), np.zeros(4, np.float32), np.zeros((4, 3), np.float32))
        )


def test_size_training_learns_a_toy_rule():
    """Crops whose bright width says the length: a few epochs read it, and say how sure they are."""
    rng = np.random.default_rng(0)
    count = 256
    lengths = rng.uniform(3.2, 4.8, count).astype(np.float32)
    crops = np.zeros((count, 16, 16, 3), np.float16)
    for crop, length in zip(crops, lengths):
        half = int(round((length - 3.2) / 1.6 * 6)) + 1  # 1..7 columns each side of the middle
        crop[6:10, 8 - half : 8 + half, 0] = 1.0  # symmetric: a mirrored crop shows the same length
    dims = np.stack([np.full(count, 1.5), np.full(count, 1.7), lengths], 1).astype(np.float32)
    examples = _examples(crops, np.zeros(count, np.float32), dims)
    losses = []
    net = train_size(
        examples, SizeConfig(crop_size=16, width=4), epochs=12, batch=32, report=lambda e, loss, n: losses.append(loss)
    )
    assert losses[-1] < losses[0]
    errors = size_errors(net, examples)
    guessing = np.median(np.abs(np.median(lengths) / lengths - 1))  # one length for every car: about 10 %
    assert errors[2] < 0.5 * guessing and errors[0] < 0.05
    estimate = net.estimate(torch.from_numpy(crops).float(), torch.zeros(count, 2))
    assert np.corrcoef(estimate.dims[:, 2].numpy(), lengths)[0, 1] > 0.9
    assert size_errors(net, _examples(crops[:0], np.zeros(0, np.float32), dims[:0])).shape == (3,)


def test_command_trains_and_writes_weights(synth, tmp_path, capsys):
    out = tmp_path / "cue.safetensors"
    args = ["--sets", str(synth), "--val", str(synth), "--out", str(out), "--epochs", "1", "--jitters", "4"]
    assert train_heading_main(args) == 0
    printed = capsys.readouterr().out
    assert "epoch 1/1: loss" in printed and "none " in printed and out.is_file()
    assert load_heading_net(out).config == HeadingConfig()


def test_size_command_trains_and_writes_weights(synth, tmp_path, capsys):
    out = tmp_path / "size.safetensors"
    args = ["--sets", str(synth), "--val", str(synth), "--out", str(out), "--epochs", "1"]
    assert train_size_main(args) == 0
    printed = capsys.readouterr().out
    assert "epoch 1/1: loss" in printed and "none h " in printed and "size cue written" in printed
    assert load_size_net(out).config == SizeConfig()


@pytest.mark.parametrize("main", [train_heading_main, train_size_main])
@pytest.mark.parametrize(
    "extra, match",
    [
        (["--out", "cue.pt"], "--out must end in .safetensors"),
        (["--out", "c.safetensors", "--epochs", "0"], "--epochs must be >= 1"),
        (["--out", "c.safetensors", "--jitters", "0"], "--jitters must be >= 1"),
    ],
)
def test_commands_reject_bad_arguments(synth, main, extra, match, capsys):
    assert main(["--sets", str(synth), *extra]) != 0
    assert match in capsys.readouterr().err


def test_commands_reject_a_folder_that_is_not_a_set(tmp_path, capsys):
    assert train_size_main(["--sets", str(tmp_path), "--out", str(tmp_path / "s.safetensors")]) != 0
    assert "not a synth-kitti set" in capsys.readouterr().err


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


def test_bundled_size_cue_reads_the_length_of_unseen_cars(synth):
    """The bundled size cue on procedural cars it never saw, exact inputs, about 30 m away at
    random yaws: lengths within 8 % (median), nearer the truth than the prior's mean is."""
    examples = set_examples(synth)
    net = load_size_net()
    estimate = net.estimate(torch.from_numpy(examples.crops).float(), torch.from_numpy(examples.scalars))
    length, true = estimate.dims[:, 2].numpy(), examples.dims[:, 2]
    error = np.median(np.abs(length / true - 1))
    assert error < 0.08 and error < np.median(np.abs(MEAN_SIZE[2] / true - 1))
    assert isinstance(net, SizeNet)
