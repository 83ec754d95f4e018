"""monodr.fit.evaluation: how good boxes are, against KITTI labels.

The KITTI metrics (3D / BEV / 2D AP, AOS), box overlaps, per-car quality tables, PR curves as
pictures, and ``reference``: a slow, independent AP that tests and benchmarks check against.
May import data_tools only (``reference`` also needs shapely, a test extra).
"""

from data_tools.lazy import lazy_names

# Each public name and its home module, imported on first use (``data_tools.lazy``).
_HOMES = {
    "box3d_overlap": "fit.evaluation.box_overlap",
    "ground_overlap": "fit.evaluation.box_overlap",
    "image_overlap": "fit.evaluation.box_overlap",
    "car_groups": "fit.evaluation.car_groups",
    "collect_matches": "fit.evaluation.box_quality",
    "match_cars": "fit.evaluation.box_quality",
    "quality_table": "fit.evaluation.box_quality",
    "plot_curves": "fit.evaluation.curves",
    "EvalResult": "fit.evaluation.kitti_eval",
    "evaluate": "fit.evaluation.kitti_eval",
}
__all__ = list(_HOMES)
__getattr__ = lazy_names(__name__, _HOMES)
