"""Training the lifter on fit-kitti runs: one flat loop (``train-lifter`` calls ``train``).

Examples (``fit.lifter.examples``) are cut once from the runs' own inputs and kept in
``OUT/examples.npz``; a held-out share of the frames (``held_out_fraction``, whole frames) is
left out of training and measured every ``eval_every`` steps against its fitted labels.

Loss per example, weighed by the fit's confidence (``weighting``) and averaged by weight:

- the Gaussian negative log-likelihood of the six regressed targets under the net's means and
  log-variances (clipped to [-12, 4]): the net learns its own uncertainty, larger where the
  fitted labels scatter;
- the cross-entropy of alpha's bin (a circular Gaussian over the bins, one bin wide,
  ``fit.cues.training.soft_targets``) and the smooth L1 of the true bin's residual, in bins.

Reproducibility: step ``s``'s batch (its examples and which of them are mirrored) comes from a
generator seeded with (seed, s) alone, so a resumed run sees the batches an uninterrupted one
would; the checkpoint (written atomically) holds net, optimiser, step and torch's RNG state.
Under torchrun each rank takes an equal share of every batch, DistributedDataParallel averages
the gradients, and rank 0 alone writes, as ``prior.train`` does.
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Callable

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from data_tools.command_line import atomic_write, atomic_write_text
from data_tools.config_file import load_yaml_config, require_number, strict_from_dict
from fit.cues.heading_net import bin_centres
from fit.cues.training import soft_targets
from fit.lifter.examples import WEIGHTINGS, Examples, run_examples, weigh
from fit.lifter.net import REGRESSED, LifterConfig, LifterNet, alpha_bins, mirror_inputs, mirror_targets, save_lifter
from fit.parameters import wrap_angle
from prior.schedule import cosine_decay
from prior.train import RunLog, TrainingError, average_over_ranks, distributed_setup, end_run, load_checkpoint

CHECKPOINT = "checkpoint.pt"
RELEASED = "lifter.safetensors"
EXAMPLES = "examples.npz"


@dataclass(frozen=True)
class LifterTrainConfig:
    """Everything a lifter run depends on; ``configs/lifter.yaml`` documents every field."""

    crop_size: int = 48
    width: int = 16
    bins: int = 12
    jitters: int = 2
    weighting: str = "confidence"
    min_confidence: float = 0.3
    held_out_fraction: float = 0.1
    batch: int = 64
    max_steps: int = 6000
    learning_rate: float = 2e-3
    decay_steps: int = 3000
    final_learning_rate: float = 1e-5
    weight_decay: float = 1e-4
    angle_weight: float = 1.0
    seed: int = 0
    log_every: int = 50
    eval_every: int = 500
    checkpoint_every: int = 250

    def __post_init__(self) -> None:
        LifterConfig(self.crop_size, self.width, self.bins)  # the architecture's own checks
        for name in ("jitters", "batch", "max_steps", "log_every", "eval_every", "checkpoint_every"):
            require_number(getattr(self, name), name, 1, integer=True)
        require_number(self.decay_steps, "decay_steps", 0, integer=True)
        require_number(self.seed, "seed", 0, integer=True)
        for name in ("learning_rate", "final_learning_rate", "weight_decay", "angle_weight"):
            require_number(getattr(self, name), name, 0)
        require_number(self.min_confidence, "min_confidence", 0, 1)
        require_number(self.held_out_fraction, "held_out_fraction", 0, 0.5)
        if self.weighting not in WEIGHTINGS:
            raise ValueError(f"weighting must be one of {', '.join(WEIGHTINGS)}, got {self.weighting!r}")

    @property
    def net(self) -> LifterConfig:
        return LifterConfig(self.crop_size, self.width, self.bins)

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, values: dict) -> "LifterTrainConfig":
        return strict_from_dict(cls, values, "lifter config")


# What a resumed run may change: how long it runs, the end of its schedule, how often it logs.
_EXTENDABLE = ("max_steps", "decay_steps", "final_learning_rate", "log_every", "eval_every", "checkpoint_every")


def load_config(path: str | Path | None = None, overrides: dict | None = None) -> LifterTrainConfig:
    """The defaults, then the YAML file's keys, then ``overrides``; strictly."""
    return load_yaml_config(LifterTrainConfig, path, overrides)


def split_frames(frames: np.ndarray, fraction: float, seed: int) -> np.ndarray:
    """(N,) bool, True for the examples of the held-out frames: ``fraction`` of the distinct
    frame numbers, drawn by ``seed``.

    >>> split_frames(np.array([0, 0, 1, 2, 3, 3]), 0.5, 0).sum() in (2, 3, 4)
    True
    """
    distinct = np.unique(frames)
    count = int(round(fraction * len(distinct)))
    held = np.random.default_rng(seed).choice(distinct, size=count, replace=False) if count else []
    return np.isin(frames, held)


def lifter_loss(
    net: nn.Module,
    crops: torch.Tensor,
    scalars: torch.Tensor,
    regressed: torch.Tensor,
    alpha: torch.Tensor,
    weight: torch.Tensor,
    bins: int,
    angle_weight: float,
) -> tuple[torch.Tensor, dict]:
    """The batch's loss (module docstring) and its parts, detached floats."""
    out = net(crops, scalars)
    mean, log_var = out[:, :REGRESSED], out[:, REGRESSED : 2 * REGRESSED].clamp(-12, 4)
    nll = (0.5 * (regressed - mean).square() * torch.exp(-log_var) + 0.5 * log_var).sum(dim=1)
    probabilities, angles = alpha_bins(out, bins)
    log_p = torch.log(probabilities.clamp(min=1e-12))
    bin_loss = -(soft_targets(alpha, bins) * log_p).sum(dim=1)
    true_bin = true_bin_of(alpha, bins)
    miss = wrap_angle(angles.gather(1, true_bin[:, None])[:, 0] - alpha) / (2 * math.pi / bins)
    residual_loss = F.smooth_l1_loss(miss, torch.zeros_like(miss), reduction="none", beta=0.1)
    per_example = nll + angle_weight * (bin_loss + residual_loss)
    total = weight.sum().clamp(min=1e-6)
    loss = (per_example * weight).sum() / total
    parts = {
        name: float((value.detach() * weight).sum() / total)
        for name, value in (("nll", nll), ("bin", bin_loss), ("residual", residual_loss))
    }
    return loss, parts


@torch.no_grad()
def held_out_errors(net: LifterNet, examples: Examples, device, batch: int = 256) -> dict:
    """Medians over ``examples`` of the net's errors against their labels: relative depth and
    size errors, the absolute alpha error (degrees) and the share off by more than 90 degrees."""
    if not len(examples):
        return {}
    net.eval()
    bins = net.config.bins
    outs = []
    for start in range(0, len(examples), batch):
        part = slice(start, start + batch)
        crops = torch.from_numpy(examples.crops[part]).float().to(device)
        outs.append(net(crops, torch.from_numpy(examples.scalars[part]).to(device)).cpu())
    out = torch.cat(outs)
    probabilities, angles = alpha_bins(out, bins)
    alpha = wrap_angle(angles.gather(1, probabilities.argmax(dim=1)[:, None])[:, 0])
    error = out[:, :REGRESSED].numpy() - examples.regressed
    miss = np.abs(wrap_angle(alpha - torch.from_numpy(examples.alpha)).numpy())
    return {
        "depth_rel": float(np.median(np.abs(np.expm1(error[:, 2])))),
        "length_rel": float(np.median(np.abs(np.expm1(error[:, 5])))),
        "width_rel": float(np.median(np.abs(np.expm1(error[:, 4])))),
        "alpha_deg": float(np.degrees(np.median(miss))),
        "flipped": float((miss > math.pi / 2).mean()),
    }


def _resume_changes(saved: dict, config: LifterTrainConfig) -> list[str]:
    current = config.to_dict()
    saved = {**LifterTrainConfig().to_dict(), **saved}
    others = sorted(k for k in current if k not in _EXTENDABLE and saved.get(k) != current[k])
    if others:
        raise TrainingError(
            f"was written with another config ({', '.join(others)} differ); resume with the same --config "
            f"(only {', '.join(_EXTENDABLE)} may change) or use a new --out"
        )
    return [f"{k} {saved[k]} -> {current[k]}" for k in _EXTENDABLE if saved.get(k) != current[k]]


def _examples(runs: list[Path], out: Path, config: LifterTrainConfig, progress: bool, say) -> Examples:
    """The runs' examples, from ``OUT/examples.npz`` when it was cut from the same runs and crop
    settings (each run's manifest and frame records unchanged), else cut now and kept there."""
    from fit.report.run_folder import file_digest

    key = {
        "runs": [str(Path(r).resolve()) for r in runs],
        "manifests": [file_digest(Path(r) / "manifest.json") for r in runs],
        "frames": [len(list((Path(r) / "frames").glob("*.json"))) for r in runs],
        "crop_size": config.crop_size,
        "jitters": config.jitters,
        "seed": config.seed,
    }
    cached, about = out / EXAMPLES, out / "examples.json"
    if cached.is_file() and about.is_file() and json.loads(about.read_text()) == key:
        say(f"examples from {cached}")
        return Examples.load(cached)
    examples = run_examples(runs, config.crop_size, config.jitters, config.seed, progress)
    out.mkdir(parents=True, exist_ok=True)
    examples.save(cached)
    atomic_write_text(about, json.dumps(key, indent=1))
    return examples


def _saved_state(checkpoint_path: Path, config: LifterTrainConfig, resume: bool) -> tuple[dict | None, list[str]]:
    """The checkpoint to resume (None for a new run) and the config's allowed changes; refuses a
    new run over a checkpoint, a resume without one, and a resume under another config."""
    if resume and not checkpoint_path.is_file():
        raise TrainingError(f"--resume: {checkpoint_path} does not exist; drop --resume to start a new run")
    if checkpoint_path.is_file() and not resume:
        raise TrainingError(
            f"--out {checkpoint_path.parent}: holds a checkpoint already; pass --resume to continue it, "
            "or choose another --out"
        )
    if not resume:
        return None, []
    state = load_checkpoint(checkpoint_path)
    try:
        return state, _resume_changes(state.get("config") or {}, config)
    except TrainingError as error:
        raise TrainingError(f"{checkpoint_path}: {error}") from None


def _batch(examples: Examples, training: np.ndarray, weights: np.ndarray, config, step: int, rank: int, share: int):
    """Step ``step``'s share of rank ``rank``: (crops, scalars, regressed, alpha, weight) tensors
    on the CPU, half of the whole batch mirrored (``fit.lifter.net.mirror_inputs``)."""
    generator = torch.Generator().manual_seed(config.seed * 1_000_003 + step)
    pick = training[torch.randint(len(training), (config.batch,), generator=generator).numpy()]
    mirrored = (torch.rand(config.batch, generator=generator) < 0.5)[rank * share : (rank + 1) * share]
    pick = pick[rank * share : (rank + 1) * share]
    crops = torch.from_numpy(examples.crops[pick]).float()
    scalars = torch.from_numpy(examples.scalars[pick])
    regressed = torch.from_numpy(examples.regressed[pick])
    alpha = torch.from_numpy(examples.alpha[pick])
    if mirrored.any():
        crops[mirrored], scalars[mirrored] = mirror_inputs(crops[mirrored], scalars[mirrored])
        regressed[mirrored], alpha[mirrored] = mirror_targets(regressed[mirrored], alpha[mirrored])
    return crops, scalars, regressed, alpha, torch.from_numpy(weights[pick])


def _write_split(out: Path, runs: list[Path], examples: int, training: int, held_out: int, truncated: int) -> None:
    split = {"runs": [str(r) for r in runs], "examples": examples, "train": training, "held_out": held_out}
    split["train_truncated"] = truncated  # training examples of cars the image cuts
    atomic_write_text(out / "split.json", json.dumps(split, indent=1))


def _start(config: LifterTrainConfig, state: dict | None, device) -> tuple[LifterNet, torch.optim.Optimizer, int]:
    """The net (seeded with ``seed``), AdamW and the step, at the checkpoint's ``state`` if any."""
    torch.manual_seed(config.seed)
    net = LifterNet(config.net).to(device)
    optimizer = torch.optim.AdamW(net.parameters(), config.learning_rate, weight_decay=config.weight_decay)
    if state is None:
        return net, optimizer, 0
    net.load_state_dict(state["model"])
    optimizer.load_state_dict(state["optimizer"])
    torch.set_rng_state(state["rng"])
    return net, optimizer, int(state["step"])


def train(
    config: LifterTrainConfig,
    runs: list[Path],
    out: Path,
    *,
    resume: bool = False,
    device: str = "cpu",
    progress: bool = True,
    log: Callable[[str], None] | None = None,
    examples: Examples | None = None,
    max_steps: int | None = None,
) -> dict:
    """Train (or resume) a lifter on the fitted cars of ``runs`` into ``out``; returns the step
    and the held-out errors (``held_out_errors``). ``examples``: use these instead of cutting
    the runs' (a benchmark's labels of its own; ``runs`` then only names them in the log).
    ``max_steps``: stop after this many steps in all (the schedule stays the config's), to
    resume later.

    Writes ``out/checkpoint.pt`` and ``out/lifter.safetensors`` (+ ``.json``) every
    ``checkpoint_every`` steps and at the end, ``train.log``, ``split.json``, the examples'
    cache and, with TensorBoard installed, ``tensorboard/``."""
    from tqdm import tqdm

    device, rank, world_size = distributed_setup(device)
    distributed, main_process = world_size > 1, rank == 0
    checkpoint_path = out / CHECKPOINT
    state, changes = _saved_state(checkpoint_path, config, resume)
    if config.batch % world_size:
        raise TrainingError(f"batch {config.batch} must divide among the {world_size} processes")
    if examples is None:
        examples = _examples(runs, out, config, progress and main_process, log or (lambda _: None))
    held = split_frames(examples.frame, config.held_out_fraction, config.seed)
    weights = weigh(examples.weight, config.weighting, config.min_confidence)
    training = np.flatnonzero(~held & (weights > 0))
    if len(training) < 2:
        raise TrainingError(f"the runs hold {len(training)} usable fitted cars to train on; fit more frames first")
    out.mkdir(parents=True, exist_ok=True)
    if main_process:
        _write_split(out, runs, len(examples), len(training), int(held.sum()), int(examples.truncated[training].sum()))

    net, optimizer, step = _start(config, state, device)
    run_log = RunLog(out, main_process, log, step)
    if state is not None:
        run_log.say(f"resumed from step {step}" + (f" ({'; '.join(changes)})" if changes else ""))
    run_log.say(f"{len(training)} training examples, {int(held.sum())} held out, from {len(runs)} runs")
    wrapped = nn.parallel.DistributedDataParallel(net) if distributed else net
    held_examples = examples.take(np.flatnonzero(held))
    share = config.batch // world_size

    def save(at_step: int) -> None:
        if distributed:  # the BatchNorm statistics of the whole batch, as prior.train does
            average_over_ranks([b for b in net.buffers() if b.is_floating_point()], world_size)
        if not main_process:
            return
        payload = {
            "step": at_step,
            "model": net.state_dict(),
            "optimizer": optimizer.state_dict(),
            "rng": torch.get_rng_state(),
            "config": config.to_dict(),
        }
        atomic_write(checkpoint_path, lambda handle: torch.save(payload, handle))
        about = {"step": at_step, "runs": [str(r) for r in runs], "train_examples": int(len(training))}
        save_lifter(net, out / RELEASED, {**about, "config": config.to_dict()})

    metrics: dict = {}
    end = config.max_steps if max_steps is None else min(max_steps, config.max_steps)
    bar = tqdm(total=end, initial=step, desc="train-lifter", unit="step", disable=not (progress and main_process))
    started = time.perf_counter()
    while step < end:
        batch = [t.to(device) for t in _batch(examples, training, weights, config, step, rank, share)]
        rate = cosine_decay(
            step, config.max_steps, config.decay_steps, config.learning_rate, config.final_learning_rate
        )
        for group in optimizer.param_groups:
            group["lr"] = rate
        net.train()
        loss, parts = lifter_loss(wrapped, *batch, config.bins, config.angle_weight)
        if not torch.isfinite(loss):
            raise TrainingError(f"step {step}: the loss is not finite; lower learning_rate or check the runs' fits")
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        step += 1
        bar.update(1)
        if step % config.log_every == 0 or step == end:
            _log_step(run_log, bar, step, float(loss.detach()), parts, rate, started, progress)
        if main_process and len(held_examples) and (step % config.eval_every == 0 or step == end):
            metrics = held_out_errors(net, held_examples, device)
            run_log.scalars({f"held_out/{k}": v for k, v in metrics.items()}, step)
            run_log.say(f"step {step}: held out " + ", ".join(f"{k} {v:.3f}" for k, v in metrics.items()))
        if step % config.checkpoint_every == 0 or step == end:
            save(step)
    end_run(bar, run_log, distributed)
    return {"step": step, **metrics}


def _log_step(run_log: RunLog, bar, step: int, loss: float, parts: dict, rate: float, started: float, progress: bool):
    speed = step / max(time.perf_counter() - started, 1e-9)
    run_log.scalars({f"train/{k}": v for k, v in {**parts, "loss": loss, "learning_rate": rate}.items()}, step)
    bar.set_postfix(loss=f"{loss:.3f}", steps_per_s=f"{speed:.1f}")
    if not progress:
        run_log.say(f"step {step}: loss {loss:.4f} ({', '.join(f'{k} {v:.3f}' for k, v in parts.items())})")


def true_bin_of(alpha: torch.Tensor, bins: int) -> torch.Tensor:
    """(N,) long, the bin of ``bin_centres(K)`` nearest each alpha (N,).

    >>> true_bin_of(torch.tensor([-3.0, 0.1, 3.1]), 4).tolist()
    [0, 2, 3]
    """
    centres = bin_centres(bins).to(alpha)
    return torch.cos(alpha[:, None] - centres[None]).argmax(dim=1)
