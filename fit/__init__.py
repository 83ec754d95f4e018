"""monodr.fit: cars fitted in KITTI frames by render-and-compare, and their evaluation.

``observe`` prepares a frame, ``FrameFitter`` / ``fit_frame`` fit it, ``records`` holds the results;
sub-packages: evidence, objective, cues, evaluation, report, commands (``docs/layout.md``).
May import prior and data_tools; nothing imports fit.
"""

from fit.evaluation.box_overlap import box3d_overlap, ground_overlap, image_overlap
from fit.config import FitConfig, load_fit_config
from fit.fitter import FrameFitter, fit_frame
from fit.records import CarFit, FrameFit
from fit.cues.heading import apply_heading_cue
from fit.evidence.inputs import Detections, FrameError, FrameInputs, load_frame
from fit.evaluation.kitti_eval import EvalResult, evaluate
from fit.evidence.road import RoadPlane, fit_road_plane, road_depth, road_ratios

__all__ = [
    "EvalResult",
    "evaluate",
    "box3d_overlap",
    "ground_overlap",
    "image_overlap",
    "FitConfig",
    "load_fit_config",
    "CarFit",
    "FrameFit",
    "FrameFitter",
    "fit_frame",
    "apply_heading_cue",
    "Detections",
    "FrameError",
    "FrameInputs",
    "load_frame",
    "RoadPlane",
    "fit_road_plane",
    "road_depth",
    "road_ratios",
]
