"""Export a decoded car as a textured mesh that standard viewers open (GLB, or OBJ + MTL + PNG).

The six T x T tiles are laid out as one 3 x 2 atlas (tile t at column t % 3, row t // 3), an
exact repacking of square tiles, so no chart packing (xatlas) is needed. A template vertex
that several tiles share is written once per tile. The mesh is written in the canonical
object frame turned to the viewers' y-up convention: (x, y, z) -> (x, -y, -z), i.e. x forward,
y up, z to the car's right; units are canonical (length about 1) unless ``scale`` is given.
The same turn takes camera-frame vertices (x right, y down, z forward; ``fit-kitti``'s posed
cars) to glTF's convention (y up, the camera looking down -z), so ``export_scene`` writes a
street's fitted cars where the camera saw them.

Each mesh's material, and so the texture file an OBJ export writes beside it, is named after
the mesh (``<name>.png``), so several exports into one folder keep their own textures.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from .render.checks import check_tensor


def atlas_image(textures: torch.Tensor) -> np.ndarray:
    """(6, T, T, 3) float tiles -> (2T, 3T, 3) uint8 atlas (tile t at column t % 3, row t // 3)."""
    check_tensor(textures, "textures", (6, "T", "T", 3), floating=True)
    size = textures.shape[1]
    atlas = torch.zeros(2 * size, 3 * size, 3, dtype=textures.dtype)
    for tile in range(6):
        row, col = divmod(tile, 3)
        atlas[row * size : (row + 1) * size, col * size : (col + 1) * size] = textures[tile].detach().cpu()
    return (atlas.clamp(0, 1) * 255).round().to(torch.uint8).numpy()


def textured_trimesh(
    verts: torch.Tensor,
    faces: torch.Tensor,
    face_uvs: torch.Tensor,
    face_tiles: torch.Tensor,
    textures: torch.Tensor,
    scale: float = 1.0,
    name: str = "car",
):
    """A ``trimesh.Trimesh`` with a texture atlas. verts: (V, 3) canonical or camera frame;
    faces: (F, 3); face_uvs: (F, 3, 2) in-tile (u, v); face_tiles: (F,); textures: (6, T, T, 3);
    name: the material's (and an OBJ texture file's) name."""
    import trimesh
    from PIL import Image

    check_tensor(verts, "verts", ("V", 3), floating=True)
    sizes = check_tensor(faces, "faces", ("F", 3), floating=False)
    check_tensor(face_uvs, "face_uvs", ("F", 3, 2), sizes, floating=True)
    tile = face_tiles.detach().cpu().numpy()
    uv = face_uvs.detach().cpu().numpy().astype(np.float64)
    u_atlas = (tile[:, None] % 3 + uv[..., 0]) / 3
    v_atlas = (tile[:, None] // 3 + uv[..., 1]) / 2  # image rows, top = 0
    corner_vertex = faces.detach().cpu().numpy()
    # One output vertex per (template vertex, tile): shared cube edges get one copy per tile.
    keys = corner_vertex.reshape(-1) * 8 + np.repeat(tile, 3)
    unique, first, inverse = np.unique(keys, return_index=True, return_inverse=True)
    positions = verts.detach().cpu().double().numpy()[unique // 8] * scale * np.array([1.0, -1.0, -1.0])
    uvs = np.stack([u_atlas.reshape(-1)[first], 1.0 - v_atlas.reshape(-1)[first]], axis=1)  # trimesh: v up
    new_faces = inverse.reshape(-1, 3)
    image = Image.fromarray(atlas_image(textures))
    material = trimesh.visual.material.SimpleMaterial(image=image, diffuse=[255, 255, 255, 255], name=name)
    visual = trimesh.visual.TextureVisuals(uv=uvs, image=image, material=material)
    mesh = trimesh.Trimesh(vertices=positions, faces=new_faces, visual=visual, process=False)
    mesh.metadata["name"] = name
    return mesh


def _write(geometry, path: Path) -> Path:
    """``geometry`` (a Trimesh or Scene) to ``path`` (.glb, or .obj with .mtl and textures beside it)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    if path.suffix.lower() == ".glb":
        geometry.export(path, file_type="glb")
    else:
        geometry.export(path, file_type="obj", mtl_name=path.with_suffix(".mtl").name)
    return path


def _check_suffix(path: Path) -> Path:
    path = Path(path)
    if path.suffix.lower() not in (".glb", ".obj"):
        raise ValueError(f"path must end in .glb or .obj, got {path}")
    return path


def export_scene(meshes: list, path: str | Path) -> Path:
    """Write several ``textured_trimesh`` meshes (each with its own name) into one ``.glb`` or
    ``.obj`` at ``path``; an empty list writes a scene with no geometry (GLB only)."""
    import trimesh

    path = _check_suffix(path)
    names = [m.metadata.get("name", "car") for m in meshes]
    if len(set(names)) != len(names):
        raise ValueError(f"meshes must have distinct names, got {names}")
    scene = trimesh.Scene()
    for mesh, name in zip(meshes, names):
        scene.add_geometry(mesh, geom_name=name, node_name=name)
    if not meshes and path.suffix.lower() == ".obj":
        raise ValueError("an OBJ needs at least one mesh")
    return _write(scene, path)


def export_mesh(decoded, path: str | Path, index: int = 0, decoder=None, scale: float = 1.0) -> Path:
    """Write car ``index`` of ``decoded`` (a ``Decoded``) to ``path``: ``.glb`` or ``.obj`` (with
    ``.mtl`` and a PNG beside it). ``decoder`` gives the template faces and UVs (default: a
    cube template of the decoded vertex count's grid)."""
    from .render.mesh_template import cube_template

    path = _check_suffix(path)
    num_verts = decoded.verts.shape[1]
    if decoder is not None:
        faces, face_uvs, face_tiles = decoder.faces, decoder.face_uvs, decoder.face_tiles
    else:
        grid = next((g for g in range(2, 65) if g**3 - (g - 2) ** 3 == num_verts), None)
        if grid is None:
            raise ValueError(f"decoded.verts has {num_verts} vertices, not a cube-grid template's count")
        template = cube_template(grid)
        faces, face_uvs, face_tiles = template.faces, template.face_uvs, template.face_tiles
    mesh = textured_trimesh(
        decoded.verts[index], faces, face_uvs, face_tiles, decoded.textures[index], scale, name=path.stem
    )
    return _write(mesh, path)
