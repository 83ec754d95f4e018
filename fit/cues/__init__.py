"""monodr.fit.cues: the heading and size networks, their use on a frame and their training.

They read a detection's mask and depth crop (no renderer): the heading cue turns fitted cars that
face the other way, the size cue gives each car's starting size. Bundled weights: ``weights/``.
May import data_tools, prior, fit.parameters, fit.records, fit.evidence and fit.evaluation.
"""

from .heading import apply_heading_cue, cue_net
from .heading_net import HeadingConfig, HeadingNet, load_heading_net, save_heading_net
from .size import cue_sizes, size_net, start_dims
from .size_net import load_size_net, save_size_net, SizeConfig, SizeEstimate, SizeNet

__all__ = [
    "apply_heading_cue",
    "cue_net",
    "HeadingConfig",
    "HeadingNet",
    "load_heading_net",
    "save_heading_net",
    "cue_sizes",
    "size_net",
    "start_dims",
    "SizeConfig",
    "SizeEstimate",
    "SizeNet",
    "load_size_net",
    "save_size_net",
]
