"""monodr.fit: cars fitted in KITTI frames by render-and-compare, and their evaluation.

``observe`` prepares a frame, ``FrameFitter`` / ``fit_frame`` fit it, ``records`` holds the results;
sub-packages: evidence, objective, cues, evaluation, report, commands (``docs/layout.md``).
May import prior and data_tools; nothing imports fit.
"""

from data_tools.lazy import lazy_names

# Each public name and its home module, imported on first use (``data_tools.lazy``).
_HOMES = {
    "EvalResult": "fit.evaluation.kitti_eval",
    "evaluate": "fit.evaluation.kitti_eval",
    "box3d_overlap": "fit.evaluation.box_overlap",
    "ground_overlap": "fit.evaluation.box_overlap",
    "image_overlap": "fit.evaluation.box_overlap",
    "FitConfig": "fit.config",
    "load_fit_config": "fit.config",
    "CarFit": "fit.records",
    "FrameFit": "fit.records",
    "FrameFitter": "fit.fitter",
    "fit_frame": "fit.fitter",
    "apply_heading_cue": "fit.cues.heading",
    "Detections": "fit.evidence.inputs",
    "FrameError": "fit.evidence.inputs",
    "FrameInputs": "fit.evidence.inputs",
    "load_frame": "fit.evidence.inputs",
    "RoadPlane": "fit.evidence.road",
    "fit_road_plane": "fit.evidence.road",
    "road_depth": "fit.evidence.road",
    "road_ratios": "fit.evidence.road",
}
__all__ = list(_HOMES)
__getattr__ = lazy_names(__name__, _HOMES)
