"""Training the crop cues, the heading cue (``fit.cues.heading_net``) and the size cue
(``fit.cues.size_net``), on synth-kitti sets: one flat loop each.

Examples come from every detection of a set that overlaps a ``Car`` label at 2D IoU >= 0.5:
its ``heading_crop`` and ``size_scalars`` from the set's own (noisy) masks and depth map, and
the label's alpha and size. Each detection gives ``jitters`` crops, the box moved and scaled a
little, so the nets do not learn one detector's exact framing. Every batch mirrors half its
crops (alpha becomes ``mirror_alpha``; the size stays), which also removes the street's left /
right traffic as a cue.

- Heading: the cross-entropy against a circular Gaussian over the bins, one bin wide, so
  neighbouring bins share the credit of an angle between them.
- Size: the Gaussian negative log-likelihood of log(size / ``MEAN_SIZE``) under the net's mean
  and log-variance, summed over h, w, l, so the net learns its own uncertainty.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from data_tools.kitti import Labels, read_frame_ids, read_labels
from fit.cues.heading_net import HeadingConfig, HeadingNet, bin_centres, heading_crop, mirror_alpha
from fit.cues.size_net import MEAN_SIZE, SizeConfig, SizeNet, size_scalars

from fit.evaluation.box_overlap import image_overlap
from data_tools.kitti import read_calibration

from fit.evidence.inputs import read_depth


@dataclass(frozen=True)
class Examples:
    """crops: (N, S, S, 3) float16 ``heading_crop``s; alpha: (N,) float32 the true alpha,
    radians; dims: (N, 3) float32 the true h, w, l metres; scalars: (N, 2) float32 the crops'
    ``size_scalars``."""

    crops: np.ndarray
    alpha: np.ndarray
    dims: np.ndarray
    scalars: np.ndarray

    @staticmethod
    def joined(parts: list["Examples"]) -> "Examples":
        """One ``Examples`` of all of ``parts``, in order."""
        return Examples(
            *(np.concatenate([getattr(p, name) for p in parts]) for name in ("crops", "alpha", "dims", "scalars"))
        )


def matched_car(box, labels: Labels, min_overlap: float = 0.5) -> int | None:
    """The row of the ``Car`` label whose 2D box overlaps detection ``box`` (x1 y1 x2 y2) most,
    at IoU >= ``min_overlap``; None without one.

    >>> labels = Labels(type=np.array(["Van", "Car"], dtype=object), bbox=np.array([[0.0, 0, 10, 10], [0, 0, 9, 10]]))
    >>> matched_car([0, 0, 10, 10], labels), matched_car([20, 0, 30, 10], labels)
    (1, None)
    """
    cars = np.flatnonzero(labels.type == "Car")
    if not len(cars):
        return None
    overlap = image_overlap(np.asarray(box, dtype=np.float64)[None], labels.bbox[cars])
    return int(cars[overlap.argmax()]) if overlap.max() >= min_overlap else None


def set_examples(root: Path, size: int = 64, jitters: int = 1, seed: int = 0) -> Examples:
    """The examples of one synth-kitti set (``root`` holds ``training/`` and ``ImageSets/val.txt``).
    ``jitters`` > 1 adds crops of boxes moved by N(0, 4 %) of their side and scaled by U(0.92, 1.08)."""
    root = Path(root)
    training = root / "training"
    if not (training / "detections").is_dir() or not (training / "label_2").is_dir():
        raise ValueError(f"{root}: not a synth-kitti set (needs training/detections and training/label_2)")
    rng = np.random.default_rng(seed)
    crops, alphas, dims, scalars = [], [], [], []
    for frame in read_frame_ids(root / "ImageSets" / "val.txt"):
        depth = read_depth(training / "depth", frame)  # FrameError: a ValueError naming the file
        fx = float(read_calibration(training / "calib" / f"{frame}.txt").P2[0, 0])
        with np.load(training / "detections" / f"{frame}.npz") as detections:
            masks, boxes = detections["masks"], detections["boxes"]
        labels = read_labels(training / "label_2" / f"{frame}.txt")
        for index, box in enumerate(boxes):
            row = matched_car(box, labels)
            if row is None:
                continue
            alpha = float(labels.alpha[row])
            for copy in range(jitters):
                cut = np.asarray(box, dtype=np.float64)
                if copy:
                    side = max(cut[2] - cut[0], cut[3] - cut[1])
                    centre = (cut[:2] + cut[2:]) / 2 + rng.normal(0, 0.04, 2) * side
                    half = (cut[2:] - cut[:2]) / 2 * rng.uniform(0.92, 1.08)
                    cut = np.concatenate([centre - half, centre + half])
                crops.append(heading_crop(depth, masks[index], cut, size).astype(np.float16))
                scalars.append(size_scalars(depth, masks[index], cut, fx))
                alphas.append(alpha)
                dims.append(labels.dimensions[row])
    if not crops:
        return Examples(
            np.zeros((0, size, size, 3), np.float16),
            np.zeros(0, np.float32),
            np.zeros((0, 3), np.float32),
            np.zeros((0, 2), np.float32),
        )
    return Examples(np.stack(crops), np.array(alphas, np.float32), np.array(dims, np.float32), np.stack(scalars))


def soft_targets(alpha: torch.Tensor, bins: int) -> torch.Tensor:
    """(N, K) a circular Gaussian over the bins around each alpha (N,), one bin's width wide.

    >>> soft_targets(torch.tensor([0.0]), 4).sum().item()
    1.0
    """
    centres = bin_centres(bins).to(alpha)
    distance = torch.remainder(alpha[:, None] - centres[None] + math.pi, 2 * math.pi) - math.pi
    weight = torch.exp(-0.5 * (distance / (2 * math.pi / bins)) ** 2)
    return weight / weight.sum(dim=1, keepdim=True)


def front_back_accuracy(net: HeadingNet, examples: Examples, batch: int = 512) -> float:
    """Share of examples for which the net, told the true axis, picks the true end as the front
    (``turn_probability`` at the true alpha below one half)."""
    if not len(examples.alpha):
        return float("nan")
    net.eval()
    device = next(net.parameters()).device
    right = 0
    with torch.no_grad():
        for start in range(0, len(examples.alpha), batch):
            crops = torch.from_numpy(examples.crops[start : start + batch]).float().to(device)
            alpha = torch.from_numpy(examples.alpha[start : start + batch]).to(device)
            right += int((net.turn_probability(crops, alpha) < 0.5).sum())
    return right / len(examples.alpha)


def train_heading(
    examples: Examples,
    config: HeadingConfig = HeadingConfig(),
    epochs: int = 10,
    batch: int = 128,
    learning_rate: float = 2e-3,
    seed: int = 0,
    device: str | torch.device = "cpu",
    report=None,
) -> HeadingNet:
    """A ``HeadingNet`` trained on ``examples`` (``train_loop``); ``report(epoch, mean loss,
    net)`` after each epoch."""
    alpha_all = torch.from_numpy(examples.alpha)

    def loss_of(net: HeadingNet, crops: torch.Tensor, pick: torch.Tensor, mirrored: torch.Tensor) -> torch.Tensor:
        alpha = alpha_all[pick].clone()
        alpha[mirrored] = mirror_alpha(alpha[mirrored])
        alpha = alpha.to(crops.device)
        return -(soft_targets(alpha, config.bins) * F.log_softmax(net(crops), dim=1)).sum(dim=1).mean()

    return train_loop(
        lambda: HeadingNet(config),
        loss_of,
        examples,
        config.crop_size,
        epochs,
        batch,
        learning_rate,
        seed,
        device,
        report,
    )


def train_loop(
    make_net,
    loss_of,
    examples: Examples,
    crop_size: int,
    epochs: int,
    batch: int,
    learning_rate: float,
    seed: int,
    device,
    report,
):
    """The one training loop of both cues: ``make_net()`` after seeding torch with ``seed``,
    AdamW (weight decay 1e-4) with a one-cycle rate peaking at ``learning_rate``, batches of
    ``batch`` crops (all of them if fewer) in a fresh order each epoch, half of each batch
    mirrored left-right; ``loss_of(net, crops, pick, mirrored)`` is the batch's loss, ``pick``
    its rows of ``examples`` and ``mirrored`` which of them were mirrored. Returns the net in
    eval mode."""
    count = len(examples.alpha)
    if count < 2:
        raise ValueError(f"examples must hold at least 2 crops, got {count}")
    batch = min(batch, count)
    if examples.crops.shape[1:] != (crop_size, crop_size, 3):
        raise ValueError(f"examples.crops must be (N, {crop_size}, {crop_size}, 3), got {examples.crops.shape}")
    torch.manual_seed(seed)
    net = make_net().to(device)
    optimizer = torch.optim.AdamW(net.parameters(), learning_rate / 2, weight_decay=1e-4)
    steps_per_epoch = count // batch
    schedule = torch.optim.lr_scheduler.OneCycleLR(optimizer, learning_rate, total_steps=epochs * steps_per_epoch)
    crops_all = torch.from_numpy(examples.crops)
    for epoch in range(epochs):
        net.train()
        order = torch.randperm(count)
        total = 0.0
        for step in range(steps_per_epoch):
            pick = order[step * batch : (step + 1) * batch]
            crops = crops_all[pick].float()
            mirrored = torch.rand(batch) < 0.5
            crops[mirrored] = crops[mirrored].flip(2)
            loss = loss_of(net, crops.to(device), pick, mirrored)
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
            schedule.step()
            total += loss.item()
        if report is not None:
            report(epoch, total / steps_per_epoch, net)
    return net.eval()


def size_errors(net: SizeNet, examples: Examples, batch: int = 512) -> np.ndarray:
    """(3,) the median relative error of the net's h, w, l over the examples (NaN without any)."""
    if not len(examples.alpha):
        return np.full(3, np.nan)
    device = next(net.parameters()).device
    errors = []
    for start in range(0, len(examples.alpha), batch):
        part = slice(start, start + batch)
        estimate = net.estimate(
            torch.from_numpy(examples.crops[part]).float().to(device),
            torch.from_numpy(examples.scalars[part]).to(device),
        )
        errors.append(np.abs(estimate.dims.cpu().numpy() / examples.dims[part] - 1))
    return np.median(np.concatenate(errors), axis=0)


def train_size(
    examples: Examples,
    config: SizeConfig = SizeConfig(),
    epochs: int = 8,
    batch: int = 128,
    learning_rate: float = 2e-3,
    seed: int = 0,
    device: str | torch.device = "cpu",
    report=None,
) -> SizeNet:
    """A ``SizeNet`` trained on ``examples`` (``train_loop``) by the loss of the module
    docstring, log-variances clipped to [-12, 4]; ``report(epoch, mean loss, net)`` after each epoch."""
    if not (examples.dims > 0).all():
        raise ValueError("examples.dims must be positive sizes in metres")
    scalars_all = torch.from_numpy(examples.scalars)
    target_all = torch.log(torch.from_numpy(examples.dims) / torch.tensor(MEAN_SIZE))

    def loss_of(net: SizeNet, crops: torch.Tensor, pick: torch.Tensor, mirrored: torch.Tensor) -> torch.Tensor:
        out = net(crops, scalars_all[pick].to(crops.device))
        mean, log_var = out[:, :3], out[:, 3:].clamp(-12, 4)
        error = target_all[pick].to(crops.device) - mean
        return (0.5 * error.square() * torch.exp(-log_var) + 0.5 * log_var).sum(dim=1).mean()

    return train_loop(
        lambda: SizeNet(config), loss_of, examples, config.crop_size, epochs, batch, learning_rate, seed, device, report
    )
