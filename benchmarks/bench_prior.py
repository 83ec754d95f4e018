"""The prior's speed and quality.

    PYOPENGL_PLATFORM=osmesa .venv/bin/python benchmarks/bench_prior.py --run RUN_DIR \\
        --views VIEWS_DIR --gazebo-views GAZEBO_VIEWS_DIR --cars CARS_ROOT [--quick]

Speed (2 threads): decoder forward and forward + backward for 1, 6 and 30 cars, for the CPU
and paper configs, beside one renderer step (6 cars x 6 renders, 64 x 64, fwd + bwd) for scale;
training images per second. Quality on held-out models (never trained on):
(a) encoder + decoder: silhouette IoU at views other than the encoded one;
(b) the shape latent alone fitted through decoder and renderer (known cameras, 4 views,
    200 Adam steps, decoded mesh normalised to its extent and scaled to the target's),
    silhouette IoU at two other views; beside a cuboid of the right extent and the
    undeformed base shape.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from prior import keep_freed_memory, render_mesh  # noqa: E402
from prior.decoder import Decoder  # noqa: E402
from prior.render.mesh_template import cube_template  # noqa: E402
from prior.train import (
    PriorModel,
    TrainConfig,
    compute_losses,
    draw_batch,
    evaluate_held_out,
    load_config,
    object_to_camera,
)  # noqa: E402
from prior.losses import face_pairs, hard_iou, mesh_edges, silhouette_iou_loss  # noqa: E402
from prior.views import list_view_files, load_views  # noqa: E402
from fit.parameters import normalise_extent  # noqa: E402


def median_ms(fn, repeats: int) -> float:
    fn()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return 1000 * float(np.median(times))


def decoder_speed(config_path: Path, repeats: int) -> list[tuple]:
    decoder = Decoder(load_config(config_path).decoder)
    rows = []
    for count in (1, 6, 30):
        z, t = torch.randn(count, 8), torch.randn(count, 8)
        with torch.no_grad():
            forward = median_ms(lambda: decoder(z, t), repeats)
        zg, tg = z.clone().requires_grad_(True), t.clone().requires_grad_(True)

        def both():
            out = decoder(zg, tg)
            (out.verts.sum() + out.textures.sum()).backward()

        rows.append((config_path.stem, count, forward, median_ms(both, repeats)))
    return rows


def renderer_step(repeats: int) -> float:
    decoder = Decoder(load_config(ROOT / "configs" / "prior_cpu.yaml").decoder)
    with torch.no_grad():
        decoded = decoder(torch.randn(6, 8), torch.randn(6, 8))
    verts = (
        normalise_extent(decoded.verts) * torch.tensor([3.9, 1.5, 1.6]) + torch.tensor([0.0, 0.0, 10.0])
    ).repeat_interleave(6, 0)
    K = torch.tensor([[70.0, 0, 31.5], [0, 70.0, 31.5], [0, 0, 1]]).expand(36, 3, 3).contiguous()
    textures = decoded.textures.clone().requires_grad_(True)
    verts = verts.requires_grad_(True)
    index = torch.arange(6).repeat_interleave(6)

    def step():
        out = render_mesh(
            verts,
            decoder.faces,
            K,
            (64, 64),
            textures=textures,
            face_uvs=decoder.face_uvs,
            face_tiles=decoder.face_tiles,
            texture_index=index,
        )
        (out.rgb.sum() + out.alpha.sum() + out.depth.sum()).backward()

    return median_ms(step, repeats)


def texture_layouts(repeats: int) -> list[tuple[str, float]]:
    """The decoder's texture output layout, measured where it matters: decoding 6 cars'
    textures and a fitter-sized texture lookup (36 crops of 64 x 64, forward and backward
    into the decoder's weights). Layouts: the decoder's contiguous (B, 6, T, T, 3)
    channels-last tiles (what ``render_mesh`` takes; the lookup reads them as a strided
    channels-last atlas), and for comparison the convolution output (B, 3, T, 6 T) sampled in
    place by one grid_sample (what a renderer taking channels-first atlases would do)."""
    from prior.render.shading import sample_texture

    decoder = Decoder(load_config(ROOT / "configs" / "prior_cpu.yaml").decoder)
    size = decoder.config.texture_size
    generator = torch.Generator().manual_seed(0)
    uv = torch.rand(36, 64, 64, 2, generator=generator)
    tile = torch.randint(0, 6, (36, 64, 64), generator=generator)
    index = torch.arange(6).repeat_interleave(6)
    latents = torch.randn(6, 8, generator=generator)

    def channels_first() -> torch.Tensor:
        x = decoder.texture_in(torch.nn.functional.normalize(latents, dim=1)).reshape(
            6, decoder.config.texture_widths[0], decoder.config.texture_base, -1
        )
        atlas = torch.sigmoid(decoder.texture_net(torch.relu(x)))  # (6, 3, T, 6T): tiles side by side
        u = (uv[..., 0].clamp(0.5 / size, 1 - 0.5 / size) + tile) / 6
        grid = torch.stack([2 * u - 1, 2 * uv[..., 1].clamp(0.5 / size, 1 - 0.5 / size) - 1], -1)
        return torch.nn.functional.grid_sample(atlas[index], grid, mode="bilinear", align_corners=False)

    cases = {
        "(B, 6, T, T, 3) channels-last, as shipped": lambda: sample_texture(
            decoder.decode_texture(latents), uv, tile, index
        ),
        "(B, 3, T, 6T) channels-first atlas": channels_first,
    }
    rows = []
    for name, lookup in cases.items():

        def step(lookup=lookup):
            decoder.zero_grad(set_to_none=True)
            lookup().sum().backward()

        rows.append((name, median_ms(step, repeats)))
    return rows


def training_speed(views, config_path: Path, steps: int) -> float:
    config = load_config(config_path)
    model = PriorModel(config.decoder)
    optimizer = torch.optim.Adam([p for p in model.parameters() if p.requires_grad], lr=config.learning_rate)
    edges, pairs = mesh_edges(model.decoder.faces), face_pairs(model.decoder.faces)

    def step(index):
        batch, generator = draw_batch(views, config, index)
        codes, decoded = model(batch.images)
        losses = compute_losses(codes, decoded, model.decoder, batch, config, edges, pairs, generator)
        optimizer.zero_grad()
        losses.total.backward()
        optimizer.step()

    step(0)
    start = time.perf_counter()
    for index in range(1, steps + 1):
        step(index)
    return steps * config.batch_models / (time.perf_counter() - start)


def model_extents(cars_roots: list[Path], model_ids) -> dict:
    """Canonical extents (x, y, z; longest 1) of each model, read from its mesh."""
    from data_tools.shapenet import list_models, load_model

    wanted, out = set(model_ids), {}
    for root in cars_roots:
        for folder in list_models(root):
            if folder.name in wanted:
                bounds = load_model(folder).bounds
                out[folder.name] = torch.tensor(bounds[1] - bounds[0], dtype=torch.float32)
    return out


def latent_fit(
    decoder: Decoder,
    views,
    index: int,
    extent: torch.Tensor,
    fit_views=(0, 1, 2, 3),
    test_views=(4, 5),
    steps: int = 200,
    init_norm: float = 0.0,
) -> dict:
    """Shape latent alone (texture unused) fitted to silhouettes at ``fit_views``; IoU at ``test_views``.

    The latent starts from an N(0, 0.01) draw (the paper's), rescaled to ``init_norm`` when that
    is > 0 (fit-kitti's ``shape_init_norm``; 1 in ``configs/fit.yaml``).
    """

    def cameras(cols):
        cols = torch.tensor(cols)
        return views.K[index, cols], views.world_to_camera[index, cols], views.alpha[index, cols]

    K_fit, pose_fit, target_fit = cameras(fit_views)
    K_test, pose_test, target_test = cameras(test_views)
    scale = views.scale[index]

    def render(unit, K, pose):
        verts = object_to_camera((unit * extent).expand(K.shape[0], -1, -1), pose, scale.expand(K.shape[0]))
        colours = torch.ones(K.shape[0], verts.shape[1], 3)
        return render_mesh(verts, decoder.faces, K, views.alpha.shape[-2:], vertex_colors=colours).alpha

    latent = torch.randn(1, 8, generator=torch.Generator().manual_seed(index)) * 0.01
    if init_norm > 0:
        latent = latent * (init_norm / latent.norm())  # as fit-kitti rescales its start
    latent.requires_grad_(True)
    optimizer = torch.optim.Adam([latent], lr=0.03, betas=(0.5, 0.9))
    for _ in range(steps):
        unit = normalise_extent(decoder.decode_shape(latent))
        loss = silhouette_iou_loss(render(unit, K_fit, pose_fit), target_fit, (1, 4))
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
    with torch.no_grad():
        fitted_alpha = render(normalise_extent(decoder.decode_shape(latent)), K_test, pose_test)
        fitted = hard_iou(fitted_alpha, target_test).mean()
        template = cube_template(decoder.config.grid_size).verts[None]
        cuboid = hard_iou(render(normalise_extent(template), K_test, pose_test), target_test).mean()
        base = hard_iou(
            render(normalise_extent(decoder.config.bound * torch.tanh(decoder.base)[None]), K_test, pose_test),
            target_test,
        ).mean()
    return {
        "fitted": float(fitted),
        "cuboid": float(cuboid),
        "base": float(base),
        "target_alpha": target_test.numpy(),
        "fitted_alpha": fitted_alpha.numpy(),
    }


def overlay_figure(rows: list[tuple[str, dict]], path: Path) -> None:
    """Each model's held-out views: target silhouette (green) and fitted silhouette (magenta)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    views = rows[0][1]["target_alpha"].shape[0]
    fig, axes = plt.subplots(len(rows), views, figsize=(2.2 * views, 2.2 * len(rows)), squeeze=False)
    for r, (name, fit) in enumerate(rows):
        for v in range(views):
            target, fitted = fit["target_alpha"][v] > 0.5, fit["fitted_alpha"][v] > 0.5
            picture = np.ones(target.shape + (3,))
            picture[target & ~fitted] = (0.1, 0.7, 0.2)
            picture[fitted & ~target] = (0.8, 0.1, 0.7)
            picture[fitted & target] = (0.45, 0.45, 0.45)
            axes[r, v].imshow(picture)
            axes[r, v].set_xticks([])
            axes[r, v].set_yticks([])
            if v == 0:
                axes[r, v].set_ylabel(name, fontsize=8)
        axes[r, 0].set_title(f"IoU {fit['fitted']:.3f}", fontsize=8, loc="left")
    fig.suptitle("latent fit at unseen views: grey both, green target only, magenta fit only", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=80)
    plt.close(fig)


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument(
        "--run", type=Path, help="train-prior output folder (checkpoint.pt, split.json) for the quality part"
    )
    parser.add_argument("--views", type=Path, help="render-views folder of the procedural cars the run used")
    parser.add_argument("--gazebo-views", type=Path, help="render-views folder of ../shared/meshes/gazebo_cars")
    parser.add_argument(
        "--cars", type=Path, nargs="*", default=[], help="model roots for the extents (procedural cars, gazebo)"
    )
    parser.add_argument("--held-out", type=int, default=24, help="held-out procedural models to measure (default 24)")
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--skip-speed", action="store_true", help="only the quality part")
    parser.add_argument(
        "--init-norm",
        type=float,
        default=0.0,
        help="rescale the latent fit's N(0, 0.01) starting draw to this norm (fit-kitti's shape_init_norm; "
        "default 0: the draw as it is, the paper's start)",
    )
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--json", type=Path)
    parser.add_argument("--figure", type=Path, default=ROOT / "outputs" / "bench" / "prior_latent_fits.png")
    return parser


def main() -> None:
    args = _parser().parse_args()
    torch.set_num_threads(args.threads)
    keep_freed_memory()
    repeats = 5 if args.quick else 15
    results: dict = {"decoder": []}
    speed = not args.skip_speed
    print(f"{'config':14s}{'cars':>6s}{'fwd ms':>10s}{'fwd+bwd ms':>12s}{'per car':>10s}")
    for config in ("prior_cpu", "prior_paper") if speed else ():
        for name, count, forward, both in decoder_speed(
            ROOT / "configs" / f"{config}.yaml", 3 if config == "prior_paper" else repeats
        ):
            print(f"{name:14s}{count:6d}{forward:10.2f}{both:12.2f}{both / count:10.2f}")
            results["decoder"].append(
                {"config": name, "cars": count, "forward_ms": forward, "forward_backward_ms": both}
            )
    if speed:
        render_ms = renderer_step(repeats)
        results["renderer_step_ms"] = render_ms
        print(f"for scale, one renderer step (6 cars x 6 renders, 64 x 64, fwd+bwd): {render_ms:.1f} ms")
        results["texture_layouts_ms"] = {}
        print("texture layout: 6 cars' textures decoded + looked up in 36 crops, fwd+bwd")
        for name, ms in texture_layouts(repeats):
            results["texture_layouts_ms"][name] = ms
            print(f"  {name:44s}{ms:8.2f} ms")
    if args.views and speed:
        files = list_view_files([args.views])[:64]
        views = load_views(files, 64)
        rate = training_speed(views, ROOT / "configs" / "prior_cpu.yaml", 3 if args.quick else 10)
        results["training_images_per_second"] = rate
        print(f"training (prior_cpu, batch 16 x 3 renders): {rate:.1f} images/s")
    if args.run:
        state = torch.load(args.run / "checkpoint.pt", map_location="cpu", weights_only=True)
        config = TrainConfig.from_dict(state["config"])  # the run's own architecture, whatever its widths
        model = PriorModel(config.decoder)
        model.load_state_dict(state["model"])
        model.eval()
        split = json.loads((args.run / "split.json").read_text())
        held = split["held_out"][: args.held_out]
        sets = {}
        if args.views:
            files = {f.stem: f for f in list_view_files([args.views])}
            sets["procedural (held out)"] = load_views([files[m] for m in held], 64)
        if args.gazebo_views:
            files = {f.stem: f for f in list_view_files([args.gazebo_views])}
            sets["gazebo"] = load_views(
                [files[m] for m in ("hatchback", "pickup", "prius_hybrid", "suv") if m in files], 64
            )
        extents = model_extents(args.cars, [m for v in sets.values() for m in v.model_ids])
        print(
            f"\nquality at step {state['step']}   (a) encoder+decoder novel-view IoU   (b) latent fit IoU [cuboid / "
            "base shape]"
        )
        results["quality"] = {"step": int(state["step"])}
        figure_rows = []
        for name, views in sets.items():
            encoded = evaluate_held_out(model, views, config, "cpu", novel_views=4)
            fits = [
                latent_fit(model.decoder, views, i, extents[m], init_norm=args.init_norm)
                for i, m in enumerate(views.model_ids)
                if m in extents
            ]
            mean = {k: float(np.mean([f[k] for f in fits])) for k in ("fitted", "cuboid", "base")} if fits else {}
            figure_rows += [(f"{m}", f) for m, f in zip(views.model_ids, fits)][:6]
            results["quality"][name] = {
                "encoder_decoder_iou": encoded["iou"],
                "colour_l1": encoded["colour_l1"],
                "latent_fit": mean,
                "models": len(views.model_ids),
                "per_model_latent_fit": {m: f["fitted"] for m, f in zip(views.model_ids, fits)},
            }
            print(
                f"  {name:24s} (a) {encoded['iou']:.3f}   (b) {mean.get('fitted', float('nan')):.3f} "
                f"[{mean.get('cuboid', float('nan')):.3f} / {mean.get('base', float('nan')):.3f}]   "
                f"{len(views.model_ids)} models"
            )
        if figure_rows:
            args.figure.parent.mkdir(parents=True, exist_ok=True)
            overlay_figure(figure_rows, args.figure)
            print(f"figure: {args.figure}")
    if args.json:
        args.json.write_text(json.dumps(results, indent=1))


if __name__ == "__main__":
    main()
