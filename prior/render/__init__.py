"""monodr.prior.render: the cube-grid template and the differentiable renderer (four verbs and one call)."""

from data_tools.lazy import lazy_names

# Each public name and its home module, imported on first use (``data_tools.lazy``).
_HOMES = {
    "keep_freed_memory": "prior.render.allocator",
    "crop_intrinsics": "prior.render.camera",
    "project": "prior.render.camera",
    "MeshTemplate": "prior.render.mesh_template",
    "cube_template": "prior.render.mesh_template",
    "subgrid_index": "prior.render.mesh_template",
    "Rendered": "prior.render.pipeline",
    "render_mesh": "prior.render.pipeline",
    "Fragments": "prior.render.rasterize",
    "RasterSettings": "prior.render.rasterize",
    "face_neighbours": "prior.render.rasterize",
    "rasterize": "prior.render.rasterize",
    "composite": "prior.render.shading",
    "interpolate": "prior.render.shading",
    "sample_texture": "prior.render.shading",
    "silhouette": "prior.render.shading",
}
__all__ = list(_HOMES)
__getattr__ = lazy_names(__name__, _HOMES)
