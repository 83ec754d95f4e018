"""Frames made from the decoder's own cars with our renderer: exact masks, depth and labels."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from data_tools.kitti import Calibration, Labels, format_calibration, format_labels
from fit.evidence.inputs import Detections, FrameInputs
from fit.parameters import alpha_to_ry, normalise_extent, place_mesh, translation_shift
from prior.render.camera import perspective
from prior import render_mesh

HEIGHT, WIDTH = 160, 480
P2 = np.array([[360.0, 0, 240, 22.0], [0, 360.0, 80, 0.1], [0, 0, 1, 0.002]])


def calibration() -> Calibration:
    eye = np.hstack([np.eye(3), np.zeros((3, 1))])
    return Calibration(P0=P2, P1=P2, P2=P2, P3=P2, R0_rect=np.eye(3), Tr_velo_to_cam=eye)


def decoder_car(decoder, seed: int, **box) -> dict:
    """A ``make_frame`` car: ``box`` (location, dims, alpha) with shape and texture latents
    drawn from ``seed``."""
    generator = torch.Generator().manual_seed(seed)
    dim = decoder.config.latent_size
    latents = {"shape": torch.randn(dim, generator=generator), "texture": torch.randn(dim, generator=generator)}
    return {**box, **latents}


def make_frame(
    decoder, cars: list[dict], frame_id: str = "000007", seed: int = 0, road: float | None = None
) -> tuple[FrameInputs, Labels]:
    """cars: dicts with location (3,), dims (h, w, l), alpha, shape (D,), texture (D,). ``road``:
    the camera's height above a level road that the depth map shows under the horizon (None: a
    wall 30 m away behind the cars)."""
    generator = torch.Generator().manual_seed(seed)
    P = torch.tensor(P2, dtype=torch.float32)
    shift = translation_shift(P)
    location = torch.tensor([c["location"] for c in cars], dtype=torch.float32)
    dims = torch.tensor([c["dims"] for c in cars], dtype=torch.float32)
    alpha = torch.tensor([c["alpha"] for c in cars], dtype=torch.float32)
    ry = alpha_to_ry(alpha, location)
    with torch.no_grad():
        decoded = decoder(
            torch.stack([torch.as_tensor(c["shape"], dtype=torch.float32) for c in cars]),
            torch.stack([torch.as_tensor(c["texture"], dtype=torch.float32) for c in cars]),
        )
        verts = place_mesh(normalise_extent(decoded.verts), location, dims, ry)
        out = render_mesh(
            verts + shift,
            decoder.faces,
            P[:, :3].expand(len(cars), 3, 3).contiguous(),
            (HEIGHT, WIDTH),
            textures=decoded.textures,
            face_uvs=decoder.face_uvs,
            face_tiles=decoder.face_tiles,
        )
    depth = out.depth.numpy()
    depth_any = np.where(depth > 0, depth, np.inf)
    nearest = depth_any.argmin(axis=0)
    covered = np.isfinite(depth_any.min(axis=0))
    masks = np.stack([(nearest == i) & covered for i in range(len(cars))])
    background = 0.35 + 0.1 * torch.rand(HEIGHT, WIDTH, 3, generator=generator).numpy()
    image = background.copy()
    for i in range(len(cars)):
        image[masks[i]] = out.rgb[i].numpy()[masks[i]] / np.maximum(out.alpha[i].numpy()[masks[i]][:, None], 1e-6)
    background = np.full((HEIGHT, WIDTH), 30.0)
    if road is not None:
        from fit.evidence.road import road_depth

        level = road_depth(P2, (HEIGHT, WIDTH), road)
        background = np.where(level > 0, np.minimum(level, 60.0), 60.0)
    frame_depth = np.where(covered, depth_any.min(axis=0), background).astype(np.float32)
    boxes = []
    for i in range(len(cars)):
        rows, cols = np.nonzero(masks[i])
        boxes.append([cols.min() - 0.5, rows.min() - 0.5, cols.max() + 0.5, rows.max() + 0.5])
    boxes = np.asarray(boxes)
    projected = perspective(verts, P)
    labels = Labels(
        type=np.array(["Car"] * len(cars), dtype=object),
        truncated=np.zeros(len(cars)),
        occluded=np.zeros(len(cars), dtype=np.int64),
        alpha=alpha.double().numpy(),
        bbox=torch.cat([projected.amin(1), projected.amax(1)], 1).double().numpy(),
        dimensions=dims.double().numpy(),
        location=location.double().numpy(),
        rotation_y=ry.double().numpy(),
        score=np.full(len(cars), np.nan),
    )
    detections = Detections(masks, boxes, np.full(len(cars), 0.9))
    return FrameInputs(
        frame_id, np.clip(image, 0, 1).astype(np.float32), calibration(), detections, frame_depth
    ), labels


def write_frame(root: Path, inputs: FrameInputs, labels: Labels) -> None:
    """KITTI layout under root: image_2, calib, label_2, detections/<id>.npz, depth/<id>.npy."""
    import cv2

    for sub in ("image_2", "calib", "label_2", "detections", "depth"):
        (root / sub).mkdir(parents=True, exist_ok=True)
    fid = inputs.frame_id
    cv2.imwrite(str(root / "image_2" / f"{fid}.png"), (inputs.image[..., ::-1] * 255).round().astype(np.uint8))
    (root / "calib" / f"{fid}.txt").write_text(format_calibration(inputs.calib))
    (root / "label_2" / f"{fid}.txt").write_text(format_labels(labels))
    np.savez(
        root / "detections" / f"{fid}.npz",
        masks=inputs.detections.masks,
        boxes=inputs.detections.boxes,
        scores=inputs.detections.scores,
    )
    np.save(root / "depth" / f"{fid}.npy", inputs.depth)


def two_cars(decoder, seed: int = 0) -> list[dict]:
    generator = torch.Generator().manual_seed(seed)
    dim = decoder.config.latent_size
    return [
        {
            "location": [-2.5, 1.6, 12.0],
            "dims": [1.5, 1.65, 4.0],
            "alpha": 0.6,
            "shape": torch.randn(dim, generator=generator),
            "texture": torch.randn(dim, generator=generator),
        },
        {
            "location": [3.0, 1.6, 17.0],
            "dims": [1.45, 1.6, 3.7],
            "alpha": -2.2,
            "shape": torch.randn(dim, generator=generator),
            "texture": torch.randn(dim, generator=generator),
        },
    ]


def write_frames(folder: Path, decoder, count: int, cars_in=lambda k: 2) -> list[str]:
    """Frames 000000 .. of ``decoder``'s own cars (``cars_in(k)`` of ``two_cars`` in frame k) in
    KITTI layout under ``folder`` (``write_frame``); returns the frame ids."""
    ids = []
    for k in range(count):
        inputs, labels = make_frame(decoder, two_cars(decoder, seed=k)[: cars_in(k)], frame_id=f"{k:06d}", seed=k)
        write_frame(folder, inputs, labels)
        ids.append(inputs.frame_id)
    return ids
