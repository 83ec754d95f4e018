"""monodr.prior.render: the cube-grid template and the differentiable renderer (four verbs and one call)."""

from .allocator import keep_freed_memory
from .camera import crop_intrinsics, project
from .mesh_template import MeshTemplate, cube_template, subgrid_index
from .pipeline import Rendered, render_mesh
from .rasterize import Fragments, RasterSettings, face_neighbours, rasterize
from .shading import composite, interpolate, sample_texture, silhouette

__all__ = [
    "keep_freed_memory",
    "crop_intrinsics",
    "project",
    "MeshTemplate",
    "cube_template",
    "subgrid_index",
    "Rendered",
    "render_mesh",
    "Fragments",
    "RasterSettings",
    "face_neighbours",
    "rasterize",
    "composite",
    "interpolate",
    "sample_texture",
    "silhouette",
]
