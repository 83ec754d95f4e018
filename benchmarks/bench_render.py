"""Renderer benchmark: monodr's rasteriser vs a dense soft rasteriser and pyrender on OSMesa.

36 crops (6 randomly deformed, textured cars x 6 rotation hypotheses) at 64 x 64 and
128 x 128: RGB + silhouette + depth, forward and forward + backward (gradients to vertices and
textures). Every configuration runs in a fresh subprocess so its peak memory (max RSS growth)
is its own. Prints a table, writes ``results.json`` and pictures to ``--out``.

    python benchmarks/bench_render.py [--quick] [--threads 2] [--out outputs/bench]
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

NUM_CARS, HYPOTHESES = 6, 6


def _peak_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def worker(config: dict) -> dict:
    import torch

    torch.set_num_threads(config["threads"])
    if config["method"] == "monodr" and not config.get("glibc_defaults"):
        from prior import keep_freed_memory

        keep_freed_memory()  # as the commands that render run
    from scenes import benchmark_loss, random_cars

    device = torch.device(config["device"])
    crops = random_cars(NUM_CARS, HYPOTHESES, config["size"], seed=0)
    template = crops.template
    size = (config["size"], config["size"])
    backward = config["backward"]
    count = config.get("crops", NUM_CARS * HYPOTHESES)
    verts0 = crops.verts[:count].to(device)
    K = crops.K[:count].to(device)
    tex0 = crops.textures.to(device)
    index = crops.texture_index[:count].to(device)
    faces = template.faces.to(device)

    if config["method"] == "monodr":
        from prior import render_mesh

        # Leaves that persist across steps, as the parameters of an optimisation would.
        verts = verts0.clone().requires_grad_(backward)
        textures = tex0.clone().requires_grad_(backward)

        def run():
            verts.grad = textures.grad = None
            out = crops.render(render_mesh, verts, textures, config["size"])
            if backward:
                benchmark_loss(out).backward()
            if device.type == "cuda":
                torch.cuda.synchronize()
    elif config["method"] == "dense":
        from dense_soft_rasterizer import dense_soft_render

        face_colours = tex0.mean(dim=(2, 3))[index][:, template.face_tiles]

        verts = verts0.clone().requires_grad_(backward)
        colours = face_colours.clone().requires_grad_(backward)

        def run():
            verts.grad = colours.grad = None
            rgb, alpha, depth = dense_soft_render(verts, faces, K, size, colours)
            if backward:
                (rgb.mean() + alpha.mean() + depth.mean()).backward()
    else:
        return pyrender_worker(config, crops)

    before = _peak_mb()  # inputs built; the peak growth from here is this configuration's own
    run()  # warm-up
    return _timed(run, config, count, before)


def _timed(step, config: dict, count: int, before_mb: float) -> dict:
    """Median (and best) over rounds of ``repeats`` calls of ``step``: robust to the other
    tenants of a shared machine."""
    rounds = []
    for _ in range(config.get("rounds", 7)):
        start = time.perf_counter()
        for _ in range(config["repeats"]):
            step()
        rounds.append((time.perf_counter() - start) / config["repeats"])
    rounds.sort()
    return {
        "ms_per_crop": rounds[len(rounds) // 2] * 1000 / count,
        "best_ms_per_crop": rounds[0] * 1000 / count,
        "peak_mb": max(0.0, _peak_mb() - before_mb),
        "crops": count,
    }


def pyrender_worker(config: dict, crops) -> dict:
    import numpy as np

    from data_tools.offscreen import CV_TO_GL, OffscreenRenderer, intrinsics_camera, pyrender, set_intrinsics
    import trimesh

    template = crops.template
    faces = template.faces.numpy()
    size = config["size"]
    renderer = OffscreenRenderer((size, size))
    count = crops.verts.shape[0]
    scene = pyrender.Scene(ambient_light=np.ones(3), bg_color=np.zeros(4))
    # Same meshes and textures, unwelded so each corner has its UV in a per-car atlas.
    corner_uv = template.face_uvs.numpy().reshape(-1, 2).copy()
    tiles = np.repeat(template.face_tiles.numpy(), 3)
    atlas_uv = np.stack([corner_uv[:, 0], 1.0 - (tiles + corner_uv[:, 1]) / 6.0], 1)
    nodes = []
    for i in range(count):
        verts = crops.verts[i].numpy()[faces.reshape(-1)]
        atlas = (
            crops.textures[int(crops.texture_index[i])].numpy().reshape(-1, template.texture_size, 3) * 255
        ).astype(np.uint8)
        visual = trimesh.visual.TextureVisuals(
            uv=atlas_uv, image=__import__("PIL.Image", fromlist=["Image"]).fromarray(atlas)
        )
        mesh = trimesh.Trimesh(verts, np.arange(len(verts)).reshape(-1, 3), visual=visual, process=False)
        mesh.apply_transform(CV_TO_GL)
        node = scene.add(pyrender.Mesh.from_trimesh(mesh, smooth=False))
        node.mesh.is_visible = False
        nodes.append(node)
    camera_node = scene.add(intrinsics_camera(crops.K[0].numpy()), pose=np.eye(4))

    def render(i):
        nodes[i].mesh.is_visible = True
        set_intrinsics(camera_node.camera, crops.K[i].numpy())  # in place: a new camera per render leaks
        image = renderer.render_scene(scene)
        nodes[i].mesh.is_visible = False
        return image

    before = _peak_mb()
    for i in range(count):
        render(i)  # uploads and warm-up
    result = _timed(lambda: [render(i) for i in range(count)], config, count, before)
    renderer.close()
    return result


def run_config(config: dict) -> dict:
    env = dict(os.environ, PYOPENGL_PLATFORM=os.environ.get("PYOPENGL_PLATFORM", "osmesa"))
    out = subprocess.run(
        [sys.executable, __file__, "--worker", json.dumps(config)], capture_output=True, text=True, env=env
    )
    if out.returncode != 0:
        raise RuntimeError(f"benchmark worker failed for {config}:\n{out.stderr[-2000:]}")
    return json.loads(out.stdout.strip().splitlines()[-1])


def save_pictures(out_dir: Path, device: str) -> list[Path]:
    import numpy as np
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from prior import render_mesh
    from scenes import random_cars
    from data_tools.offscreen import OffscreenRenderer

    crops = random_cars(NUM_CARS, HYPOTHESES, 128, seed=0)
    t = crops.template
    out = crops.render(render_mesh, crops.verts.to(device), crops.textures.to(device), 128)
    rgb, alpha, depth = (x.detach().cpu().numpy() for x in (out.rgb, out.alpha, out.depth))
    with OffscreenRenderer((128, 128)) as renderer:
        reference = [
            renderer.render_mesh(
                crops.verts[j].numpy(), t.faces.numpy(), crops.K[j].numpy(), depth_only=True, double_sided=False
            ).depth
            for j in range(0, NUM_CARS * HYPOTHESES, HYPOTHESES)
        ]
    fig, axes = plt.subplots(4, NUM_CARS, figsize=(2.2 * NUM_CARS, 9))
    for i in range(NUM_CARS):
        j = i * HYPOTHESES
        ours_mask = depth[j] > 0
        theirs = reference[i]
        iou = (ours_mask & (theirs > 0)).sum() / max(1, (ours_mask | (theirs > 0)).sum())
        axes[0, i].imshow(rgb[j])
        axes[0, i].set_title(f"car {i}: RGB")
        axes[1, i].imshow(alpha[j], cmap="gray", vmin=0, vmax=1)
        axes[1, i].set_title("soft silhouette")
        axes[2, i].imshow(np.where(ours_mask, depth[j], np.nan), cmap="viridis")
        axes[2, i].set_title("depth (ours)")
        axes[3, i].imshow(np.where(theirs > 0, theirs, np.nan), cmap="viridis")
        axes[3, i].set_title(f"pyrender, IoU {iou:.3f}")
    for ax in axes.ravel():
        ax.axis("off")
    fig.tight_layout()
    path = out_dir / "renders.png"
    fig.savefig(path, dpi=80)
    plt.close(fig)
    return [path]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument(
        "--quick", action="store_true", help="fewer repeats, no 128 x 128 dense baseline (about a minute)"
    )
    parser.add_argument("--threads", type=int, default=2, help="torch threads (the targets assume 2)")
    parser.add_argument("--device", default="cpu", choices=["cpu", "cuda"], help="device for monodr's renderer")
    parser.add_argument(
        "--out", type=Path, default=ROOT / "outputs" / "bench", help="folder for results.json and pictures"
    )
    parser.add_argument("--worker", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.worker:
        print(json.dumps(worker(json.loads(args.worker))))
        return
    if args.device == "cuda":
        import torch

        if not torch.cuda.is_available():
            parser.error("--device cuda: no CUDA device is visible to torch")
    args.out.mkdir(parents=True, exist_ok=True)
    repeats = 1 if args.quick else 3
    rows = []
    for size in (64, 128):
        for glibc_defaults in (False, True):
            for backward in (False, True):
                config = dict(
                    method="monodr",
                    size=size,
                    backward=backward,
                    threads=args.threads,
                    device=args.device,
                    repeats=repeats,
                    glibc_defaults=glibc_defaults,
                )
                rows.append({**config, **run_config(config)})
        for backward in (False, True):
            if args.quick and size == 128:
                continue
            config = dict(
                method="dense",
                size=size,
                backward=backward,
                threads=args.threads,
                device="cpu",
                repeats=1,
                rounds=1,
                crops=1,
            )
            rows.append({**config, **run_config(config)})
        config = dict(
            method="pyrender-osmesa", size=size, backward=False, threads=args.threads, device="cpu", repeats=repeats
        )
        rows.append({**config, **run_config(config)})
    print(
        f"\nRenderer benchmark: {NUM_CARS * HYPOTHESES} crops, RGB + silhouette + depth, torch threads {args.threads}; "
        "ms/crop is the median of 7 rounds (dense: one render). monodr runs as the rendering commands do, with\n"
        "prior.keep_freed_memory(); 'monodr, glibc' is the same code with glibc's default allocator thresholds"
    )
    print(f"{'method':<18}{'size':>6}{'pass':>10}{'ms/crop':>12}{'peak MB':>10}{'vs monodr':>12}  target")
    targets = {(64, True): 1.5, (128, True): 5.0}
    for row in rows:
        ours = next(
            r
            for r in rows
            if r["method"] == "monodr"
            and r["size"] == row["size"]
            and r["backward"] == row["backward"]
            and not r["glibc_defaults"]
        )
        ratio = row["ms_per_crop"] / ours["ms_per_crop"]
        pass_name = "fwd+bwd" if row["backward"] else "fwd"
        note = ""
        if row.get("glibc_defaults"):
            row["method"] = "monodr, glibc"
        if row["method"].startswith("monodr"):
            if row["backward"]:
                limit = targets[(row["size"], True)]
                note = f"<= {limit} ms: {'met' if row['ms_per_crop'] <= limit else 'MISSED'}"
            else:
                osmesa = next(r for r in rows if r["method"] == "pyrender-osmesa" and r["size"] == row["size"])
                note = f"faster than pyrender: {'met' if row['ms_per_crop'] < osmesa['ms_per_crop'] else 'MISSED'}"
        print(
            f"{row['method']:<18}{row['size']:>6}{pass_name:>10}{row['ms_per_crop']:>12.2f}{row['peak_mb']:>10.0f}"
            f"{ratio:>11.1f}x  {note}"
        )
    (args.out / "results.json").write_text(json.dumps(rows, indent=2))
    pictures = save_pictures(args.out, args.device)
    print(f"\nresults: {args.out / 'results.json'}")
    for p in pictures:
        print(f"picture: {p}")


if __name__ == "__main__":
    main()
