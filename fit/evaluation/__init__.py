"""monodr.fit.evaluation: how good boxes are, against KITTI labels.

The KITTI metrics (3D / BEV / 2D AP, AOS), box overlaps, per-car quality tables, PR curves as
pictures, and ``reference``: a slow, independent AP that tests and benchmarks check against.
May import data_tools only (``reference`` also needs shapely, a test extra).
"""

from .box_overlap import box3d_overlap, ground_overlap, image_overlap
from .box_quality import collect_matches, match_cars, quality_table
from .curves import plot_curves
from .kitti_eval import EvalResult, evaluate

__all__ = [
    "box3d_overlap",
    "ground_overlap",
    "image_overlap",
    "collect_matches",
    "match_cars",
    "quality_table",
    "plot_curves",
    "EvalResult",
    "evaluate",
]
