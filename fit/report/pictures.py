"""Pictures of a fitted frame: renders over the image, a bird's-eye view, the cars as GLB.

``write_visuals`` writes ``<id>.png`` (the image with each fitted car's render blended over
it and its projected 3D box, front face crossed, ground truth beside it, a legend),
``<id>_bev.png`` (the frame from above, every box with an arrow to its front) and ``<id>.glb``
(every fitted car, metric-sized and posed, in one scene: ``posed_meshes``).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch


def overlay(inputs, fit, decoder) -> np.ndarray:
    """(H, W, 3) float image with the fitted cars rendered over it at 60 % opacity."""
    from prior import render_mesh

    from fit.parameters import normalise_extent, place_mesh, translation_shift

    image = inputs.image.copy()
    if not fit.cars:
        return image
    finite = [c for c in fit.cars if c.finite]
    if not finite:
        return image
    P = torch.tensor(inputs.calib.P2, dtype=torch.float32)
    shift = translation_shift(P)
    shape = torch.tensor([c.variables["shape"] for c in finite], dtype=torch.float32)
    texture = torch.tensor([c.variables["texture"] for c in finite], dtype=torch.float32)
    with torch.no_grad():
        decoded = decoder(shape, texture)
        verts = place_mesh(
            normalise_extent(decoded.verts),
            torch.tensor([c.location for c in finite], dtype=torch.float32),
            torch.tensor([c.dimensions for c in finite], dtype=torch.float32),
            torch.tensor([c.rotation_y for c in finite], dtype=torch.float32),
        )
        height, width = image.shape[:2]
        out = render_mesh(
            verts + shift,
            decoder.faces,
            P[:, :3].expand(len(finite), 3, 3).contiguous(),
            (height, width),
            textures=decoded.textures,
            face_uvs=decoder.face_uvs,
            face_tiles=decoder.face_tiles,
        )
    depth = torch.where(out.depth > 0, out.depth, torch.inf)
    front = depth.argmin(dim=0)
    alpha = out.alpha.gather(0, front[None])[0].numpy()
    colour = out.rgb.gather(0, front[None, ..., None].expand(1, -1, -1, 3))[0].numpy()
    colour = colour / np.maximum(alpha[..., None], 1e-6)
    # Confident cars at 60 % opacity, the rest faint: a low score must not look like a car.
    opacity = torch.tensor([0.6 if c.score_3d >= FAINT_BELOW else 0.2 for c in finite])[front].numpy()
    weight = opacity[..., None] * alpha[..., None]
    return np.clip(image * (1 - weight) + colour * weight, 0, 1)


def posed_meshes(cars: list, decoder, prefix: str = "car") -> list:
    """Textured trimesh meshes of fitted cars (``frames/<id>.json`` records with ``finite``
    true), each at its fitted size and pose in the camera (label) frame, turned to glTF's y up
    (``prior.export``), named ``<prefix><k>`` after the car's position in ``cars``."""
    from prior.export import textured_trimesh

    from fit.parameters import normalise_extent, place_mesh

    chosen = [(k, c) for k, c in enumerate(cars) if c.finite]
    if not chosen:
        return []
    as_tensor = lambda key: torch.tensor([getattr(c, key) for _, c in chosen], dtype=torch.float32)
    with torch.no_grad():
        decoded = decoder(
            torch.tensor([c.variables["shape"] for _, c in chosen], dtype=torch.float32),
            torch.tensor([c.variables["texture"] for _, c in chosen], dtype=torch.float32),
        )
        verts = place_mesh(
            normalise_extent(decoded.verts), as_tensor("location"), as_tensor("dimensions"), as_tensor("rotation_y")
        )
    return [
        textured_trimesh(
            verts[i], decoder.faces, decoder.face_uvs, decoder.face_tiles, decoded.textures[i], name=f"{prefix}{k}"
        )
        for i, (k, _) in enumerate(chosen)
    ]


# Box edges in ``data_tools.kitti.box_corners`` order: bottom ring, top ring, pillars. Corners
# 0, 1, 4, 5 lie on the car's front face (its local +x), which gets a cross.
EDGES = ((0, 1), (1, 2), (2, 3), (3, 0), (4, 5), (5, 6), (6, 7), (7, 4), (0, 4), (1, 5), (2, 6), (3, 7))
FRONT = ((0, 5), (1, 4))
FIT_COLOUR = (255, 60, 60)
FAINT_COLOUR = (255, 175, 175)
TRUTH_COLOUR = (60, 220, 60)
# Fitted cars scored under this are drawn faint, thin and with their score: most are a
# detector's false positives (a score is a confidence, not a verdict; fit-kitti --min-score drops them).
FAINT_BELOW = 0.5


def draw_box_wireframes(
    picture: np.ndarray, labels, P2: np.ndarray, colour: tuple, thickness: int = 1, scores: bool = False
) -> None:
    """Draw each label's 3D box projected through ``P2 (3, 4)`` into ``picture (H, W, 3) uint8 RGB``
    (in place), its front face crossed, and with ``scores`` its score above it; boxes with a
    corner behind the camera are skipped."""
    import cv2

    from data_tools.kitti import box_corners

    if not len(labels):
        return
    from prior.render.camera import perspective

    corners = box_corners(labels.dimensions, labels.location, labels.rotation_y)  # (N, 8, 3)
    pixels = perspective(torch.from_numpy(corners), torch.from_numpy(np.asarray(P2, dtype=np.float64))).numpy()
    depth = corners[..., 2] + P2[2, 3]  # the divisor of each corner's projection
    for k, (box_pixels, box_depth) in enumerate(zip(pixels, depth)):
        if (box_depth < 0.1).any():
            continue
        uv = np.round(box_pixels).astype(int)
        for a, b in EDGES:
            cv2.line(picture, tuple(uv[a]), tuple(uv[b]), colour, thickness, cv2.LINE_AA)
        for a, b in FRONT:
            cv2.line(picture, tuple(uv[a]), tuple(uv[b]), colour, thickness, cv2.LINE_AA)
        if scores:
            corner = (int(uv[:, 0].min()), int(uv[:, 1].min()) - 3)
            text = f"{labels.score[k]:.2f}"
            cv2.putText(picture, text, corner, cv2.FONT_HERSHEY_SIMPLEX, 0.4, colour, 1, cv2.LINE_AA)


def draw_legend(picture: np.ndarray, entries: list[tuple[str, tuple]]) -> None:
    """A boxed legend in the top-left corner: one (text, RGB colour) a line."""
    import cv2

    height = 16 * len(entries) + 8
    width = 8 + max(cv2.getTextSize(text, cv2.FONT_HERSHEY_SIMPLEX, 0.42, 1)[0][0] for text, _ in entries) + 24
    region = picture[4 : 4 + height, 4 : 4 + width]
    region[:] = (0.35 * region + 0.65 * 255).astype(np.uint8)
    for k, (text, colour) in enumerate(entries):
        y = 4 + 16 * (k + 1)
        cv2.line(picture, (10, y - 4), (24, y - 4), colour, 2)
        cv2.putText(picture, text, (30, y), cv2.FONT_HERSHEY_SIMPLEX, 0.42, (20, 20, 20), 1, cv2.LINE_AA)


def overlay_picture(inputs, fit, decoder, truth=None) -> np.ndarray:
    """(H, W, 3) uint8 RGB: the fitted renders over the image, each fitted car's 3D box (red, front
    face crossed), the ground-truth boxes when given (green; DontCare regions shaded), a legend."""

    picture = (overlay(inputs, fit, decoder) * 255).round().astype(np.uint8)
    legend = [
        ("fitted car: render and 3D box, X marks the front", FIT_COLOUR),
        (f"fitted, scored under {FAINT_BELOW} (score on the box)", FAINT_COLOUR),
    ]
    if truth is not None and len(truth):
        for box in truth.bbox[truth.type == "DontCare"]:
            x1, y1, x2, y2 = (int(round(v)) for v in box)
            region = picture[max(y1, 0) : y2, max(x1, 0) : x2]
            region[:] = (0.6 * region + 0.4 * 128).astype(np.uint8)
        draw_box_wireframes(picture, truth.select(truth.type != "DontCare"), inputs.calib.P2, TRUTH_COLOUR)
        legend.append(("ground truth 3D box (grey: DontCare region)", TRUTH_COLOUR))
    confident = fit.labels.score >= FAINT_BELOW
    draw_box_wireframes(picture, fit.labels.select(~confident), inputs.calib.P2, FAINT_COLOUR, 1, scores=True)
    draw_box_wireframes(picture, fit.labels.select(confident), inputs.calib.P2, FIT_COLOUR, 2, scores=True)
    draw_legend(picture, legend)
    return picture


def _bev(ax, labels, colour, style, name, shaded=False):
    """Boxes of ``labels`` on the ground plane (x right, z forward) with a heading arrow each."""
    from data_tools.kitti import box_corners

    corners = box_corners(labels.dimensions, labels.location, labels.rotation_y)[:, :4]
    for k, box in enumerate(corners):
        ring = np.vstack([box, box[:1]])
        ax.plot(ring[:, 0], ring[:, 2], color=colour, lw=1.2, ls=style, label=name if k == 0 else None)
        centre, front = box.mean(axis=0), box[:2].mean(axis=0)
        ax.annotate(
            "",
            xy=(front[0], front[2]),
            xytext=(centre[0], centre[2]),
            arrowprops={"arrowstyle": "->", "color": colour, "lw": 1.0, "ls": style},
        )


def bev_figure(inputs, fit, truth=None):
    """A matplotlib figure of the frame from above: depth-map points grey, fitted boxes red,
    ground truth green (Car solid, Van / Truck dashed, other classes dotted, DontCare regions
    shaded as the wedge of rays through their 2D box); an arrow from each box's centre to its front."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5, 7))
    depth = inputs.depth
    rows, cols = np.nonzero(depth > 0)
    K = inputs.calib.P2[:, :3]
    if rows.size:
        pick = np.random.default_rng(0).choice(rows.size, size=min(rows.size, 20000), replace=False)
        z = depth[rows[pick], cols[pick]]
        x = (cols[pick] - K[0, 2]) * z / K[0, 0]
        ax.scatter(x, z, s=0.2, c="0.6", linewidths=0, label="depth map")
    if truth is not None and len(truth):
        for k, box in enumerate(truth.bbox[truth.type == "DontCare"]):
            rays = (box[[0, 2]] - K[0, 2]) / K[0, 0]
            ax.fill(
                [0, 80 * rays[0], 80 * rays[1]],
                [0, 80, 80],
                color="0.5",
                alpha=0.15,
                lw=0,
                label="DontCare" if k == 0 else None,
            )
        for kinds, style, name in (
            (("Car",), "-", "truth: Car"),
            (("Van", "Truck"), "--", "truth: Van / Truck"),
            (("Pedestrian", "Person_sitting", "Cyclist", "Tram", "Misc"), ":", "truth: other"),
        ):
            chosen = truth.select(np.isin(truth.type, kinds))
            if len(chosen):
                _bev(ax, chosen, "green", style, name)
    if len(fit.labels):
        _bev(ax, fit.labels, "red", "-", "fitted")
    ax.set_xlim(-25, 25)
    ax.set_ylim(0, 70)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m, right)")
    ax.set_ylabel("z (m, forward)")
    ax.set_title(f"frame {fit.frame_id}: bird's-eye view (arrows point to the front)", fontsize=9)
    ax.legend(loc="upper right", fontsize=7)
    fig.tight_layout()
    return fig


def read_truth(kitti_root: Path | None, frame_id: str):
    """The frame's ``label_2`` labels when ``kitti_root`` has them, else None."""
    from data_tools.kitti import read_labels

    path = Path(kitti_root) / "label_2" / f"{frame_id}.txt" if kitti_root else None
    return read_labels(path, lenient=True) if path is not None and path.is_file() else None


def write_visuals(folder: Path, inputs, fit, decoder, config, kitti_root: Path | None = None) -> list[Path]:
    """``<id>.png`` (``overlay_picture``), ``<id>_bev.png`` (``bev_figure``) and ``<id>.glb``
    (``posed_meshes``) into ``folder``; ground truth from ``kitti_root/label_2`` when present."""
    import cv2
    import matplotlib.pyplot as plt

    from prior.export import export_scene

    folder.mkdir(parents=True, exist_ok=True)
    truth = read_truth(kitti_root, fit.frame_id)
    path = folder / f"{fit.frame_id}.png"
    cv2.imwrite(str(path), overlay_picture(inputs, fit, decoder, truth)[..., ::-1])
    written = [path]
    fig = bev_figure(inputs, fit, truth)
    path = folder / f"{fit.frame_id}_bev.png"
    fig.savefig(path, dpi=90)
    plt.close(fig)
    written.append(path)
    written.append(
        export_scene(posed_meshes(fit.cars, decoder, prefix=f"{fit.frame_id}_car"), folder / f"{fit.frame_id}.glb")
    )
    return written
