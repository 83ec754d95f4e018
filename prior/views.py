"""Reader of ``render-views`` output (the prior's training data), resized for training.

``render-views`` writes ``DIR/index.json`` (``format_version`` 1) and one ``<model_id>.npz``
per model (see ``data_tools/render_views_cli.py`` for the arrays). ``load_views`` reads the
listed models of one or more such folders into memory at the training size:

- rgb: (M, N, S, S, 3) float32 in [0, 1] over a black background (area-resampled);
- alpha: (M, N, S, S) float32 in [0, 1] (area-resampled coverage);
- K: (M, N, 3, 3) float32 intrinsics of the resized images (pixel centres at integers);
- world_to_camera: (M, N, 4, 4) float32 from the canonical object frame scaled by ``scale``;
- scale: (M,) float32 metres per canonical unit; model_ids: M strings.

Depth is not read: the prior is trained from silhouettes and colour.
"""

from __future__ import annotations

import hashlib
import json
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np
import torch

VIEWS_FORMAT_VERSION = 1


class ViewsError(ValueError):
    """Training data that cannot be used; the message names the folder or file."""


@dataclass(frozen=True)
class ViewSet:
    """Views of M models with N views each at S x S pixels (see the module docstring)."""

    model_ids: tuple[str, ...]
    rgb: torch.Tensor
    alpha: torch.Tensor
    K: torch.Tensor
    world_to_camera: torch.Tensor
    scale: torch.Tensor

    @property
    def num_models(self) -> int:
        return len(self.model_ids)

    @property
    def num_views(self) -> int:
        return int(self.rgb.shape[1])

    @property
    def image_size(self) -> int:
        return int(self.rgb.shape[2])

    def subset(self, indices: Sequence[int]) -> "ViewSet":
        index = torch.as_tensor(list(indices), dtype=torch.long)
        return ViewSet(
            tuple(self.model_ids[i] for i in index.tolist()),
            self.rgb[index],
            self.alpha[index],
            self.K[index],
            self.world_to_camera[index],
            self.scale[index],
        )


def list_view_files(folders: Sequence[str | Path]) -> list[Path]:
    """The model files of ``render-views`` folders, checked: ``ViewsError`` naming the folder."""
    files: list[Path] = []
    for folder in map(Path, folders):
        if not folder.is_dir():
            raise ViewsError(f"--data {folder}: no such folder")
        index_path = folder / "index.json"
        if not index_path.is_file():
            raise ViewsError(f"--data {folder}: no index.json (not a render-views output folder)")
        try:
            index = json.loads(index_path.read_text())
        except (UnicodeDecodeError, json.JSONDecodeError) as error:
            raise ViewsError(f"--data {folder}: index.json is not valid JSON ({error})") from None
        version = index.get("format_version") if isinstance(index, dict) else None
        if version != VIEWS_FORMAT_VERSION:
            raise ViewsError(
                f"--data {folder}: render-views format version {version!r}, expected {VIEWS_FORMAT_VERSION}"
            )
        found = [folder / f"{m}.npz" for m in index.get("models", []) if (folder / f"{m}.npz").is_file()]
        if not found:
            raise ViewsError(f"--data {folder}: holds no rendered models")
        files += found
    names = [f.stem for f in files]
    if len(set(names)) != len(names):
        duplicate = next(n for n in names if names.count(n) > 1)
        raise ViewsError(f"model {duplicate} appears in more than one --data folder")
    return files


def split_models(model_ids: Sequence[str], held_out_fraction: float, seed: int) -> tuple[list[str], list[str]]:
    """(train, held_out): a model is held out when a hash of (seed, id) falls below the fraction.

    The rule looks at each id alone, so adding models never moves an existing one across.
    """
    if not 0 <= held_out_fraction < 1:
        raise ValueError(f"held_out_fraction must be in [0, 1), got {held_out_fraction}")
    train, held_out = [], []
    for model_id in model_ids:
        digest = hashlib.sha256(f"{seed}:{model_id}".encode()).digest()
        (held_out if int.from_bytes(digest[:8], "little") / 2**64 < held_out_fraction else train).append(model_id)
    return train, held_out


def _resize(images: np.ndarray, size: int) -> np.ndarray:
    """(N, S, S[, C]) float32 -> (N, size, size[, C]) by area averaging."""
    import cv2

    if images.shape[1] == size:
        return images
    return np.stack([cv2.resize(image, (size, size), interpolation=cv2.INTER_AREA) for image in images])


def resize_intrinsics(K: np.ndarray, old_size: int, new_size: int) -> np.ndarray:
    """Intrinsics after resizing a square image; pixel centres stay at integers."""
    ratio = new_size / old_size
    out = K.astype(np.float64).copy()
    out[..., 0, :] *= ratio
    out[..., 1, :] *= ratio
    out[..., 0, 2] = (K[..., 0, 2] + 0.5) * ratio - 0.5
    out[..., 1, 2] = (K[..., 1, 2] + 0.5) * ratio - 0.5
    return out.astype(np.float32)


def load_views(files: Sequence[Path], size: int, progress: bool = False) -> ViewSet:
    """Read model files into memory at ``size`` x ``size`` (see the module docstring)."""
    from tqdm import tqdm

    rgb, alpha, K, w2c, scale, ids = [], [], [], [], [], []
    num_views = None
    for path in tqdm(files, desc="loading views", unit="model", disable=not progress):
        try:
            with np.load(path) as data:
                model_rgb = data["rgb"].astype(np.float32) / 255.0
                model_alpha = data["alpha"].astype(np.float32) / 255.0
                model_K, model_w2c, model_scale = data["K"], data["world_to_camera"], float(data["scale"])
        except (OSError, KeyError, ValueError, EOFError, zipfile.BadZipFile) as error:
            raise ViewsError(f"{path}: not a readable render-views file ({type(error).__name__}: {error})") from None
        if num_views is None:
            num_views = model_rgb.shape[0]
        if model_rgb.shape[0] != num_views or model_rgb.shape[1] != model_rgb.shape[2]:
            raise ViewsError(
                f"{path}: {model_rgb.shape[0]} views of {model_rgb.shape[1:3]}, expected {num_views} square views "
                "like the others"
            )
        old = model_rgb.shape[1]
        rgb.append(_resize(model_rgb, size))
        alpha.append(_resize(model_alpha, size))
        K.append(resize_intrinsics(model_K, old, size))
        w2c.append(model_w2c.astype(np.float32))
        scale.append(model_scale)
        ids.append(path.stem)
    if not ids:
        raise ViewsError("no model files to load")
    return ViewSet(
        tuple(ids),
        torch.from_numpy(np.stack(rgb)),
        torch.from_numpy(np.stack(alpha)),
        torch.from_numpy(np.stack(K)),
        torch.from_numpy(np.stack(w2c)),
        torch.tensor(scale, dtype=torch.float32),
    )
