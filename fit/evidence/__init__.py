"""monodr.fit.evidence: reading and preparing one frame's inputs, before any step of the fit.

The detections and their masks, the depth map (metric or relative), calibration, crops, mask edges,
the road plane and its band under each car, and the cars' surface points lifted by the map.
May import data_tools, prior, fit.parameters, fit.config and fit.objective's records; nothing above.
"""

from .crops import Crops, make_crops
from .inputs import Detections, FrameError, FrameInputs, load_frame, read_depth, usable_detections
from .lifted_points import hull_points, map_trust
from .mask_edges import snap_masks, SnappedMasks
from .relative_depth import metric_from_inverse, RelativeDepthError
from .road import fit_road_plane, road_depth, road_ratios, RoadBand, RoadPlane

__all__ = [
    "Crops",
    "make_crops",
    "Detections",
    "FrameError",
    "FrameInputs",
    "load_frame",
    "read_depth",
    "usable_detections",
    "hull_points",
    "map_trust",
    "SnappedMasks",
    "snap_masks",
    "RelativeDepthError",
    "metric_from_inverse",
    "RoadBand",
    "RoadPlane",
    "fit_road_plane",
    "road_depth",
    "road_ratios",
]
