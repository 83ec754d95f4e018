"""monodr.prior: the mesh template, the differentiable renderer and the shape / texture prior.

``render/`` holds the renderer (four verbs and one call); the decoder, encoder, hypersphere
latents, their training (``train-prior``) and bundled weights live beside it.
May import data_tools only.
"""

from .render.allocator import keep_freed_memory
from .render.camera import crop_intrinsics, project
from .render.mesh_template import MeshTemplate, cube_template, subgrid_index
from .render.rasterize import Fragments, RasterSettings, face_neighbours, rasterize
from .render.pipeline import Rendered, render_mesh
from .render.shading import composite, interpolate, sample_texture, silhouette
from .decoder import Decoded, Decoder, DecoderConfig
from .encoder import Codes, Encoder, ResNet18
from .export import export_mesh
from .sphere import normalize, sample_sphere, slerp, sphere_regularizer
from .weights import WeightsError, load_decoder, save_decoder

__all__ = [
    "keep_freed_memory",
    "MeshTemplate",
    "cube_template",
    "subgrid_index",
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
    "Decoded",
    "Decoder",
    "DecoderConfig",
    "Codes",
    "Encoder",
    "ResNet18",
    "export_mesh",
    "normalize",
    "sample_sphere",
    "slerp",
    "sphere_regularizer",
    "WeightsError",
    "load_decoder",
    "save_decoder",
]
