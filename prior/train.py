"""Training the prior: one flat loop (encode a view, decode, render at several views, compare).

The ``train-prior`` command (``prior.train_cli``; ``torchrun ... -m prior.train_cli`` for several
processes) calls ``train``.

Per step, a batch of models is drawn; for each, one view is encoded into shape and texture
codes, the decoder turns them into a textured mesh, and the renderer draws that mesh at the
encoded view's camera and at ``views_per_model - 1`` other views of the same model, all in one
renderer call. Losses: silhouette 1 - IoU (multi-scale), colour L1 inside the target
silhouette, a Laplacian smoothness term and the hypersphere regulariser L_h on both codes.

Free latents (``free_latent_steps``, 0 by default): the last steps of a run may train the
decoder auto-decoder style. Each training model then has its own shape and texture latent, a
row of a table started from the encoder's codes of its view 0 and optimised (lazy Adam: only
the batch's rows move) together with the decoder, with the same losses. This is the setting the
fitter uses the decoder in (a latent optimised through the renderer, no encoder), so the
decoder's shape space is trained for it. The encoder keeps learning to predict each model's
latent (cosine distance to the table row, ``latent_match_weight``), so encoding still works.

Reproducibility: the batch of step ``s`` (models, views, L_h samples) comes from a generator
seeded with (seed, s) alone, so a resumed run sees exactly the batches an uninterrupted one
would; the checkpoint holds model, optimiser, step and torch's global RNG state. With several
processes (torchrun), each rank takes an equal share of every batch and DistributedDataParallel
averages the gradients; rank 0 alone writes.
"""

from __future__ import annotations

import json
import os
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Callable

import torch
from torch import nn

from data_tools.command_line import atomic_write
from data_tools.config_file import load_yaml_config, merge, require_number, strict_from_dict

from .render.allocator import keep_freed_memory
from .decoder import Decoded, Decoder, DecoderConfig
from .encoder import Codes, Encoder
from .losses import (
    face_pairs,
    hard_iou,
    laplacian_loss,
    masked_l1,
    mesh_edges,
    normal_consistency_loss,
    silhouette_iou_loss,
)
from .render.rasterize import RasterSettings
from .schedule import cosine_decay
from .render import render_mesh
from .sphere import normalize, sample_sphere, sphere_regularizer
from .views import ViewSet, list_view_files, load_views, split_models
from .weights import save_decoder

CHECKPOINT = "checkpoint.pt"
RELEASED = "decoder.safetensors"


class TrainingError(RuntimeError):
    """Training cannot go on (a NaN loss, a checkpoint that does not fit); the message says why."""


@dataclass(frozen=True)
class TrainConfig:
    """Everything a training run depends on; the defaults are the bundled CPU-size prior's run
    (``configs/prior_cpu.yaml`` documents every field; ``configs/prior_paper.yaml`` lists what
    the paper-size prior changes)."""

    decoder: DecoderConfig = field(default_factory=lambda: DecoderConfig(texture_size=16, texture_widths=(32, 16, 8)))
    image_size: int = 64
    batch_models: int = 16
    views_per_model: int = 3
    learning_rate: float = 3e-4
    max_steps: int = 8500
    decay_steps: int = 2500
    final_learning_rate: float = 1e-5
    silhouette_weight: float = 1.0
    silhouette_scales: tuple[int, ...] = (1, 4)
    colour_weight: float = 1.0
    smoothness_weight: float = 0.05
    normal_weight: float = 0.3
    sphere_weight: float = 0.05
    sphere_samples: int = 64
    held_out_fraction: float = 0.1
    split_seed: int = 0
    seed: int = 0
    log_every: int = 20
    eval_every: int = 500
    eval_models: int = 48
    checkpoint_every: int = 200
    sigma: float = 0.5
    free_latent_steps: int = 2500
    latent_learning_rate: float = 0.01
    latent_match_weight: float = 1.0

    def __post_init__(self) -> None:
        if isinstance(self.decoder, dict):
            object.__setattr__(self, "decoder", DecoderConfig.from_dict(self.decoder))
        object.__setattr__(self, "silhouette_scales", tuple(int(s) for s in self.silhouette_scales))
        for name in (
            "image_size",
            "batch_models",
            "views_per_model",
            "max_steps",
            "sphere_samples",
            "log_every",
            "eval_every",
            "eval_models",
            "checkpoint_every",
        ):
            require_number(getattr(self, name), name, 1, integer=True)
        for name in ("decay_steps", "free_latent_steps"):
            require_number(getattr(self, name), name, 0, self.max_steps, integer=True)
        for name in (
            "learning_rate",
            "final_learning_rate",
            "silhouette_weight",
            "colour_weight",
            "smoothness_weight",
            "normal_weight",
            "sphere_weight",
            "sigma",
            "latent_learning_rate",
            "latent_match_weight",
        ):
            require_number(getattr(self, name), name, 0)
        if self.views_per_model < 1:
            raise ValueError("views_per_model must be >= 1")
        if any(self.image_size % s for s in self.silhouette_scales):
            raise ValueError(
                f"silhouette_scales must divide image_size {self.image_size}, got {self.silhouette_scales}"
            )

    def to_dict(self) -> dict:
        values = asdict(self)
        values["decoder"] = self.decoder.to_dict()
        values["silhouette_scales"] = list(self.silhouette_scales)
        return values

    @classmethod
    def from_dict(cls, values: dict) -> "TrainConfig":
        """Strict; a partial ``decoder`` mapping changes only its keys of the default decoder."""
        if isinstance(values, dict) and isinstance(values.get("decoder"), dict):
            values = {**values, "decoder": merge(cls().decoder.to_dict(), values["decoder"])}
        return strict_from_dict(cls, values, "training config")


# What a resumed run may change: how long it runs, the end of the schedule (a free-latent
# phase included), how often it logs. Everything else must match the checkpoint's config.
_EXTENDABLE = (
    "max_steps",
    "decay_steps",
    "final_learning_rate",
    "log_every",
    "eval_every",
    "checkpoint_every",
    "free_latent_steps",
    "latent_learning_rate",
    "latent_match_weight",
)


def learning_rate_at(step: int, config: TrainConfig) -> float:
    """The learning rate of step ``step`` (0-based): ``learning_rate`` until the last
    ``decay_steps`` steps of ``max_steps``, then a half cosine down to ``final_learning_rate``.

    >>> config = TrainConfig(max_steps=100, decay_steps=40, learning_rate=1e-3, final_learning_rate=0.0,
    ...                      free_latent_steps=0)
    >>> [round(learning_rate_at(s, config), 6) for s in (0, 60, 80, 100)]
    [0.001, 0.001, 0.0005, 0.0]
    """
    return cosine_decay(step, config.max_steps, config.decay_steps, config.learning_rate, config.final_learning_rate)


def resume_changes(saved: dict, config: TrainConfig) -> list[str]:
    """The ``_EXTENDABLE`` fields that differ between a checkpoint's config and ``config``
    (``"max_steps 6000 -> 9000"``); raises ``TrainingError`` when any other field differs."""
    current = config.to_dict()
    saved = {**TrainConfig().to_dict(), **saved}  # a field added since the checkpoint was written had its default
    others = sorted(k for k in set(saved) | set(current) if k not in _EXTENDABLE and saved.get(k) != current.get(k))
    if others:
        raise TrainingError(
            f"was written with another config ({', '.join(others)} differ); resume with the same --config "
            f"(only {', '.join(_EXTENDABLE)} may change) or use a new --out"
        )
    return [f"{k} {saved[k]} -> {current[k]}" for k in _EXTENDABLE if saved.get(k) != current[k]]


def load_config(path: str | Path | None = None, overrides: dict | None = None) -> TrainConfig:
    """``TrainConfig``'s defaults, then the YAML file's keys, then ``overrides``; strictly:
    unknown keys and wrong types are errors."""
    return load_yaml_config(TrainConfig, path, overrides)


class PriorModel(nn.Module):
    """Encoder and decoder together, so that one DistributedDataParallel wraps both."""

    def __init__(self, config: DecoderConfig):
        super().__init__()
        self.encoder = Encoder(config.latent_size)
        # The classifier layer exists only so torchvision's state dicts load; the heads read
        # the pooled features before it, so it is frozen (and DDP then skips it).
        self.encoder.backbone.fc.requires_grad_(False)
        self.decoder = Decoder(config)

    def forward(self, images: torch.Tensor) -> tuple[Codes, Decoded]:
        codes = self.encoder(images)
        return codes, self.decoder(codes.shape, codes.texture)


def object_to_camera(verts: torch.Tensor, world_to_camera: torch.Tensor, scale: torch.Tensor) -> torch.Tensor:
    """Canonical verts (B, V, 3) scaled by ``scale (B,)`` and moved by ``world_to_camera (B, 4, 4)``."""
    metric = verts * scale[:, None, None]
    return metric @ world_to_camera[:, :3, :3].transpose(1, 2) + world_to_camera[:, None, :3, 3]


@dataclass(frozen=True)
class Batch:
    """One step's data. images: (B, S, S, 3) encoded views; targets for B * P renders."""

    images: torch.Tensor
    target_rgb: torch.Tensor
    target_alpha: torch.Tensor
    K: torch.Tensor
    world_to_camera: torch.Tensor
    scale: torch.Tensor  # (B * P,)
    models: torch.Tensor  # (B,) int64 rows of the ViewSet


def gather_batch(
    views: ViewSet,
    models: torch.Tensor,
    encoded: torch.Tensor,
    targets: torch.Tensor,
    device: torch.device | str = "cpu",
) -> Batch:
    """Batch of ``models (M,)``: their views ``encoded (M,)`` to encode and ``targets (M, P)`` to render."""
    rows = models[:, None].expand_as(targets).reshape(-1)
    cols = targets.reshape(-1)
    return Batch(
        images=views.rgb[models, encoded].to(device),
        target_rgb=views.rgb[rows, cols].to(device),
        target_alpha=views.alpha[rows, cols].to(device),
        K=views.K[rows, cols].to(device),
        world_to_camera=views.world_to_camera[rows, cols].to(device),
        scale=views.scale[rows].to(device),
        models=models.to(device),
    )


def step_generator(seed: int, step: int) -> torch.Generator:
    return torch.Generator().manual_seed(seed * 1_000_003 + step)


def draw_batch(
    views: ViewSet,
    config: TrainConfig,
    step: int,
    rank: int = 0,
    world_size: int = 1,
    device: torch.device | str = "cpu",
) -> tuple[Batch, torch.Generator]:
    """The step's batch (this rank's share of it) and the step's generator (for L_h samples)."""
    generator = step_generator(config.seed, step)
    models = torch.randint(views.num_models, (config.batch_models,), generator=generator)
    per_model = min(config.views_per_model, views.num_views)
    chosen = torch.stack(
        [torch.randperm(views.num_views, generator=generator)[:per_model] for _ in range(config.batch_models)]
    )
    models, chosen = models[rank::world_size], chosen[rank::world_size]
    return gather_batch(views, models, chosen[:, 0], chosen, device), generator


@dataclass(frozen=True)
class StepLosses:
    total: torch.Tensor
    silhouette: torch.Tensor
    colour: torch.Tensor
    smoothness: torch.Tensor
    normal: torch.Tensor
    sphere: torch.Tensor


def render_decoded(decoded: Decoded, decoder: Decoder, batch: Batch, sigma: float):
    """Render each decoded car at its ``P`` target cameras (ordered car by car)."""
    cars = decoded.verts.shape[0]
    per_car = batch.K.shape[0] // cars
    verts = decoded.verts.repeat_interleave(per_car, dim=0)
    camera_verts = object_to_camera(verts, batch.world_to_camera, batch.scale)
    texture_index = torch.arange(cars, device=verts.device).repeat_interleave(per_car)
    size = batch.target_alpha.shape[1:]
    return render_mesh(
        camera_verts,
        decoder.faces,
        batch.K,
        size,
        textures=decoded.textures,
        face_uvs=decoder.face_uvs,
        face_tiles=decoder.face_tiles,
        texture_index=texture_index,
        settings=RasterSettings(sigma=sigma),
    )


def compute_losses(
    codes: Codes,
    decoded: Decoded,
    decoder: Decoder,
    batch: Batch,
    config: TrainConfig,
    edges: torch.Tensor,
    pairs: torch.Tensor,
    generator: torch.Generator,
) -> StepLosses:
    rendered = render_decoded(decoded, decoder, batch, config.sigma)
    silhouette = silhouette_iou_loss(rendered.alpha, batch.target_alpha, config.silhouette_scales)
    colour = masked_l1(rendered.rgb, batch.target_rgb, batch.target_alpha)
    smoothness = laplacian_loss(decoded.verts, edges)
    normal = normal_consistency_loss(decoded.verts, decoder.faces, pairs)
    dim = codes.shape.shape[1]
    samples = sample_sphere(2 * config.sphere_samples, dim, generator, device=codes.shape.device)
    sphere = sphere_regularizer(codes.shape, samples[: config.sphere_samples]) + sphere_regularizer(
        codes.texture, samples[config.sphere_samples :]
    )
    total = (
        config.silhouette_weight * silhouette
        + config.colour_weight * colour
        + config.smoothness_weight * smoothness
        + config.normal_weight * normal
        + config.sphere_weight * sphere
    )
    return StepLosses(total, silhouette, colour, smoothness, normal, sphere)


@torch.no_grad()
def encode_latent_table(model: PriorModel, views: ViewSet, device, chunk: int = 64) -> torch.Tensor:
    """The free-latent phase's start: every model's codes of its view 0, encoded in eval mode.

    Returns (M, 2 D) float32 on ``device``: shape latent in the first D columns, texture in the
    last D (both unit norm), one row per model of ``views``.
    """
    was_training = model.training
    model.eval()
    rows = []
    for start in range(0, views.num_models, chunk):
        codes = model.encoder(views.rgb[start : start + chunk, 0].to(device))
        rows.append(torch.cat([codes.shape, codes.texture], dim=1))
    model.train(was_training)
    return torch.cat(rows)


def table_codes(table: torch.Tensor, models: torch.Tensor) -> Codes:
    """The batch's rows of a latent table (M, 2 D) as unit-norm Codes; the rows' gradient is
    sparse (only ``models`` get one), for ``torch.optim.SparseAdam``."""
    rows = nn.functional.embedding(models, table, sparse=True)
    dim = table.shape[1] // 2
    return Codes(shape=normalize(rows[:, :dim]), texture=normalize(rows[:, dim:]))


def latent_match_loss(predicted: Codes, target: Codes) -> torch.Tensor:
    """Mean cosine distance of the encoder's codes to the table's (held fixed), shape plus texture."""
    return (1 - (predicted.shape * target.shape.detach()).sum(1)).mean() + (
        1 - (predicted.texture * target.texture.detach()).sum(1)
    ).mean()


@torch.no_grad()
def evaluate_held_out(
    model: PriorModel, views: ViewSet, config: TrainConfig, device, max_models: int | None = None, novel_views: int = 4
) -> dict:
    """Novel-view quality on held-out models: encode view 0, render views 1..novel_views.

    Returns ``{"iou": mean hard silhouette IoU, "colour_l1": mean colour L1 inside the target}``.
    """
    was_training = model.training
    model.eval()
    count = views.num_models if max_models is None else min(views.num_models, max_models)
    novel = min(novel_views, views.num_views - 1)
    ious, l1s = [], []
    for start in range(0, count, 16):
        index = torch.arange(start, min(start + 16, count))
        batch = gather_batch(
            views, index, torch.zeros_like(index), torch.arange(1, novel + 1).expand(len(index), -1), device
        )
        codes, decoded = model(batch.images)
        rendered = render_decoded(decoded, model.decoder, batch, config.sigma)
        ious.append(hard_iou(rendered.alpha, batch.target_alpha))
        weight = batch.target_alpha[..., None]
        l1s.append(
            ((rendered.rgb - batch.target_rgb).abs() * weight).sum((1, 2, 3))
            / (3 * weight.sum((1, 2, 3)).clamp(min=1e-6))
        )
    model.train(was_training)
    return {"iou": float(torch.cat(ious).mean()), "colour_l1": float(torch.cat(l1s).mean())}


@torch.no_grad()
def image_grid(model: PriorModel, views: ViewSet, config: TrainConfig, device, count: int = 4) -> torch.Tensor:
    """(rows * S, 4 * S, 3) float: input | reconstruction | two novel views, for ``count`` models."""
    was_training = model.training
    model.eval()
    index = torch.arange(min(count, views.num_models))
    targets = torch.tensor([0, 1, 2]).clamp(max=views.num_views - 1).expand(len(index), -1)
    batch = gather_batch(views, index, torch.zeros_like(index), targets, device)
    codes, decoded = model(batch.images)
    rendered = (
        render_decoded(decoded, model.decoder, batch, config.sigma)
        .rgb.reshape(len(index), 3, *batch.target_rgb.shape[1:])
        .cpu()
    )
    model.train(was_training)
    panels = torch.cat([views.rgb[index, 0][:, None], rendered], dim=1)  # (n, 4, S, S, 3)
    n, k, s = panels.shape[:3]
    return panels.permute(0, 2, 1, 3, 4).reshape(n * s, k * s, 3).clamp(0, 1)


def load_checkpoint(path: Path) -> dict:
    try:
        return torch.load(path, map_location="cpu", weights_only=True)
    except Exception as error:  # a truncated or foreign file: say which, in one line
        raise TrainingError(
            f"{path}: not a readable training checkpoint ({type(error).__name__}: {str(error).splitlines()[0][:200]})"
        ) from None


def distributed_setup(device: str) -> tuple[str, int, int]:
    """Join the torchrun process group when WORLD_SIZE > 1; returns (device, rank, world size)."""
    import torch.distributed as dist

    world_size = int(os.environ.get("WORLD_SIZE", "1"))
    rank = int(os.environ.get("RANK", "0"))
    if world_size > 1 and not dist.is_initialized():
        dist.init_process_group(backend="nccl" if device.startswith("cuda") else "gloo")
    if device.startswith("cuda") and world_size > 1:
        device = f"cuda:{int(os.environ.get('LOCAL_RANK', '0'))}"
        torch.cuda.set_device(device)
    if world_size > 1 and not device.startswith("cuda"):
        torch.set_num_threads(max(1, (os.cpu_count() or 1) // int(os.environ.get("LOCAL_WORLD_SIZE", world_size))))
    return device, rank, world_size


def _check_run(config: TrainConfig, data: list[Path], out: Path, resume: bool, progress: bool):
    """Everything that can refuse the run, before OUT gets a file (a run stopped by bad input
    leaves no log, split or empty folder behind). Returns (train ids, held-out ids, train views,
    held-out views or None, checkpoint state or None, the resumed config's changes)."""
    checkpoint_path = out / CHECKPOINT
    if resume and not checkpoint_path.is_file():
        raise TrainingError(f"--resume: {checkpoint_path} does not exist; drop --resume to start a new run")
    if checkpoint_path.is_file() and not resume:
        raise TrainingError(
            f"--out {out}: holds a checkpoint already; pass --resume to continue it, or choose another folder"
        )
    files = list_view_files(data)
    train_ids, held_ids = split_models([f.stem for f in files], config.held_out_fraction, config.split_seed)
    if not train_ids:
        raise TrainingError("every model fell into the held-out split; lower held_out_fraction or add models")
    by_id = {f.stem: f for f in files}
    train_views = load_views([by_id[m] for m in train_ids], config.image_size, progress=progress)
    held_views = load_views([by_id[m] for m in held_ids], config.image_size) if held_ids else None
    state = load_checkpoint(checkpoint_path) if resume else None
    changes: list[str] = []
    if state is not None:
        try:
            changes = resume_changes(state.get("config") or {}, config)
        except TrainingError as error:
            raise TrainingError(f"{checkpoint_path}: {error}") from None
    return train_ids, held_ids, train_views, held_views, state, changes


class RunLog:
    """train.log, the caller's ``log`` and TensorBoard (when installed), on the main process only."""

    def __init__(self, out: Path, main_process: bool, log: Callable[[str], None] | None, step: int):
        self.file = open(out / "train.log", "a") if main_process else None
        self.log = log if main_process else None
        self.writer = None
        if main_process:
            try:
                from torch.utils.tensorboard import SummaryWriter

                self.writer = SummaryWriter(str(out / "tensorboard"), purge_step=step)
            except ImportError:
                pass

    def say(self, message: str) -> None:
        if self.file:
            self.file.write(message + "\n")
            self.file.flush()
        if self.log:
            self.log(message)

    def scalars(self, values: dict, step: int) -> None:
        if self.writer:
            for key, value in values.items():
                self.writer.add_scalar(key, value, step)

    def close(self) -> None:
        if self.writer:
            self.writer.close()
        if self.file:
            self.file.close()


@dataclass
class _Latents:
    """The free-latent phase's table (one code per training car) and its sparse optimiser."""

    table: nn.Parameter
    optimizer: torch.optim.Optimizer


def _start_latents(model, train_views, config: TrainConfig, device: str, saved: dict | None, say) -> _Latents:
    """The free-latent table: the checkpoint's, or the encoder's codes of each car's view 0."""
    if saved is not None:
        table = nn.Parameter(saved["latents"].to(device))
    else:
        table = nn.Parameter(encode_latent_table(model, train_views, device))
        say(f"free latents from here on ({train_views.num_models} models' codes of view 0 as the start)")
    optimizer = torch.optim.SparseAdam([table], lr=config.latent_learning_rate)
    if saved is not None:
        optimizer.load_state_dict(saved["latent_optimizer"])
        for group in optimizer.param_groups:  # a resumed config may change it; the saved state would win
            group["lr"] = config.latent_learning_rate
    return _Latents(table, optimizer)


def average_over_ranks(tensors, world_size: int) -> None:
    import torch.distributed as dist

    for tensor in tensors:
        dist.all_reduce(tensor)
        tensor.div_(world_size)


def train(
    config: TrainConfig,
    data: list[Path],
    out: Path,
    *,
    resume: bool = False,
    device: str = "cpu",
    max_steps: int | None = None,
    progress: bool = True,
    log: Callable[[str], None] | None = None,
) -> dict:
    """Run (or resume) training into ``out``; returns the final held-out metrics and step.

    Writes ``out/checkpoint.pt`` (everything a resume needs) and ``out/decoder.safetensors``
    every ``checkpoint_every`` steps and at the end, ``train.log``, ``split.json`` and, with
    TensorBoard installed, ``tensorboard/``. Under torchrun each process trains on its share of
    every batch (DistributedDataParallel); only rank 0 writes.
    """
    from tqdm import tqdm

    keep_freed_memory()
    device, rank, world_size = distributed_setup(device)
    distributed, main_process = world_size > 1, rank == 0
    checkpoint_path = out / CHECKPOINT
    train_ids, held_ids, train_views, held_views, state, changes = _check_run(
        config, data, out, resume, progress and main_process
    )
    out.mkdir(parents=True, exist_ok=True)
    if main_process:
        (out / "split.json").write_text(
            json.dumps({"train": train_ids, "held_out": held_ids, "data": [str(d) for d in data]}, indent=1)
        )

    torch.manual_seed(config.seed)
    model = PriorModel(config.decoder).to(device)
    optimizer = torch.optim.Adam([p for p in model.parameters() if p.requires_grad], lr=config.learning_rate)
    step, latents = 0, None
    if state is not None:
        model.load_state_dict(state["model"])
        optimizer.load_state_dict(state["optimizer"])
        torch.set_rng_state(state["rng"])
        step = int(state["step"])
    run_log = RunLog(out, main_process, log, step)
    if main_process and run_log.writer is None:
        run_log.say("tensorboard is not installed: no TensorBoard logs")
    if state is not None:
        run_log.say(f"resumed from step {step}" + (f" ({'; '.join(changes)})" if changes else ""))
    wrapped: nn.Module = nn.parallel.DistributedDataParallel(model) if distributed else model
    edges, pairs = mesh_edges(model.decoder.faces), face_pairs(model.decoder.faces)
    end = min(config.max_steps, max_steps) if max_steps is not None else config.max_steps

    def save(at_step: int) -> None:
        # DDP broadcasts rank 0's buffers at each forward, so after a step the BatchNorm
        # statistics differ by rank; their average over ranks is the statistic of the whole batch.
        if distributed:
            average_over_ranks([b for b in model.buffers() if b.is_floating_point()], world_size)
        if not main_process:
            return
        payload = {
            "step": at_step,
            "model": model.state_dict(),
            "optimizer": optimizer.state_dict(),
            "rng": torch.get_rng_state(),
            "config": config.to_dict(),
        }
        if latents is not None:
            payload["latents"] = latents.table.detach().cpu()
            payload["latent_optimizer"] = latents.optimizer.state_dict()
        atomic_write(checkpoint_path, lambda handle: torch.save(payload, handle))
        about = {
            "step": at_step,
            "train_models": len(train_ids),
            "held_out_models": len(held_ids),
            "data": [str(d) for d in data],
            "image_size": config.image_size,
            "free_latent_steps": config.free_latent_steps,
        }
        save_decoder(model.decoder, out / RELEASED, about)

    metrics: dict = {}
    bar = tqdm(total=end, initial=step, desc="train-prior", unit="step", disable=not (progress and main_process))
    images_done, started = 0, time.perf_counter()
    model.train()
    free_from = config.max_steps - config.free_latent_steps if config.free_latent_steps else None
    while step < end:
        if free_from is not None and step >= free_from and latents is None:
            saved = state if state is not None and "latents" in state else None
            latents = _start_latents(
                model, train_views, config, device, saved, lambda message: run_log.say(f"step {step}: {message}")
            )
        batch, losses, match = _training_step(
            model,
            wrapped,
            optimizer,
            latents,
            train_views,
            config,
            step,
            rank,
            world_size,
            device,
            edges,
            pairs,
            checkpoint_path,
        )
        step += 1
        images_done += batch.images.shape[0] * world_size
        bar.update(1)
        if step % config.log_every == 0 or step == end:
            rate = images_done / max(time.perf_counter() - started, 1e-9)
            _log_losses(run_log, bar, losses, match, rate, optimizer.param_groups[0]["lr"], step)
        if main_process and held_views is not None and (step % config.eval_every == 0 or step == end):
            metrics = evaluate_held_out(model, held_views, config, device, config.eval_models)
            _log_held_out(run_log, metrics, model, held_views, config, device, step)
        if step % config.checkpoint_every == 0 or step == end:
            save(step)
    end_run(bar, run_log, distributed)
    return {"step": step, **metrics}


def end_run(bar, run_log: RunLog, distributed: bool) -> None:
    """Close a training run's bar and log; under torchrun wait until every rank is done."""
    bar.close()
    run_log.close()
    if distributed:
        import torch.distributed as dist

        dist.barrier()


def _training_step(
    model,
    wrapped,
    optimizer,
    latents,
    train_views,
    config: TrainConfig,
    step: int,
    rank: int,
    world_size: int,
    device: str,
    edges,
    pairs,
    checkpoint_path: Path,
):
    """One optimiser step on this rank's share of step ``step``'s batch; returns (batch, losses,
    latent-match loss or None). Through the encoder while ``latents`` is None, else from the
    free-latent table (outside DDP: the gradients are averaged over ranks by hand)."""
    batch, generator = draw_batch(train_views, config, step, rank, world_size, device)
    match = None
    if latents is None:
        codes, decoded = wrapped(batch.images)
    else:
        codes = table_codes(latents.table, batch.models)
        decoded = model.decoder(codes.shape, codes.texture)
        if config.latent_match_weight > 0:
            match = latent_match_loss(model.encoder(batch.images), codes)
    losses = compute_losses(codes, decoded, model.decoder, batch, config, edges, pairs, generator)
    total = losses.total if match is None else losses.total + config.latent_match_weight * match
    if not bool(torch.isfinite(total)):
        kept = (
            f"the last good checkpoint {checkpoint_path} is kept"
            if checkpoint_path.is_file()
            else "no checkpoint was written yet"
        )
        raise TrainingError(f"loss is not finite at step {step}; stopping ({kept})")
    optimizer.zero_grad(set_to_none=True)
    if latents is not None:
        latents.optimizer.zero_grad(set_to_none=True)
    total.backward()
    if latents is not None and world_size > 1:
        average_over_ranks([p.grad for p in model.parameters() if p.grad is not None], world_size)
        dense = latents.table.grad.to_dense()
        average_over_ranks([dense], world_size)
        latents.table.grad = dense.to_sparse(1)
    for group in optimizer.param_groups:
        group["lr"] = learning_rate_at(step, config)
    optimizer.step()
    if latents is not None:
        latents.optimizer.step()
    return batch, losses, match


def _log_losses(run_log: RunLog, bar, losses, match, rate: float, learning_rate: float, step: int) -> None:
    names = ("total", "silhouette", "colour", "smoothness", "normal", "sphere")
    values = {k: float(getattr(losses, k).detach()) for k in names}
    if match is not None:
        values["latent_match"] = float(match.detach())
    bar.set_postfix(loss=f"{values['total']:.4f}", img_s=f"{rate:.1f}")
    run_log.say(
        f"step {step} "
        + " ".join(f"{k} {v:.5f}" for k, v in values.items())
        + f" images/s {rate:.2f} lr {learning_rate:.3g}"
    )
    run_log.scalars(
        {
            **{f"loss/{k}": v for k, v in values.items()},
            "speed/images_per_second": rate,
            "learning_rate": learning_rate,
        },
        step,
    )


def _log_held_out(
    run_log: RunLog, metrics: dict, model, held_views, config: TrainConfig, device: str, step: int
) -> None:
    run_log.say(f"step {step} held-out novel-view iou {metrics['iou']:.4f} colour_l1 {metrics['colour_l1']:.4f}")
    run_log.scalars({"held_out/iou": metrics["iou"], "held_out/colour_l1": metrics["colour_l1"]}, step)
    if run_log.writer:
        grid = image_grid(model, held_views, config, device)
        run_log.writer.add_image("held_out/input_reconstruction_novel", grid, step, dataformats="HWC")
