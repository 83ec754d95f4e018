"""monodr.fit.evidence: reading and preparing one frame's inputs, before any step of the fit.

The detections and their masks, the depth map (metric or relative), calibration, crops, mask edges,
the road plane and its band under each car, and the cars' surface points lifted by the map.
May import data_tools, prior, fit.parameters, fit.config and fit.objective's records; nothing above.
"""

from data_tools.lazy import lazy_names

# Each public name and its home module, imported on first use (``data_tools.lazy``).
_HOMES = {
    "Crops": "fit.evidence.crops",
    "make_crops": "fit.evidence.crops",
    "Detections": "fit.evidence.inputs",
    "FrameError": "fit.evidence.inputs",
    "FrameInputs": "fit.evidence.inputs",
    "load_frame": "fit.evidence.inputs",
    "read_depth": "fit.evidence.inputs",
    "usable_detections": "fit.evidence.inputs",
    "hull_points": "fit.evidence.lifted_points",
    "map_trust": "fit.evidence.lifted_points",
    "SnappedMasks": "fit.evidence.mask_edges",
    "snap_masks": "fit.evidence.mask_edges",
    "RelativeDepthError": "fit.evidence.relative_depth",
    "metric_from_inverse": "fit.evidence.relative_depth",
    "RoadBand": "fit.evidence.road",
    "RoadPlane": "fit.evidence.road",
    "fit_road_plane": "fit.evidence.road",
    "road_depth": "fit.evidence.road",
    "road_ratios": "fit.evidence.road",
}
__all__ = list(_HOMES)
__getattr__ = lazy_names(__name__, _HOMES)
