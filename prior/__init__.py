"""monodr.prior: the mesh template, the differentiable renderer (and, later, the shape prior)."""
from .allocator import keep_freed_memory
from .camera import crop_intrinsics, project
from .mesh_template import MeshTemplate, cube_template
from .rasterize import Fragments, RasterSettings, face_neighbours, rasterize
from .render import Rendered, render_mesh
from .shading import composite, interpolate, sample_texture, silhouette

__all__ = [
    "keep_freed_memory",
    "MeshTemplate",
    "cube_template",
    "crop_intrinsics",
    "project",
    "Fragments",
    "RasterSettings",
    "face_neighbours",
    "rasterize",
    "Rendered",
    "render_mesh",
    "composite",
    "interpolate",
    "sample_texture",
    "silhouette",
]
