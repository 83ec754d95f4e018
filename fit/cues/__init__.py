"""monodr.fit.cues: the heading and size networks, their use on a frame and their training.

They read a detection's mask and depth crop (no renderer): the heading cue turns fitted cars that
face the other way, the size cue gives each car's starting size. Bundled weights: ``weights/``.
May import data_tools, prior, fit.parameters, fit.records, fit.evidence and fit.evaluation.
"""

from data_tools.lazy import lazy_names

# Each public name and its home module, imported on first use (``data_tools.lazy``).
_HOMES = {
    "apply_heading_cue": "fit.cues.heading",
    "cue_net": "fit.cues.heading",
    "HeadingConfig": "fit.cues.heading_net",
    "HeadingNet": "fit.cues.heading_net",
    "load_heading_net": "fit.cues.heading_net",
    "save_heading_net": "fit.cues.heading_net",
    "cue_sizes": "fit.cues.size",
    "size_net": "fit.cues.size",
    "start_dims": "fit.cues.size",
    "SizeConfig": "fit.cues.size_net",
    "SizeEstimate": "fit.cues.size_net",
    "SizeNet": "fit.cues.size_net",
    "load_size_net": "fit.cues.size_net",
    "save_size_net": "fit.cues.size_net",
}
__all__ = list(_HOMES)
__getattr__ = lazy_names(__name__, _HOMES)
