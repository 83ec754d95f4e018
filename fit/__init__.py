"""monodr.fit: fitting cars in KITTI frames by render-and-compare, and KITTI evaluation."""

from .box_overlap import box3d_overlap, ground_overlap, image_overlap
from .config import FitConfig, load_fit_config
from .fitter import FrameFit, FrameFitter, fit_frame
from .heading_cue import apply_heading_cue
from .inputs import Detections, FrameError, FrameInputs, load_frame
from .kitti_eval import EvalResult, evaluate
from .road import RoadPlane, fit_road_plane, road_depth, road_ratios

__all__ = [
    "EvalResult",
    "evaluate",
    "box3d_overlap",
    "ground_overlap",
    "image_overlap",
    "FitConfig",
    "load_fit_config",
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
