"""Write procedural cars in ShapeNetCore v2 layout, and a contact sheet of them."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import trimesh
from PIL import Image

from .command_line import atomic_write_bytes, atomic_write_text
from .procedural_car import CAR_TYPES, random_car
from .shapenet import CAR_SYNSET


def car_id(seed: int, index: int) -> str:
    return f"monodr{seed:04d}x{index:05d}"


def write_car(out: Path, seed: int, index: int) -> Path:
    """Generate car ``index`` of ``seed`` and write ``out/<synset>/<id>/models/...``.

    The OBJ is normalised like ShapeNet v2 (box centred, unit diagonal, up +Y, front -Z);
    ``model_normalized.json`` has ShapeNet's min / max / centroid plus the metric size
    (``metric_dimensions_hwl``) and the car type. Deterministic in (seed, index).
    """
    params, mesh = random_car(seed * 1_000_003 + index)
    low, high = mesh.bounds
    size = high - low
    centre = (low + high) / 2
    diagonal = float(np.linalg.norm(size))
    mesh.apply_translation(-centre)
    mesh.apply_scale(1.0 / diagonal)
    folder = out / CAR_SYNSET / car_id(seed, index) / "models"
    folder.mkdir(parents=True, exist_ok=True)
    # trimesh writes the texture with PIL's default (slow) PNG compression: export with a 1 x 1
    # stand-in and write the real texture with OpenCV's fast setting under the name the MTL
    # gives it.
    texture = np.asarray(mesh.visual.material.image.convert("RGB"))
    mesh.visual.material.image = Image.new("RGB", (1, 1))
    text, files = trimesh.exchange.obj.export_obj(
        mesh, include_texture=True, mtl_name="model_normalized.mtl", return_texture=True
    )
    for name, data in files.items():
        if name.lower().endswith(".png"):
            _, encoded = cv2.imencode(".png", texture[..., ::-1], [cv2.IMWRITE_PNG_COMPRESSION, 1])
            data = encoded.tobytes()
        atomic_write_bytes(folder / name, data)
    info = {
        "id": car_id(seed, index),
        "min": mesh.bounds[0].tolist(),
        "max": mesh.bounds[1].tolist(),
        "centroid": mesh.vertices.mean(0).tolist(),
        "metric_dimensions_hwl": [float(size[1]), float(size[0]), float(size[2])],  # v2: Y up, X across, Z along
        "type": params.car_type,
        "seed": seed,
        "index": index,
    }
    atomic_write_text(folder / "model_normalized.json", json.dumps(info, indent=1))
    atomic_write_text(folder / "model_normalized.obj", text)  # last: its presence means complete
    return folder.parent


def sheet_order(model_dirs: list[Path]) -> list[Path]:
    """``model_dirs`` with the first car of each body type (in ``CAR_TYPES`` order) in front,
    so that a contact sheet of the first few shows every type; the rest keep their order."""
    first: dict = {}
    for folder in model_dirs:
        info_path = Path(folder) / "models" / "model_normalized.json"
        try:
            kind = json.loads(info_path.read_text()).get("type")
        except (OSError, ValueError):
            continue
        first.setdefault(kind, folder)
    leading = [first[kind] for kind in CAR_TYPES if kind in first]
    return leading + [folder for folder in model_dirs if folder not in leading]


def contact_sheet(
    model_dirs: list[Path], path: Path, size: int = 160, columns: int = 8, skipped: list | None = None
) -> Path:
    """One three-quarter view of each model in a labelled grid PNG. A model that cannot be
    read gets a grey tile labelled "unreadable" and its reason goes to ``skipped``."""
    import cv2

    from .offscreen import OffscreenRenderer
    from .shapenet import load_model
    from .views import ViewSettings, render_views

    settings = ViewSettings(
        size=size,
        azimuth=(140.0, 140.0),
        elevation=(18.0, 18.0),
        distance=(7.0, 7.0),
        light_intensity=(6.0, 6.0),
        ambient=(0.9, 0.9),
    )
    tiles = []
    with OffscreenRenderer((size, size)) as renderer:
        for folder in model_dirs:
            try:
                model = load_model(folder)
                view = render_views(model, settings, 1, np.random.default_rng(0), renderer)
                tile = np.where(view["alpha"][0][..., None] > 0, view["rgb"][0], 255).astype(np.uint8)
                info_path = Path(folder) / "models" / "model_normalized.json"
                label = json.loads(info_path.read_text()).get("type", "") if info_path.is_file() else model.model_id
            except Exception as error:  # one broken model must not cost the whole sheet
                if skipped is not None:
                    skipped.append(
                        (
                            Path(folder).name,
                            f"{type(error).__name__}: {str(error).splitlines()[0] if str(error) else ''}",
                        )
                    )
                tile, label = np.full((size, size, 3), 200, np.uint8), "unreadable"
            cv2.putText(tile, label, (4, 14), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (40, 40, 40), 1, cv2.LINE_AA)
            tiles.append(tile)
    rows = -(-len(tiles) // columns)
    sheet = np.full((rows * size, min(columns, len(tiles)) * size, 3), 255, np.uint8)
    for i, tile in enumerate(tiles):
        r, c = divmod(i, columns)
        sheet[r * size : (r + 1) * size, c * size : (c + 1) * size] = tile
    cv2.imwrite(str(path), sheet[..., ::-1])
    return path
