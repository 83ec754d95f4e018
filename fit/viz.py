"""Pictures of a fitted frame: renders over the image, a bird's-eye view, the cars as GLB.

``write_visuals`` writes ``<id>.png`` (the image with each fitted car's render blended over
it and its 2D box), ``<id>_bev.png`` (ground truth green when ``label_2`` exists,
predictions red, depth-map points grey; x right, z forward, metres) and ``<id>.glb`` (every
fitted car, metric-sized and posed, in one scene: ``posed_meshes``).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import torch


def overlay(inputs, fit, decoder) -> np.ndarray:
    """(H, W, 3) float image with the fitted cars rendered over it at 60 % opacity."""
    from prior import render_mesh

    from .parameters import normalise_extent, place_mesh, translation_shift

    image = inputs.image.copy()
    if not fit.cars:
        return image
    finite = [c for c in fit.cars if c["finite"]]
    if not finite:
        return image
    P = torch.tensor(inputs.calib.P2, dtype=torch.float32)
    shift = translation_shift(P)
    shape = torch.tensor([c["variables"]["shape"] for c in finite], dtype=torch.float32)
    texture = torch.tensor([c["variables"]["texture"] for c in finite], dtype=torch.float32)
    with torch.no_grad():
        decoded = decoder(shape, texture)
        verts = place_mesh(normalise_extent(decoded.verts), torch.tensor([c["location"] for c in finite], dtype=torch.float32),
                           torch.tensor([c["dimensions"] for c in finite], dtype=torch.float32),
                           torch.tensor([c["rotation_y"] for c in finite], dtype=torch.float32))
        height, width = image.shape[:2]
        out = render_mesh(verts + shift, decoder.faces, P[:, :3].expand(len(finite), 3, 3).contiguous(), (height, width),
                          textures=decoded.textures, face_uvs=decoder.face_uvs, face_tiles=decoder.face_tiles)
    depth = torch.where(out.depth > 0, out.depth, torch.inf)
    front = depth.argmin(dim=0)
    alpha = out.alpha.gather(0, front[None])[0].numpy()
    colour = out.rgb.gather(0, front[None, ..., None].expand(1, -1, -1, 3))[0].numpy()
    colour = colour / np.maximum(alpha[..., None], 1e-6)
    weight = 0.6 * alpha[..., None]
    return np.clip(image * (1 - weight) + colour * weight, 0, 1)


def posed_meshes(cars: list[dict], decoder, prefix: str = "car") -> list:
    """Textured trimesh meshes of fitted cars (``frames/<id>.json`` records with ``finite``
    true), each at its fitted size and pose in the camera (label) frame, turned to glTF's y up
    (``prior.export``), named ``<prefix><k>`` after the car's position in ``cars``."""
    from prior.export import textured_trimesh

    from .parameters import normalise_extent, place_mesh

    chosen = [(k, c) for k, c in enumerate(cars) if c.get("finite", True)]
    if not chosen:
        return []
    as_tensor = lambda key: torch.tensor([c[key] for _, c in chosen], dtype=torch.float32)
    with torch.no_grad():
        decoded = decoder(torch.tensor([c["variables"]["shape"] for _, c in chosen], dtype=torch.float32),
                          torch.tensor([c["variables"]["texture"] for _, c in chosen], dtype=torch.float32))
        verts = place_mesh(normalise_extent(decoded.verts), as_tensor("location"), as_tensor("dimensions"), as_tensor("rotation_y"))
    return [textured_trimesh(verts[i], decoder.faces, decoder.face_uvs, decoder.face_tiles, decoded.textures[i], name=f"{prefix}{k}")
            for i, (k, _) in enumerate(chosen)]


def write_visuals(folder: Path, inputs, fit, decoder, config, kitti_root: Path | None = None) -> list[Path]:
    import cv2
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from data_tools.kitti import box_corners, read_labels
    from prior.export import export_scene

    folder.mkdir(parents=True, exist_ok=True)
    written = []
    picture = (overlay(inputs, fit, decoder) * 255).round().astype(np.uint8)
    for label in (fit.labels.bbox if len(fit.labels) else []):
        x1, y1, x2, y2 = (int(round(v)) for v in label)
        cv2.rectangle(picture, (x1, y1), (x2, y2), (255, 60, 60), 1)
    path = folder / f"{fit.frame_id}.png"
    cv2.imwrite(str(path), picture[..., ::-1])
    written.append(path)

    fig, ax = plt.subplots(figsize=(5, 7))
    depth = inputs.depth
    rows, cols = np.nonzero(depth > 0)
    if rows.size:
        pick = np.random.default_rng(0).choice(rows.size, size=min(rows.size, 20000), replace=False)
        z = depth[rows[pick], cols[pick]]
        K = inputs.calib.P2[:, :3]
        x = (cols[pick] - K[0, 2]) * z / K[0, 0]
        ax.scatter(x, z, s=0.2, c="0.6", linewidths=0)

    def draw(labels, colour, name):
        if not len(labels):
            return
        corners = box_corners(labels.dimensions, labels.location, labels.rotation_y)[:, :4]
        for k, box in enumerate(corners):
            ring = np.vstack([box, box[:1]])
            ax.plot(ring[:, 0], ring[:, 2], color=colour, lw=1.2, label=name if k == 0 else None)

    label_path = Path(kitti_root) / "label_2" / f"{fit.frame_id}.txt" if kitti_root else None
    if label_path is not None and label_path.is_file():
        truth = read_labels(label_path, lenient=True)
        draw(truth.select(truth.type == "Car"), "green", "ground truth")
    draw(fit.labels, "red", "fitted")
    ax.set_xlim(-25, 25)
    ax.set_ylim(0, 70)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m, right)")
    ax.set_ylabel("z (m, forward)")
    ax.set_title(f"frame {fit.frame_id}: bird's-eye view")
    ax.legend(loc="upper right", fontsize=8)
    fig.tight_layout()
    path = folder / f"{fit.frame_id}_bev.png"
    fig.savefig(path, dpi=90)
    plt.close(fig)
    written.append(path)

    written.append(export_scene(posed_meshes(fit.cars, decoder, prefix=f"{fit.frame_id}_car"), folder / f"{fit.frame_id}.glb"))
    return written
