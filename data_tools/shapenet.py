"""Read car models (ShapeNetCore v1 / v2 layouts, Gazebo models) into one canonical frame.

Canonical object frame (used by everything downstream):

- x forward (the car's nose), y down, z to the car's left: exactly the KITTI camera axes of a
  car with ``ry = 0`` seen from its right side; right-handed.
- Origin at the centre of the axis-aligned bounding box.
- Unit-box scale: the longest side of the bounding box is 1. The metric size, where the files
  tell it, is kept in ``CarModel.metric_dimensions`` (h, w, l metres).

Source frames:

- ShapeNetCore v2 (``<synset>/<id>/models/model_normalized.obj``): up +Y, front -Z, left -X
  (Y-Z is the symmetry plane). canonical = (-Z, -Y, -X).
- ShapeNetCore v1 (``<synset>/<id>/model.obj``): up +Y, front +X, left -Z (v2 = v1 turned
  90 degrees about Y: (x, y, z)_v2 = (z, y, -x)_v1). canonical = (X, -Y, -Z). Some v1
  conversions are mirrored left-right; that cannot be told from the file and is not undone.
- Gazebo models (``model.sdf`` next to ``meshes/``): the SDF's ``<scale>`` (often inches),
  a COLLADA file's own ``<unit>`` and the ``<pose>`` yaw place the mesh in a z-up world
  (ROS REP 103: x forward, y left); the longest horizontal side is taken as the length (not
  every model faces +x after its pose); canonical = (x, -z, y). Sizes are metric.

A broken model (missing mesh file, no faces, a texture that exists but does not decode,
non-finite vertices) raises ``ModelError`` naming the model; ``iter_models`` reports it and
goes on. A texture that a material names but that is absent is tolerated: that material
shows its flat colour (Gazebo models often point at other models' wheel textures).
"""

from __future__ import annotations

import io
import json
import math
import re
import warnings
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator, Sequence

import numpy as np
import trimesh

CAR_SYNSET = "02958343"

_V2_TO_CANONICAL = np.array([[0.0, 0.0, -1.0], [0.0, -1.0, 0.0], [-1.0, 0.0, 0.0]])
_V1_TO_CANONICAL = np.diag([1.0, -1.0, -1.0])
_GAZEBO_TO_CANONICAL = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])


class ModelError(ValueError):
    """A model that cannot be used; the message starts with its id."""


@dataclass(frozen=True)
class CarModel:
    """A model in the canonical frame.

    meshes: trimesh meshes with their own visuals (texture or colours), canonical frame,
        unit-box scale; render them together.
    metric_dimensions: (3,) h, w, l in metres, or None when the source has no metric scale.
    """

    model_id: str
    source: str  # "shapenet-v1", "shapenet-v2" or "gazebo"
    meshes: tuple
    metric_dimensions: np.ndarray | None

    @property
    def bounds(self) -> np.ndarray:
        return np.array([np.min([m.bounds[0] for m in self.meshes], 0), np.max([m.bounds[1] for m in self.meshes], 0)])


class _SearchResolver(trimesh.resolvers.Resolver):
    """Finds referenced files (textures) in a list of folders; ``model://NAME/rest`` is looked
    up as ``models_root/NAME/rest``, as Gazebo does."""

    def __init__(self, folders: Sequence[Path], models_root: Path | None = None):
        self.folders = [Path(f) for f in folders]
        self.models_root = models_root

    def get(self, name: str) -> bytes:
        name = name.strip()
        candidates = []
        if name.startswith("model://") and self.models_root is not None:
            candidates.append(self.models_root / name[len("model://") :])
        candidates += [folder / name for folder in self.folders] + [folder / Path(name).name for folder in self.folders]
        for candidate in candidates:
            if candidate.is_file():
                return candidate.read_bytes()
        raise FileNotFoundError(name)

    def write(self, name, data):  # pragma: no cover - reading only
        raise NotImplementedError

    def keys(self):  # pragma: no cover - not needed for reading
        return iter(())

    def namespaced(self, namespace):
        return _SearchResolver([folder / namespace for folder in self.folders] + self.folders, self.models_root)


def _check_textures(obj_path: Path, model_id: str, resolver: _SearchResolver) -> None:
    """Textures an OBJ's materials name must decode. One that is absent is tolerated (its
    material shows its flat colour, as trimesh does); one that exists but is corrupt is not."""
    from PIL import Image, UnidentifiedImageError

    text = obj_path.read_text(errors="ignore")
    for library in re.findall(r"^mtllib\s+(.+?)\s*$", text, flags=re.M):
        try:
            material_text = resolver.get(library).decode(errors="ignore")
        except FileNotFoundError:
            continue
        for image_name in re.findall(r"^\s*map_K[ad]\s+(?:-\S+\s+\S+\s+)*(.+?)\s*$", material_text, flags=re.M):
            try:
                data = resolver.get(image_name)
            except FileNotFoundError:
                continue
            try:
                Image.open(io.BytesIO(data)).load()
            except (UnidentifiedImageError, OSError, SyntaxError) as error:
                raise ModelError(f"{model_id}: unreadable texture {image_name} ({error})") from None


def _load_meshes(
    path: Path, model_id: str, search: Sequence[Path] = (), models_root: Path | None = None
) -> list[trimesh.Trimesh]:
    if not path.is_file():
        raise ModelError(f"{model_id}: missing mesh file {path}")
    resolver = _SearchResolver([path.parent, *search], models_root)
    if path.suffix.lower() == ".obj":
        _check_textures(path, model_id, resolver)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # trimesh is chatty about odd but usable materials
            loaded = trimesh.load(str(path), process=False, maintain_order=True, resolver=resolver)
    except Exception as error:  # trimesh raises many kinds for broken files
        raise ModelError(f"{model_id}: cannot read {path.name}: {error}") from None
    if isinstance(loaded, trimesh.Scene):
        meshes = [m for m in loaded.dump() if isinstance(m, trimesh.Trimesh)]
    else:
        meshes = [loaded] if isinstance(loaded, trimesh.Trimesh) else []
    meshes = [m for m in meshes if len(m.faces)]
    if not meshes:
        raise ModelError(f"{model_id}: {path.name} has no faces")
    for mesh in meshes:
        if not np.isfinite(mesh.vertices).all():
            raise ModelError(f"{model_id}: {path.name} has non-finite vertices")
        material = getattr(mesh.visual, "material", None)
        image = getattr(material, "image", None) if material is not None else None
        if image is not None:
            try:
                image.load()
            except Exception as error:
                raise ModelError(f"{model_id}: unreadable texture ({error})") from None
        uv = getattr(mesh.visual, "uv", None)
        if isinstance(mesh.visual, trimesh.visual.TextureVisuals) and (
            image is None or uv is None or len(uv) != len(mesh.vertices)
        ):
            # A textured material without usable UVs (or without its image): its flat colour.
            colour = getattr(material, "main_color", None)
            colour = np.array([160, 160, 160, 255], np.uint8) if colour is None else np.asarray(colour, np.uint8)
            mesh.visual = trimesh.visual.ColorVisuals(mesh, face_colors=np.tile(colour, (len(mesh.faces), 1)))
    return meshes


def _to_canonical(meshes: list[trimesh.Trimesh], rotation: np.ndarray) -> tuple[list[trimesh.Trimesh], float]:
    """Rotate into the canonical axes, centre the box, scale its longest side to 1."""
    transform = np.eye(4)
    transform[:3, :3] = rotation
    for mesh in meshes:
        mesh.apply_transform(transform)
    low = np.min([m.bounds[0] for m in meshes], 0)
    high = np.max([m.bounds[1] for m in meshes], 0)
    extent = float((high - low).max())
    if not extent > 0:
        raise ModelError("model is degenerate (zero extent)")
    for mesh in meshes:
        mesh.apply_translation(-(low + high) / 2)
        mesh.apply_scale(1.0 / extent)
    return meshes, extent


def _hwl(meshes: Sequence[trimesh.Trimesh], scale: float) -> np.ndarray:
    low = np.min([m.bounds[0] for m in meshes], 0)
    high = np.max([m.bounds[1] for m in meshes], 0)
    size = (high - low) * scale
    return np.array([size[1], size[2], size[0]])  # canonical y = height, z = width, x = length


def load_shapenet_model(model_dir: str | Path) -> CarModel:
    """One ShapeNet model folder (v1 or v2 layout, detected from its files)."""
    model_dir = Path(model_dir)
    model_id = model_dir.name
    v2 = model_dir / "models" / "model_normalized.obj"
    v1 = model_dir / "model.obj"
    if v2.is_file():
        meshes, extent = _to_canonical(_load_meshes(v2, model_id), _V2_TO_CANONICAL)
        metric = None
        sidecar = model_dir / "models" / "model_normalized.json"
        if sidecar.is_file():
            info = json.loads(sidecar.read_text())
            if "metric_dimensions_hwl" in info:
                metric = np.asarray(info["metric_dimensions_hwl"], dtype=np.float64)
        return CarModel(model_id, "shapenet-v2", tuple(meshes), metric)
    if v1.is_file():
        meshes, _ = _to_canonical(_load_meshes(v1, model_id), _V1_TO_CANONICAL)
        return CarModel(model_id, "shapenet-v1", tuple(meshes), None)
    raise ModelError(f"{model_id}: no models/model_normalized.obj (v2) or model.obj (v1) in {model_dir}")


def _sdf_visual(sdf: Path, model_id: str) -> tuple[Path, np.ndarray, float]:
    try:
        root = ET.parse(sdf).getroot()
    except (ET.ParseError, OSError) as error:
        raise ModelError(f"{model_id}: cannot read {sdf.name}: {error}") from None
    visual = root.find(".//visual")
    if visual is None:
        raise ModelError(f"{model_id}: {sdf.name} has no <visual>")
    uri = visual.findtext(".//mesh/uri")
    if not uri:
        raise ModelError(f"{model_id}: {sdf.name} has no mesh <uri>")
    scale = np.array([float(v) for v in (visual.findtext(".//mesh/scale") or "1 1 1").split()])
    pose = visual.findtext("pose") or "0 0 0 0 0 0"
    yaw = float(pose.split()[5])
    relative = re.sub(r"^model://[^/]+/", "", uri)
    return sdf.parent / relative, scale, yaw


def load_gazebo_model(model_dir: str | Path) -> CarModel:
    """A Gazebo model folder (``model.sdf`` + ``meshes/``): metric through the SDF scale."""
    model_dir = Path(model_dir)
    model_id = model_dir.name
    mesh_path, scale, yaw = _sdf_visual(model_dir / "model.sdf", model_id)
    meshes = _load_meshes(mesh_path, model_id, [model_dir / "materials" / "textures"], model_dir.parent)
    if mesh_path.suffix.lower() == ".dae":
        # trimesh keeps COLLADA's own unit; Gazebo applies it (the pickup is in inches).
        unit = re.search(r'<unit[^>]*meter="([0-9.eE+-]+)"', mesh_path.read_text(errors="ignore"))
        scale = scale * (float(unit.group(1)) if unit else 1.0)
    place = np.diag([*scale, 1.0])
    c, s = math.cos(yaw), math.sin(yaw)
    place = np.array([[c, -s, 0, 0], [s, c, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]) @ place
    for mesh in meshes:
        mesh.apply_transform(place)
    # Not every Gazebo car faces +x after its pose: take the longest horizontal side as the
    # length (front and back follow the pose's sign and are not checked).
    low = np.min([m.bounds[0] for m in meshes], 0)
    high = np.max([m.bounds[1] for m in meshes], 0)
    if high[1] - low[1] > high[0] - low[0]:
        quarter = np.array([[0.0, -1, 0, 0], [1, 0, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]])
        for mesh in meshes:
            mesh.apply_transform(quarter)
    meshes, extent = _to_canonical(meshes, _GAZEBO_TO_CANONICAL)
    return CarModel(model_id, "gazebo", tuple(meshes), _hwl(meshes, extent))


def list_models(
    root: str | Path, synset: str | None = CAR_SYNSET, model_ids: Sequence[str] | None = None
) -> list[Path]:
    """Model folders under ``root``: ``root/<synset>/<id>`` (ShapeNet), or ``root/<id>`` when
    ``root`` is itself a synset folder or a folder of Gazebo models. ``model_ids`` filters."""
    root = Path(root)
    base = root / synset if synset and (root / synset).is_dir() else root
    folders = sorted(p for p in base.iterdir() if p.is_dir()) if base.is_dir() else []
    if model_ids is not None:
        wanted = set(model_ids)
        folders = [p for p in folders if p.name in wanted]
    return folders


def load_model(model_dir: str | Path) -> CarModel:
    """Any supported layout: Gazebo when there is a ``model.sdf``, else ShapeNet."""
    model_dir = Path(model_dir)
    return load_gazebo_model(model_dir) if (model_dir / "model.sdf").is_file() else load_shapenet_model(model_dir)


def iter_models(folders: Sequence[Path], errors: list | None = None) -> Iterator[CarModel]:
    """Load each folder; a broken one is appended to ``errors`` as (id, message) and skipped."""
    for folder in folders:
        try:
            yield load_model(folder)
        except ModelError as error:
            if errors is None:
                raise
            errors.append((Path(folder).name, str(error)))
