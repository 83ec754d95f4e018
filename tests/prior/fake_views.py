"""A tiny render-views folder made with our own renderer: boxes of random proportions."""

import json
from pathlib import Path

import numpy as np
import torch

from data_tools.views import look_at
from prior import cube_template, render_mesh


def write_fake_views(folder: Path, models: int = 6, views: int = 4, size: int = 32, seed: int = 0) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    template = cube_template(grid_size=3)
    f = 1.5 * size
    K = np.array([[f, 0, (size - 1) / 2], [0, f, (size - 1) / 2], [0, 0, 1]], dtype=np.float32)
    ids = []
    for m in range(models):
        model_id = f"fake{m:03d}"
        half = np.array([0.5, rng.uniform(0.15, 0.25), rng.uniform(0.18, 0.24)], dtype=np.float32)
        verts = template.verts * torch.from_numpy(half / 0.5)
        scale = float(rng.uniform(3.5, 4.5))
        colour = torch.tensor(rng.uniform(0.2, 0.9, 3), dtype=torch.float32)
        w2c = np.stack(
            [look_at(rng.uniform(0, 360), rng.uniform(5, 25), 8.0 * scale / 3.88) for _ in range(views)]
        ).astype(np.float32)
        rot, trans = torch.from_numpy(w2c[:, :3, :3]), torch.from_numpy(w2c[:, :3, 3])
        cam = (verts[None] * scale) @ rot.transpose(1, 2) + trans[:, None]
        out = render_mesh(
            cam,
            template.faces,
            torch.from_numpy(K).expand(views, 3, 3),
            (size, size),
            vertex_colors=colour.expand(views, template.num_verts, 3),
        )
        hard = out.depth > 0
        np.savez_compressed(
            folder / f"{model_id}.npz",
            rgb=(out.rgb * hard[..., None] * 255).round().byte().numpy(),
            alpha=(hard * 255).byte().numpy(),
            depth=out.depth.numpy().astype(np.float32),
            K=np.repeat(K[None], views, 0),
            world_to_camera=w2c,
            azimuth=np.zeros(views, np.float32),
            elevation=np.zeros(views, np.float32),
            distance=np.zeros(views, np.float32),
            scale=np.float32(scale),
        )
        ids.append(model_id)
    (folder / "index.json").write_text(json.dumps({"format_version": 1, "views": views, "models": ids, "skipped": {}}))
    return folder
