"""monodr.prior: the mesh template, the differentiable renderer and the shape / texture prior.

``render/`` holds the renderer (four verbs and one call); the decoder, encoder, hypersphere
latents, their training (``train-prior``) and bundled weights live beside it.
May import data_tools only.
"""

from data_tools.lazy import lazy_names

# Each public name and its home module, imported on first use (``data_tools.lazy``).
_HOMES = {
    "keep_freed_memory": "prior.render.allocator",
    "MeshTemplate": "prior.render.mesh_template",
    "cube_template": "prior.render.mesh_template",
    "subgrid_index": "prior.render.mesh_template",
    "crop_intrinsics": "prior.render.camera",
    "project": "prior.render.camera",
    "Fragments": "prior.render.rasterize",
    "RasterSettings": "prior.render.rasterize",
    "face_neighbours": "prior.render.rasterize",
    "rasterize": "prior.render.rasterize",
    "Rendered": "prior.render.pipeline",
    "render_mesh": "prior.render.pipeline",
    "composite": "prior.render.shading",
    "interpolate": "prior.render.shading",
    "sample_texture": "prior.render.shading",
    "silhouette": "prior.render.shading",
    "Decoded": "prior.decoder",
    "Decoder": "prior.decoder",
    "DecoderConfig": "prior.decoder",
    "VertexSubset": "prior.decoder",
    "Codes": "prior.encoder",
    "Encoder": "prior.encoder",
    "ResNet18": "prior.encoder",
    "export_mesh": "prior.export",
    "normalize": "prior.sphere",
    "sample_sphere": "prior.sphere",
    "slerp": "prior.sphere",
    "sphere_regularizer": "prior.sphere",
    "WeightsError": "prior.weights",
    "load_decoder": "prior.weights",
    "save_decoder": "prior.weights",
}
__all__ = list(_HOMES)
__getattr__ = lazy_names(__name__, _HOMES)
