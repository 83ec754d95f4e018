"""monodr.fit: fitting cars in KITTI frames (to come) and KITTI evaluation."""
from .box_overlap import box3d_overlap, ground_overlap, image_overlap
from .kitti_eval import EvalResult, evaluate

__all__ = ["EvalResult", "evaluate", "box3d_overlap", "ground_overlap", "image_overlap"]
